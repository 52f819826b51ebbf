"""`twfbip design`: the input that makes the next test log informative (`sysid.design`).

    twfbip design --rig clamped --modes 2 --free zeta,gamma --duration 4 --rate 1000
        --limit V1=100 --limit V2=100 --outputs w1_tip,w2_tip --noise w1_tip=2e-6 --noise w2_tip=2e-6
        [--prior 'zeta~uniform(0.005,0.03)' ...] [--draws 8] [--criterion D|A|E] [--focus zeta] [--starts K]
        [--iterations N] [--max-output w1_tip=0.005] [--baseline-band 1,50] [--set NAME=VALUE] --out design.csv

Writes `design.csv` (columns `t` and the designed channels, one row per DAQ sample, to
be played held: `twfbip simulate --input design.csv --intersample V1=zoh`, and fitted
with `--intersample V1=zoh`), `design.json` (criterion, predicted standard errors under
the design, the baseline chirp and the chirp over the modal band, limits, prior) and
`design.png`, each atomically, named after `--out`. The baseline is the chirp a user
runs without a design, by default over the `sweep` scenario's band (docs/design.md).
"""

from __future__ import annotations

import argparse
import csv
import os
import sys

from .args import (
    Parser,
    UsageError,
    add_parameter_options,
    assignments,
    check_output_paths,
    int_at_least,
    model_from_args,
    params_from_args,
    positive_float,
    progress,
    write_results,
)


def build_parser() -> argparse.ArgumentParser:
    from twfbip_jax.structure.model import BASES, RIGS

    from twfbip_jax.inputs.scenarios import SWEEP_F0_HZ, SWEEP_F1_HZ

    from sysid.design.optimise import CRITERIA

    from .args import modes_type

    p = Parser(prog="twfbip design", description="Design the excitation of a test: the input, within the limits, "
               "that makes the free parameters most precise; predicted standard errors against a chirp.")
    p.add_argument("--rig", required=True, choices=list(RIGS),
                   help="the rig: clamped (open loop, the patches designed), or robot with --scenario balance")
    p.add_argument("--scenario", choices=["balance"], default=None,
                   help="balance: the robot under the balance scenario's digital LQR, the motor dither (Va1, Va2) "
                        "designed, from rest upright, --rate 200 (the controller's) (default: none, open loop)")
    p.add_argument("--basis", default="uniform", choices=list(BASES), help="modal basis (default uniform)")
    p.add_argument("--modes", type=modes_type, default=None, metavar="N", help="bending modes per beam (default 2)")
    p.add_argument("--free", required=True, metavar="NAMES", help="comma list of the parameters to make precise (zeta,gamma)")
    add_parameter_options(p, params_file=False)
    p.add_argument("--duration", type=positive_float, required=True, metavar="SECONDS", help="length of the test [s]")
    p.add_argument("--rate", type=positive_float, required=True, metavar="HZ", help="DAQ rate: the input is held per sample")
    p.add_argument("--limit", action="append", default=[], metavar="CHANNEL=VOLTS",
                   help="peak voltage of a designed channel (V1, V2); no sample exceeds it; 0 leaves it at 0 V "
                        "(default: none, give one per designed channel)")
    p.add_argument("--outputs", required=True, metavar="NAMES", help="comma list of the measured outputs (w1_tip,w2_tip)")
    p.add_argument("--noise", action="append", default=[], metavar="NAME=SIGMA",
                   help="noise standard deviation of each output [its SI unit] (every output needs one; no default)")
    p.add_argument("--prior", action="append", default=[], metavar="'NAME~DIST(a,b)'",
                   help="a robust design over uncertain parameters, as montecarlo --vary (normal, lognormal, uniform; "
                        "default: none, the nominal parameters)")
    p.add_argument("--draws", type=int_at_least(1), default=8, metavar="N", help="prior draws, one batch (default 8)")
    p.add_argument("--criterion", choices=list(CRITERIA), default="D",
                   help="; ".join(f"{k}: {v}" for k, v in CRITERIA.items()) + " (default D)")
    p.add_argument("--focus", default="", metavar="NAMES",
                   help="comma list of the free values the criterion is of (zeta), the others estimated alongside "
                        "(default: all of --free)")
    p.add_argument("--starts", type=int_at_least(1), default=4, metavar="K", help="random starts, one batch (default 4)")
    p.add_argument("--iterations", type=int_at_least(1), default=300, metavar="N", help="Adam steps (default 300)")
    p.add_argument("--max-output", action="append", default=[], metavar="NAME=PEAK",
                   help="peak of an output the design must not exceed (beam tip, strain) [its SI unit] (default: none)")
    p.add_argument("--baseline-band", type=_band, default=None, metavar="LO,HI",
                   help="band [Hz] of the baseline chirp the design is compared with, at the same peak and duration "
                        f"(default {SWEEP_F0_HZ:g},{SWEEP_F1_HZ:g}: the sweep scenario's; with --scenario balance its "
                        "dither's; the chirp over the modal band is reported too)")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="seed of the command's random numbers: the starts and prior draws (default 0)")
    p.add_argument("--out", required=True, metavar="design.csv",
                   help="the designed input (CSV); design.json and design.png are written beside it")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def _band(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO,HI in Hz (1,50), got {text!r}") from None
    return lo, hi


def companion(path: str, suffix: str) -> str:
    """`design.json` beside `design.csv`."""
    return os.path.splitext(path)[0] + suffix


def write_csv(path: str, t, channels, u) -> None:
    from twfbip_jax.files import atomic_path

    with atomic_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["t", *channels])
        for k in range(len(t)):
            # repr round-trips: the file holds exactly the samples whose peak was checked.
            w.writerow([f"{float(t[k]):.15g}"] + [repr(float(u[c, k]) + 0.0) for c in range(len(channels))])


