"""`twfbip montecarlo` and `twfbip sweep`: ensembles of a scenario over parameter draws or a grid.

    twfbip montecarlo --scenario S [--rig R] --draws N --vary 'NAME~DIST(a,b)' ... [--from-fit RESULT.json]
                      [--from-posterior POST.npz]
                      [--seed K] [--chunk C] [--out DIR] [--band-outputs theta1,w1_tip,X]
    twfbip sweep --scenario S --grid 'NAME=lo:hi:count' [--grid ...] [--out DIR]

Both run on every local device, and across processes or hosts with `--coordinator
HOST:PORT --num-processes P --process-id K` (or `--distributed auto` on a cluster
JAX detects, e.g. SLURM); process 0 writes the files.
"""

from __future__ import annotations

import argparse
import json
import re
import sys

import numpy as np

from .aliases import deprecated_alias
from .args import (
    EXIT_OK,
    Parser,
    UsageError,
    add_model_options,
    check_memory,
    add_parameter_options,
    add_solver_options,
    int_at_least,
    model_from_args,
    options_from_args,
    params_from_args,
    positive_float,
)


def _common(p: argparse.ArgumentParser, prog: str) -> None:
    from twfbip_jax.structure.outputs import MEASURED_OUTPUTS
    from twfbip_jax.inputs.scenarios import SCENARIOS

    runs = "draw" if prog == "montecarlo" else "grid point"
    p.add_argument("--scenario", required=True, choices=list(SCENARIOS), help=f"the scenario every {runs} runs")
    add_model_options(p)
    add_parameter_options(p)
    p.add_argument("--t1", type=positive_float, default=None, metavar="SECONDS", help="end time [s] (default: the scenario's)")
    p.add_argument("--samples", type=int_at_least(2), default=201, metavar="K", help="samples per run (default 201)")
    add_solver_options(p, solver="dopri8", rtol=1e-8, atol=1e-10, max_steps=200_000)
    p.add_argument("--chunk", type=int_at_least(1), default=64, metavar="C",
                   help="runs per device per compiled call: bounds memory (default 64)")
    p.add_argument("--band-outputs", default=None, metavar="NAMES",
                   help="outputs whose 5/50/95 %% bands over the runs are drawn (comma list of "
                        f"{', '.join(MEASURED_OUTPUTS)}; default theta1,w1_tip,X, or w1_tip,w2_tip on the clamped rig)")
    deprecated_alias(p, "--outputs", "--band-outputs")
    p.add_argument("--out", default=prog, metavar="DIR", help=f"output folder (default {prog}/)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="distributed run: process 0's address (default: one process; TWFBIP_COORDINATOR)")
    p.add_argument("--num-processes", type=int_at_least(1), default=None, metavar="P",
                   help="distributed run: number of processes (default 1; TWFBIP_NUM_PROCESSES)")
    p.add_argument("--process-id", type=int_at_least(0), default=None, metavar="K",
                   help="distributed run: this process, 0..P-1 (default 0; TWFBIP_PROCESS_ID)")
    p.add_argument("--distributed", choices=("auto",), default=None,
                   help="'auto': join the cluster JAX detects (SLURM, Open MPI) (default: off)")


def build_parser(prog: str = "montecarlo") -> argparse.ArgumentParser:
    if prog == "montecarlo":
        p = Parser(prog="twfbip montecarlo", description="Monte Carlo of a scenario over parameter draws: "
                   "metrics per draw, bands over time, sensitivities.")
        p.add_argument("--draws", type=int_at_least(1), default=256, metavar="N", help="number of draws (default 256)")
        p.add_argument("--vary", action="append", default=[], metavar="'NAME~DIST(a,b)'",
                       help="a varied parameter (whole array or one element, zeta[0,1]); DIST normal(mean,sd), "
                            "lognormal(median,factor) or uniform(lo,hi); repeatable (default: none; give --vary "
                            "or --from-fit)")
        p.add_argument("--from-fit", default=None, metavar="RESULT.json",
                       help="draw the fitted parameters from a `twfbip fit` result (estimates and covariance, on the "
                            "fit's log/logit scale; default: none)")
        p.add_argument("--from-posterior", default=None, metavar="POST.npz",
                       help="draw the fitted parameters from the draws of `twfbip posterior --out` (thinned evenly "
                            "without replacement; with replacement when --draws exceeds them) (default: not used)")
        p.add_argument("--seed", type=int_at_least(0), default=0,
                       help="seed of the command's random numbers: the draws (default 0; same draws on any number of devices)")
    else:
        p = Parser(prog="twfbip sweep", description="A grid of one or two parameters through a scenario: "
                   "metrics per grid point, as a line plot or heat maps.")
        p.add_argument("--grid", action="append", default=[], metavar="'NAME=lo:hi:count'",
                       help="a swept parameter (or element, zeta[0,0]): count evenly spaced grid points from lo to "
                            "hi; one or two --grid (required)")
    _common(p, prog)
    return p


def _band_outputs(text: str | None, rig) -> tuple[str, ...]:
    from twfbip_jax.structure.outputs import MEASURED_OUTPUTS

    if text is None:  # outputs the rig moves: the clamped rig's base and wheels stay at zero
        return ("w1_tip", "w2_tip") if not rig.can_fall else ("theta1", "w1_tip", "X")
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in MEASURED_OUTPUTS]
    if bad or not names:
        raise UsageError(f"--band-outputs: unknown output(s) {', '.join(bad) or '(none)'}; "
                         f"expected among {', '.join(MEASURED_OUTPUTS)}")
    return names


