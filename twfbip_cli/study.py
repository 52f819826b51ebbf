"""`twfbip study NAME`: the project's studies, each writing its markdown, JSON and figures.

    twfbip study convergence --out DIR [--n-max 8] [--elements 300] [--self-weight-n 4] [--params FILE]
    twfbip study basis-bias --out DIR [--n-true 6] [--max-iterations 200] [--fits uniform,uniform+E_b,stepped]
    twfbip study fit-benchmark [--duration 4] [--rate 1000] [--seed 1] [--scipy] [--out FILE.json]
    twfbip study control-tuning --out DIR [--modes 1] [--iterations 10] [--t1 1] [--samples 11] [--tilts 0.05,0.1]
        [--held-out 0.07,0.12] [--vary 'K_t~lognormal(0.02,1.1)'] [--learning-rate 0.05]
    twfbip study coverage --out DIR [--case well-excited|weak|faint] [--replicates 100] [--bootstrap 0]
        [--profile 0] [--duration 1] [--rate 300] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .aliases import deprecated_alias
from .args import EXIT_OK, Parser, UsageError, int_at_least, positive_float, say_on_stderr


def _int_in(lo: int, hi: int):
    at_least = int_at_least(lo)

    def parse(text: str) -> int:
        v = at_least(text)
        if v > hi:
            raise argparse.ArgumentTypeError(f"expected an integer in {lo}..{hi}, got {v}")
        return v

    return parse


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="twfbip study", description="Run one of the project's studies.")
    sub = p.add_subparsers(dest="study", required=True, metavar="NAME", parser_class=Parser)
    c = sub.add_parser("convergence", help="frequencies and tip gain vs number of modes, both bases, against FE",
                       description="Natural frequencies and the static tip gain against the number of modes, in the "
                       "uniform and the stepped basis, against a finite-element reference; writes convergence.md, "
                       ".json and .png.")
    c.add_argument("--out", required=True, metavar="DIR", help="output folder")
    c.add_argument("--n-max", type=_int_in(1, 8), default=8, metavar="N", help="largest number of modes, 1..8 (default 8)")
    c.add_argument("--elements", type=_int_in(20, 2000), default=300, metavar="E",
                   help="elements of the FE reference, 20..2000 (default 300)")
    c.add_argument("--self-weight-n", type=_int_in(3, 8), default=4, metavar="N",
                   help="modes for the self-weight frequency shift, 3..8 (default 4)")
    c.add_argument("--params", default=None, metavar="FILE.json",
                   help="JSON file of parameter overrides {name: value} (default: the paper's values)")
    b = sub.add_parser("basis-bias", help="identification bias of the uniform basis on a stepped-beam log",
                       description="Fit a log made with the stepped basis by the uniform one (and others) and report "
                       "the bias of the estimates; writes basis_bias.md and .json.")
    b.add_argument("--out", required=True, metavar="DIR", help="output folder")
    b.add_argument("--n-true", type=_int_in(3, 8), default=6, metavar="N", help="modes of the log's model, 3..8 (default 6)")
    b.add_argument("--max-iterations", type=_int_in(1, 10000), default=200, metavar="N",
                   help="Levenberg-Marquardt iterations per fit, 1..10000 (default 200)")
    deprecated_alias(b, "--max-steps", "--max-iterations")
    b.add_argument("--fits", default="uniform,uniform+E_b,stepped",
                   help="comma-separated subset of uniform, uniform+E_b, stepped (default all three)")
    f = sub.add_parser("fit-benchmark", help="time the clamped-rig six-parameter fit (optionally against scipy)",
                       description="Time the clamped-rig six-parameter fit on a synthetic noisy log.")
    f.add_argument("--duration", type=positive_float, default=4.0, metavar="SECONDS", help="log length [s] (default 4)")
    f.add_argument("--rate", type=positive_float, default=1000.0, metavar="HZ", help="sample rate [Hz] (default 1000)")
    f.add_argument("--seed", type=int_at_least(0), default=1,
                   help="seed of the command's random numbers: the log's noise (default 1)")
    f.add_argument("--scipy", action="store_true", help="also run scipy.optimize.least_squares on the same residuals")
    f.add_argument("--out", default=None, metavar="FILE.json",
                   help="write the numbers here, JSON, atomically (default: printed only)")
    deprecated_alias(f, "--json", "--out")
    t = sub.add_parser("control-tuning", help="gradient tuning from the LQR and from a naive gain (cost curves, 10 s check)",
                       description="Tune the robot's balancing gain by gradient from the LQR and from a naive gain; "
                       "writes the cost curves, the tuned gains and a 10 s check.")
    t.add_argument("--out", required=True, metavar="DIR", help="output folder")
    t.add_argument("--modes", type=_int_in(1, 8), default=1, metavar="N", help="bending modes per beam, 1..8 (default 1)")
    t.add_argument("--iterations", type=_int_in(1, 10000), default=10, metavar="N",
                   help="Adam iterations per start, 1..10000 (default 10)")
    deprecated_alias(t, "--steps", "--iterations")
    t.add_argument("--t1", type=positive_float, default=1.0, metavar="SECONDS", help="horizon of each run [s] (default 1)")
    t.add_argument("--samples", type=_int_in(2, 100000), default=11, metavar="K", help="cost samples per run (default 11)")
    t.add_argument("--tilts", default="0.05,0.1", metavar="RAD,...",
                   help="initial tilts of the training runs [rad] (default 0.05,0.1)")
    t.add_argument("--held-out", default="0.07,0.12", metavar="RAD,...",
                   help="initial tilts of the held-out runs [rad] (default 0.07,0.12)")
    t.add_argument("--vary", action="append", default=[], metavar="NAME~DIST",
                   help="parameter draws per run (default: K_t~lognormal(0.02,1.1))")
    t.add_argument("--learning-rate", type=positive_float, default=0.05,
                   help="Adam step on relative gain changes (default 0.05)")
    v = sub.add_parser("coverage", help="how often the 95 % Wald, profile and bootstrap intervals of a clamped fit hold the truth",
                       description="Fit many replicate noisy clamped-rig logs and count how often the 95 % Wald "
                       "(and profile, bootstrap) intervals hold the true values; writes coverage.md and coverage.json.")
    v.add_argument("--out", required=True, metavar="DIR", help="output folder (coverage.md, coverage.json)")
    v.add_argument("--case", choices=("well-excited", "weak", "faint"), default="well-excited",
                   help="chirp to 60 Hz (both modes), to 25 Hz (second modes barely excited), or one heavily damped "
                        "mode per beam under noise 6 times its response (default well-excited)")
    v.add_argument("--replicates", type=_int_in(2, 100000), default=100, help="replicate logs (default 100)")
    v.add_argument("--bootstrap", type=_int_in(0, 100000), default=0,
                   help="bootstrap replicates per fit for the percentile interval (default 0: none)")
    v.add_argument("--profile", type=_int_in(0, 100000), default=0,
                   help="how many replicates (the first) get profile likelihood intervals (default 0: none)")
    v.add_argument("--duration", type=positive_float, default=1.0, help="log length [s] (default 1)")
    v.add_argument("--rate", type=positive_float, default=300.0, help="sample rate [Hz] (default 300)")
    v.add_argument("--seed", type=int_at_least(0), default=0, help="seed of the command's random numbers: the noise (default 0)")
    return p


def _tilts(text: str, option: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"{option}: expected a comma list of tilts in rad, got {text!r}") from None
    if not values:
        raise UsageError(f"{option}: expected at least one tilt in rad")
    return values


def _check_folder(out: str) -> Path:
    from twfbip_jax.files import OutputPathError, check_writable

    try:
        check_writable(out, "--out", folder=True)
    except OutputPathError as e:
        raise UsageError(str(e)) from None
    return Path(out)


def main(argv: list[str]) -> int:
    a = build_parser().parse_args(argv)
    from twfbip_jax.files import InputPathError, check_readable, write_json, write_text

    if a.study == "convergence":
        from experiments.convergence import convergence_table, plot
        from twfbip_jax.physics.params import ParameterError, Params

        out = _check_folder(a.out)
        try:
            if a.params:
                check_readable(a.params, "--params")
            params = Params.from_overrides(a.params) if a.params else None
        except InputPathError as e:
            raise UsageError(str(e)) from None
        except ParameterError as e:
            raise UsageError(f"--params: {e}") from None
        text, data = convergence_table(params, a.n_max, a.elements, a.self_weight_n)
        write_text(out / "convergence.md", text)
        write_json(out / "convergence.json", data)
        plot(data, out / "convergence.png")
        print(text)
        print(f"wrote {out / 'convergence.md'}, {out / 'convergence.json'}, {out / 'convergence.png'}", file=sys.stderr)
    elif a.study == "basis-bias":
        from experiments.basis_bias import FITS, run

        out = _check_folder(a.out)
        fits = [f.strip() for f in a.fits.split(",") if f.strip()]
        bad = [f for f in fits if f not in FITS]
        if bad or not fits:
            raise UsageError(f"--fits: unknown fit(s) {', '.join(bad) or '(none)'}; expected some of {', '.join(FITS)}")
        text, data = run(n_true=a.n_true, fits=tuple(fits), max_steps=a.max_iterations)
        write_text(out / "basis_bias.md", text)
        write_json(out / "basis_bias.json", data)
        print(text)
        print(f"wrote {out / 'basis_bias.md'}, {out / 'basis_bias.json'}", file=sys.stderr)
    elif a.study == "control-tuning":
        from experiments.control_tuning import run
        from twfbip_jax.ensembles.distributions import Vary

        out = _check_folder(a.out)
        tilts, held_out = _tilts(a.tilts, "--tilts"), _tilts(a.held_out, "--held-out")
        vary = a.vary or ["K_t~lognormal(0.02,1.1)"]
        for v in vary:
            try:
                Vary.parse(v)
            except ValueError as e:
                raise UsageError(f"--vary {v!r}: {e}") from None
        print(run(str(out), modes=a.modes, steps=a.iterations, t1=a.t1, samples=a.samples, tilts=tilts, held_out=held_out,
                  vary=vary, learning_rate=a.learning_rate))
        print(f"wrote {out / 'tuning.md'}, tuning.json, compare.md, cost_curves.png and gains_*.json in {out}/",
              file=sys.stderr)
    elif a.study == "coverage":
        from experiments.coverage import run

        out = _check_folder(a.out)
        text, data, _ = run(a.case, a.replicates, a.bootstrap, a.duration, a.rate, a.seed, profile=a.profile,
                            say=say_on_stderr)
        write_text(out / "coverage.md", text)
        write_json(out / "coverage.json", data)
        print(text)
        print(f"wrote {out / 'coverage.md'}, {out / 'coverage.json'}", file=sys.stderr)
    else:
        from experiments.fit_benchmark import format_report, run
        from twfbip_jax.files import OutputPathError, check_writable

        if a.out:
            try:
                check_writable(a.out, "--out")
            except OutputPathError as e:
                raise UsageError(str(e)) from None
        report = run(a.duration, a.rate, a.seed, a.scipy)
        print(format_report(report))
        if a.out:
            write_json(a.out, report)
            print(f"wrote {a.out}", file=sys.stderr)
    return EXIT_OK