def _print_summary(result) -> None:
    labels = result.setup.labels
    s = result.setup
    print(f"stderr chirp: the baseline over {s.baseline_band.lo:.3g}-{s.baseline_band.hi:.3g} Hz; modal chirp: "
          f"over the modal band {s.band.lo:.3g}-{s.band.hi:.3g} Hz (gain: theirs over the design's)")
    print(f"{'parameter':<12} {'nominal':>12} {'stderr design':>14} {'stderr chirp':>13} {'gain':>7} "
          f"{'modal chirp':>12} {'gain':>7}")
    for i, label in enumerate(labels):
        print(f"{label:<12} {result.design.values[i]:12.5g} {result.design.stderr[i]:14.3g} "
              f"{result.chirp.stderr[i]:13.3g} {result.improvement()[i]:6.2f}x "
              f"{result.modal_chirp.stderr[i]:12.3g} {result.improvement_over_modal_chirp()[i]:6.2f}x")


def run(a: argparse.Namespace) -> int:
    say = progress(a.quiet)
    from twfbip_jax.ensembles.distributions import Vary
    from twfbip_jax.structure.outputs import MEASURED_OUTPUTS

    from sysid.design import DesignError, design, setup
    from sysid.design.optimise import focus_indices
    from sysid.design.plots import plot_design
    from sysid.problem.free import split_names
    from twfbip_jax.files import write_json

    files = {"--out": a.out, "--out (json)": companion(a.out, ".json"), "--out (png)": companion(a.out, ".png")}
    if not a.out.lower().endswith(".csv"):
        raise UsageError(f"--out {a.out}: expected a .csv file (design.json and design.png go beside it)")
    check_output_paths(files)
    limits = assignments(a.limit, "--limit", json_values=False)
    if not limits:
        raise UsageError("--limit: give the peak voltage of each designed channel (--limit V1=100)")
    noise = assignments(a.noise, "--noise", json_values=False)
    max_output = assignments(a.max_output, "--max-output", json_values=False)
    outputs = tuple(split_names(a.outputs))
    bad = [o for o in outputs if o not in MEASURED_OUTPUTS]
    if bad or not outputs:
        raise UsageError(f"--outputs {a.outputs!r}: {'unknown output ' + repr(bad[0]) if bad else 'no output'}; "
                         f"expected a comma list of {', '.join(MEASURED_OUTPUTS)}")
    prior = []
    for text in a.prior:
        try:
            prior.append(Vary.parse(text))
        except ValueError as e:
            raise UsageError(f"--prior {e}") from None
    params = params_from_args(a)
    model = model_from_args(argparse.Namespace(**vars(a), motor_reaction=False, self_weight=False))
    sets = assignments(a.set, "--set")
    try:
        s = setup(model, params.n_modes, a.free, outputs, noise, a.duration, a.rate, limits, overrides=sets,
                  prior=prior, draws=a.draws, seed=a.seed, baseline_band=a.baseline_band, scenario=a.scenario)
        focus = tuple(split_names(a.focus)) if a.focus else ()
        focus_indices(s.labels, focus)  # a bad --focus is refused before the work
        say(f"{len(s.labels)} free values ({', '.join(s.labels)}), {s.t.size} samples, band {s.band.lo:.3g}-"
            f"{s.band.hi:.3g} Hz, {s.frequencies.size} tones per channel; {a.starts} starts x {a.iterations} Adam steps"
            f"{f', {a.draws} prior draws' if prior else ''} (the first call compiles: minutes)")
        result = design(s, a.criterion, starts=a.starts, iterations=a.iterations, max_output=max_output, seed=a.seed,
                        focus=focus)
    except (DesignError, ValueError) as e:
        raise UsageError(str(e)) from None
    say(f"designed in {result.wall_s:.1f} s; the optimiser's information is within {result.surrogate_error:.2g} "
        "(relative, standard errors) of the fit's own")
    _print_summary(result)
    channels = " ".join(f"--intersample {c}=zoh" for c in s.channels)
    if s.drive == "dither":
        say(f"{a.out} holds the dither (Va1, Va2: volts added to the balancing LQR's output at each tick, before "
            "the saturation), not motor voltages to play open loop")
    else:
        say(f"play it held: twfbip simulate --input {a.out} {channels} --rig {a.rig}")
    writers = (
        (a.out, lambda p: write_csv(p, s.t, s.channels, result.u)),
        (files["--out (json)"], lambda p: write_json(p, result.to_json())),
        (files["--out (png)"], lambda p: plot_design(result, p)),
    )
    return write_results(writers, "twfbip design", say)


def main(argv: list[str]) -> int:
    return run(build_parser().parse_args(argv))