_GRID = re.compile(r"^\s*([A-Za-z_]\w*)(?:\[(\d+(?:\s*,\s*\d+)*)\])?\s*=\s*([^:]+):([^:]+):(\d+)\s*$")


def _grid_spec(text: str) -> tuple[str, tuple[int, ...] | None, float, float, int]:
    """`NAME=lo:hi:count` into its parts, checked (no values made yet: count may be huge)."""
    m = _GRID.match(text)
    if not m:
        raise UsageError(f"--grid {text!r}: expected NAME=lo:hi:count (e.g. K_t=0.01:0.04:7)")
    name, index, lo, hi, count = m.groups()
    try:
        lo_f, hi_f = float(lo), float(hi)
    except ValueError:
        raise UsageError(f"--grid {text!r}: lo and hi must be numbers") from None
    if not (np.isfinite(lo_f) and np.isfinite(hi_f)) or int(count) < 2:
        raise UsageError(f"--grid {text!r}: lo and hi must be finite and count >= 2")
    idx = None if index is None else tuple(int(i) for i in index.split(","))
    return name, idx, lo_f, hi_f, int(count)


def _grid_axis(spec):
    from experiments.montecarlo import GridAxis

    name, idx, lo, hi, count = spec
    return GridAxis(name, idx, np.linspace(lo, hi, count))


# What `twfbip montecarlo` and `twfbip sweep` write into --out (checked before the work).
OUTPUT_FILES = ("summary.json", "metrics.csv", "bands.png", "bands.csv", "sweep.png", "sweep.csv")


def _check_memory(prog: str, study, base, n_draws: int, chunk: int, n_drawn: int) -> None:
    """Refuse, before any draw is made, an ensemble that would not fit in memory."""
    import jax

    from experiments.montecarlo import ensemble_bytes

    need = ensemble_bytes(study, base, n_draws, chunk, len(jax.local_devices()), n_drawn)
    fewer = f"--draws {n_draws}" if prog == "montecarlo" else f"{n_draws} grid points"
    fix = ("use fewer --draws, fewer --samples or a smaller --chunk (or several runs with other --seed)"
           if prog == "montecarlo" else "use fewer grid points, fewer --samples or a smaller --chunk")
    check_memory(need, f"{fewer} of {study.n_samples} samples (--chunk {chunk})", fix)


def _from_fit(path: str, base, n: int, seed: int):
    from twfbip_jax.ensembles.distributions import draw_from_fit
    from twfbip_jax.files import InputPathError, check_readable

    try:
        check_readable(path, "--from-fit")
    except InputPathError as e:
        raise UsageError(str(e)) from None
    try:
        with open(path) as fh:
            fit = json.load(fh)
        labels = fit["free"]
        corr = fit["correlation"]["matrix"]
        flat_est, flat_se = [], []
        for label in labels:
            name, _, rest = label.partition("[")
            idx = tuple(int(i) for i in rest.rstrip("]").split(",")) if rest else ()
            est, se = np.asarray(fit["estimates"][name], dtype=float), np.asarray(fit["stderr"][name], dtype=float)
            flat_est.append(float(est[idx]))
            flat_se.append(float(se[idx]) if np.isfinite(se[idx]) else np.nan)
    except FileNotFoundError:
        raise UsageError(f"--from-fit {path}: no such file") from None
    except (OSError, ValueError, KeyError, TypeError, IndexError) as e:
        raise UsageError(f"--from-fit {path}: not a `twfbip fit` result ({type(e).__name__}: {e})") from None
    try:
        return draw_from_fit(base, labels, flat_est, flat_se, corr, n, seed)
    except ValueError as e:
        raise UsageError(f"--from-fit {path}: {e}") from None


def _from_posterior(path: str, base, n: int, seed: int):
    from sysid.uncertainty.posterior import PosteriorError, posterior_params, read_samples

    try:
        labels, samples = read_samples(path)
        return posterior_params(base, labels, samples, n, seed)
    except PosteriorError as e:
        raise UsageError(f"--from-posterior {e}") from None


