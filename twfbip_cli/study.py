"""`twfbip study NAME`: the project's studies, each writing its markdown, JSON and figures.

    twfbip study convergence --out DIR [--n-max 8] [--elements 300] [--self-weight-n 4] [--params FILE]
    twfbip study basis-bias --out DIR [--n-true 6] [--max-steps 200] [--fits uniform,uniform+E_b,stepped]
    twfbip study fit-benchmark [--duration 4] [--rate 1000] [--seed 1] [--scipy] [--json FILE]
    twfbip study control-tuning --out DIR [--modes 1] [--steps 10] [--t1 1] [--samples 11] [--tilts 0.05,0.1]
        [--held-out 0.07,0.12] [--vary 'K_t~lognormal(0.02,1.1)'] [--learning-rate 0.05]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .args import EXIT_OK, Parser, UsageError, int_at_least, positive_float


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
    c = sub.add_parser("convergence", help="frequencies and tip gain vs number of modes, both bases, against FE")
    c.add_argument("--out", required=True, metavar="DIR", help="output folder")
    c.add_argument("--n-max", type=_int_in(1, 8), default=8, help="largest number of modes (1..8)")
    c.add_argument("--elements", type=_int_in(20, 2000), default=300, help="FE elements (20..2000)")
    c.add_argument("--self-weight-n", type=_int_in(3, 8), default=4, help="modes for the self-weight shift (3..8)")
    c.add_argument("--params", default=None, metavar="FILE.json", help="JSON file of parameter overrides {name: value}")
    b = sub.add_parser("basis-bias", help="identification bias of the uniform basis on a stepped-beam log")
    b.add_argument("--out", required=True, metavar="DIR", help="output folder")
    b.add_argument("--n-true", type=_int_in(3, 8), default=6, help="modes of the log's model (3..8)")
    b.add_argument("--max-steps", type=_int_in(1, 10000), default=200, help="Levenberg-Marquardt steps per fit (1..10000)")
    b.add_argument("--fits", default="uniform,uniform+E_b,stepped", help="comma-separated subset of uniform, uniform+E_b, stepped")
    f = sub.add_parser("fit-benchmark", help="time the clamped-rig six-parameter fit (optionally against scipy)")
    f.add_argument("--duration", type=positive_float, default=4.0, help="log length [s]")
    f.add_argument("--rate", type=positive_float, default=1000.0, help="sample rate [Hz]")
    f.add_argument("--seed", type=int, default=1, help="noise seed")
    f.add_argument("--scipy", action="store_true", help="also run scipy.optimize.least_squares on the same residuals")
    f.add_argument("--json", default=None, metavar="FILE", help="write the numbers here (atomically)")
    t = sub.add_parser("control-tuning", help="gradient tuning from the LQR and from a naive gain (cost curves, 10 s check)")
    t.add_argument("--out", required=True, metavar="DIR", help="output folder")
    t.add_argument("--modes", type=_int_in(1, 8), default=1, help="modes per beam (1..8)")
    t.add_argument("--steps", type=_int_in(1, 10000), default=10, help="Adam steps per start")
    t.add_argument("--t1", type=positive_float, default=1.0, help="horizon of each run [s]")
    t.add_argument("--samples", type=_int_in(2, 100000), default=11, help="cost samples per run")
    t.add_argument("--tilts", default="0.05,0.1", metavar="LIST", help="training initial tilts [rad]")
    t.add_argument("--held-out", default="0.07,0.12", metavar="LIST", help="held-out initial tilts [rad]")
    t.add_argument("--vary", action="append", default=[], metavar="NAME~DIST",
                   help="parameter draws per run (default: K_t~lognormal(0.02,1.1))")
    t.add_argument("--learning-rate", type=positive_float, default=0.05, help="Adam's learning rate")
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
        text, data = run(n_true=a.n_true, fits=tuple(fits), max_steps=a.max_steps)
        write_text(out / "basis_bias.md", text)
        write_json(out / "basis_bias.json", data)
        print(text)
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
        print(run(str(out), modes=a.modes, steps=a.steps, t1=a.t1, samples=a.samples, tilts=tilts, held_out=held_out,
                  vary=vary, learning_rate=a.learning_rate))
    else:
        from experiments.fit_benchmark import format_report, run
        from twfbip_jax.files import OutputPathError, check_writable

        if a.json:
            try:
                check_writable(a.json, "--json")
            except OutputPathError as e:
                raise UsageError(str(e)) from None
        report = run(a.duration, a.rate, a.seed, a.scipy)
        print(format_report(report))
        if a.json:
            write_json(a.json, report)
    return EXIT_OK