def main(argv: list[str], prog: str = "montecarlo") -> int:
    a = build_parser(prog).parse_args(argv)

    import twfbip_jax as tj
    from twfbip_jax.ensembles.distributed import initialize
    from twfbip_jax.files import OutputPathError, check_writable

    if (a.coordinator, a.num_processes, a.process_id) != (None, None, None) or a.distributed:
        try:
            initialize(a.coordinator, a.num_processes, a.process_id, auto=a.distributed == "auto")
        except ValueError as e:
            raise UsageError(str(e)) from None
    import jax

    from experiments import montecarlo as mc

    writer = jax.process_index() == 0
    if writer:
        try:
            check_writable(a.out, "--out", folder=True, names=OUTPUT_FILES)
        except OutputPathError as e:
            raise UsageError(str(e)) from None
    base = params_from_args(a)
    model, options = model_from_args(a), options_from_args(a)
    t1 = tj.SCENARIOS[a.scenario].default_t1 if a.t1 is None else a.t1
    study = mc.Study(a.scenario, model, options, t1, a.samples, _band_outputs(a.band_outputs, model.rig))
    extra: dict = {}
    try:
        if prog == "montecarlo":
            from twfbip_jax.ensembles.distributions import Vary, draw_params

            if not a.vary and not a.from_fit and not a.from_posterior:
                raise UsageError("nothing varies: give --vary 'NAME~DIST(a,b)' (repeatable), --from-fit RESULT.json "
                                 "or --from-posterior POST.npz")
            if a.from_fit and a.from_posterior:
                raise UsageError("--from-fit and --from-posterior both draw the fitted parameters: give one")
            varies = []
            for text in a.vary:
                try:
                    varies.append(Vary.parse(text))
                except ValueError as e:
                    raise UsageError(f"--vary {e}") from None
            n_drawn = sum(1 if v.index is not None else int(np.size(getattr(base, v.name, 0))) for v in varies)
            _check_memory(prog, study, base, a.draws, a.chunk, n_drawn)
            draws, drawn = (_from_fit(a.from_fit, base, a.draws, a.seed) if a.from_fit else
                            _from_posterior(a.from_posterior, base, a.draws, a.seed) if a.from_posterior else (base, {}))
            fitted = bool(a.from_fit or a.from_posterior)
            if varies:  # on top of the fit's draws, with their own stream of random numbers
                draws, more = draw_params(draws, varies, a.draws, a.seed + 1 if fitted else a.seed)
                drawn.update(more)
            extra = {"seed": a.seed, "vary": list(a.vary), "from_fit": a.from_fit}
            if a.from_posterior:
                extra["from_posterior"] = a.from_posterior
        else:
            if not 1 <= len(a.grid) <= 2:
                raise UsageError("give one or two --grid 'NAME=lo:hi:count'")
            specs = [_grid_spec(g) for g in a.grid]
            _check_memory(prog, study, base, int(np.prod([spec[-1] for spec in specs], dtype=object)), a.chunk,
                          len(specs))
            axes = [_grid_axis(spec) for spec in specs]
            draws, drawn = mc.grid_draws(base, axes)
            extra = {"grid": {ax.label: ax.values.tolist() for ax in axes}}
    except tj.ParameterError as e:
        raise UsageError(str(e)) from None
    try:
        result = mc.run_ensemble(study, draws, chunk_size=a.chunk, progress=not a.quiet)
    except tj.SimulationError as e:
        print(f"twfbip {prog}: {e}", file=sys.stderr)
        return 1
    if not writer:
        return EXIT_OK
    extra["devices"] = len(jax.local_devices())  # per process (one host device per core: twfbip_cli.main)
    runs = "draws" if prog == "montecarlo" else "grid points"
    summary = mc.write_results(a.out, study, drawn, result, extra, runs=runs)
    files = list(summary["files"])
    if prog == "sweep":
        shown = mc.applicable_metrics(model.rig, ("final_X_m", "max_tilt_rad", "tip_rms_m"))
        mc.plot_grid(f"{a.out}/sweep.png", axes, {k: result[k] for k in shown}, shown,
                     title=mc.figure_title(study, summary["n_draws"], runs, list(drawn)))
        files += ["sweep.png", "sweep.csv"]
    n = summary["n_draws"]
    fell = f"; fell: {100 * summary['fraction_fell']:.1f} %" if "fraction_fell" in summary else ""
    print(f"{n} {runs}: {a.scenario} on the {model.rig.name} rig{fell}")
    for k, s in summary["metrics"].items():
        if "mean" in s:
            print(f"  {k:<18} median {s['p50']:.6g}  5-95 % [{s['p5']:.6g}, {s['p95']:.6g}] {s['unit']}")
    print(f"wrote {', '.join(f'{a.out}/{f}' for f in files)}")
    return EXIT_OK
