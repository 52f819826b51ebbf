"""`twfbip fit`: identify parameters from test logs (also `python -m sysid.cli`).

    twfbip fit LOG.csv [LOG2.csv ...] --rig {clamped,robot,planar} --free NAMES
        [--modes N] [--set NAME=VALUE]... [--init NAME=VALUE]... [--y0 NAME=VALUE]...
        [--out result.json] [--plot fit.png] [--solver {lm,adam}] [--starts K]

Values of `--set`/`--init` are JSON (`--set 'zeta=[[0.01,0.02],[0.01,0.02]]'`).
Exit status: 0 fitted, 1 the fit failed (nothing written), 2 bad input (one line on
stderr naming the file, row, column or parameter).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from typing import Sequence

import numpy as np

from twfbip_jax.params import ParameterError

from .experiment import Experiment, ExperimentError, SimOptions
from .free import FreeParameterError, build_free
from .logs import LogError, load_log
from .plots import plot_fit
from .residuals import FAILED_RESIDUAL, Problem
from .result import summarize
from .solvers import run_solver, start_points

_STATE_NAME = re.compile(r"(X|Y|phi|theta[12]|q[12]_[1-8])(_dot)?")

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
PLOT_FORMATS = (".png", ".pdf", ".svg")


class UsageError(Exception):
    """Bad command-line input: reported in one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse would print the usage and exit itself
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="twfbip fit",
        description="Fit model parameters to measured logs (CSV, see docs/log_format.md) and report "
        "estimates with standard errors, 95 %% intervals and fit percent.",
    )
    p.add_argument("logs", nargs="+", metavar="LOG.csv", help="one or more log files, fitted jointly")
    p.add_argument("--rig", required=True, choices=("clamped", "robot", "planar"), help="the rig the logs were taken on")
    p.add_argument("--free", required=True, action="append", metavar="NAMES",
                   help="comma list of free parameters: fields (zeta,gamma), elements (zeta[0,1]) or initial states (y0.theta1)")
    p.add_argument("--modes", type=int, default=None, metavar="N", help="number of beam modes (default 2, or zeta's from --set)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="fix a parameter (JSON value)")
    p.add_argument("--init", action="append", default=[], metavar="NAME=VALUE",
                   help="initial guess of a free parameter (JSON value); on a coordinate or rate (theta1, phi_dot) "
                        "the fixed initial state, as --y0")
    p.add_argument("--y0", action="append", default=[], metavar="NAME=VALUE", help="fixed initial state, e.g. theta1=0.05 (default rest)")
    p.add_argument("--out", metavar="result.json", help="write the result (JSON, atomically)")
    p.add_argument("--plot", metavar="fit.png", help="plot measured vs simulated and residuals (.png, .pdf, .svg)")
    p.add_argument("--solver", choices=("lm", "adam"), default="lm", help="Levenberg-Marquardt (default) or Adam")
    p.add_argument("--starts", type=int, default=1, metavar="K", help="multi-start: K initial guesses in one batch, best kept")
    p.add_argument("--seed", type=int, default=0, help="seed of the extra starting points")
    p.add_argument("--max-steps", type=int, default=None, metavar="N", help="solver iterations (default lm 100, adam 2000)")
    p.add_argument("--policy", choices=("paper", "none"), default="paper",
                   help="motor voltages when a log has no Va1/Va2: the paper's law (default) or unpowered")
    p.add_argument("--interp", choices=("pchip", "linear"), default="pchip", help="interpolation of the logged inputs")
    p.add_argument("--rtol", type=float, default=1e-6, help="relative tolerance of the ODE solver (default 1e-6)")
    p.add_argument("--atol", type=float, default=1e-10, help="absolute tolerance of the ODE solver (default 1e-10)")
    p.add_argument("--basis", choices=("uniform", "stepped"), default="uniform",
                   help="modal basis (stepped recommended for identification: docs/model.md)")
    p.add_argument("--self-weight", action="store_true", help="geometric stiffness of the beam's own weight")
    p.add_argument("--motor-reaction", action="store_true", help="motor stator torque on the base (the motor_reaction option of docs/model.md)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    return p


def _assignments(items: Sequence[str], option: str) -> dict[str, object]:
    out: dict[str, object] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise UsageError(f"{option} {item!r}: expected NAME=VALUE")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            raise UsageError(f"{option} {name}: value {text!r} is not valid JSON (numbers, or arrays like [[0.01,0.02],[0.01,0.02]])") from None
        if name in out:
            raise UsageError(f"{option} {name}: given twice")
        out[name] = value
    return out


def _check_output_path(path: str | None, option: str, extensions: Sequence[str] | None = None) -> None:
    if path is None:
        return
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise UsageError(f"{option} {path}: folder {folder} does not exist")
    if os.path.isdir(path):
        raise UsageError(f"{option} {path}: is a folder, expected a file name")
    if extensions and os.path.splitext(path)[1].lower() not in extensions:
        raise UsageError(f"{option} {path}: unsupported format; expected one of {', '.join(extensions)}")


def _print_summary(result, file=None) -> None:
    file = sys.stdout if file is None else file
    print(f"{'parameter':<16} {'estimate':>13} {'stderr':>11} {'95 % interval':>29}", file=file)
    for label, v, s, (lo, hi) in zip(result.labels, result.values, result.stderr, result.ci95):
        if np.isfinite(s):
            print(f"{label:<16} {v:13.6g} {s:11.3g}   [{lo:12.6g}, {hi:12.6g}]", file=file)
        else:
            print(f"{label:<16} {v:13.6g} {'-':>11}   {'(not identifiable)':>29}", file=file)
    for c in result.identifiability.combinations:
        lo, hi = c.ci95
        print(f"{c.expression:<16} {c.estimate:13.6g} {c.stderr:11.3g}   [{lo:12.6g}, {hi:12.6g}]", file=file)
    fits = ", ".join(f"{k} {v:.1f} %" for k, v in result.fit_percent.items())
    print(f"fit: {fits}; cost {result.cost:.6g}; {result.iterations} iterations; {result.message}", file=file)
    if result.identifiability.note:
        print(f"note: {result.identifiability.note}", file=file)


def run(args: argparse.Namespace) -> int:
    say = (lambda *a: None) if args.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    if args.starts < 1:
        raise UsageError(f"--starts {args.starts}: expected a number of starts >= 1")
    if args.max_steps is not None and args.max_steps < 1:
        raise UsageError(f"--max-steps {args.max_steps}: expected >= 1")
    if args.modes is not None and not 1 <= args.modes <= 8:
        raise UsageError(f"--modes {args.modes}: expected an integer in 1..8")
    _check_output_path(args.out, "--out")
    _check_output_path(args.plot, "--plot", PLOT_FORMATS)
    sets = _assignments(args.set, "--set")
    inits = _assignments(args.init, "--init")
    y0 = _assignments(args.y0, "--y0")
    # As in `twfbip simulate`, `--init` on a coordinate or rate sets the initial state;
    # on a parameter it sets the initial guess. The two sets of names do not overlap.
    for name in [k for k in inits if _STATE_NAME.fullmatch(k)]:
        y0[name] = inits.pop(name)
    for name, value in y0.items():
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise UsageError(f"--y0 {name}: expected a number, got {value!r}")
    n_modes = args.modes
    if "zeta" in sets:
        shape = np.shape(sets["zeta"])
        if len(shape) == 2 and n_modes is not None and shape[1] != n_modes:
            raise UsageError(f"--set zeta has {shape[1]} modes but --modes is {n_modes}")
        n_modes = shape[1] if len(shape) == 2 else n_modes
    try:
        options = SimOptions(rtol=args.rtol, atol=args.atol, interpolation=args.interp, motor_policy=args.policy,
                             basis=args.basis, self_weight_stiffness=args.self_weight,
                             motor_reaction=args.motor_reaction)
        logs = [load_log(path) for path in args.logs]
        experiments = [
            Experiment(log, rig=args.rig, n_modes=n_modes or 2, overrides=sets, y0=y0, options=options) for log in logs
        ]
        free = build_free(args.free, experiments, inits)
    except (LogError, ParameterError, FreeParameterError, ExperimentError) as e:
        raise UsageError(str(e)) from None
    for log in logs:
        say(f"{log.path}: {len(log)} samples over {log.t[-1] - log.t[0]:g} s, outputs {', '.join(log.output_names)}")
    problem = Problem.build(experiments, free)
    z0 = start_points(len(free), args.starts, seed=args.seed)
    solver_name = {"lm": "Levenberg-Marquardt", "adam": "Adam"}[args.solver]
    say(f"fitting {len(free)} free values ({', '.join(free.labels)}) with {solver_name}"
        f"{f', {args.starts} starts' if args.starts > 1 else ''}; the first call compiles (about a minute)")
    kwargs = {"progress": not args.quiet}
    if args.max_steps is not None:
        kwargs["max_steps"] = args.max_steps
    started = time.perf_counter()
    out = run_solver(problem, z0, args.solver, **kwargs)
    say(f"solver finished in {time.perf_counter() - started:.1f} s")
    if not np.isfinite(out.cost) or np.any(np.abs(out.r) == FAILED_RESIDUAL):
        print("twfbip fit: error: the simulation fails at the solver's final point (solver diverged or the "
              "simulated robot fell); no result written", file=sys.stderr)
        return EXIT_FAILED
    if not out.converged:
        print(f"twfbip fit: error: the fit did not converge: {out.message}; no result written "
              "(try --max-steps, --init closer to the solution, or --starts)", file=sys.stderr)
        return EXIT_FAILED
    result = summarize(problem, experiments, out)
    _print_summary(result)
    if args.out:
        result.write_json(args.out)
        say(f"wrote {args.out}")
    if args.plot:
        plot_fit(result, args.plot)
        say(f"wrote {args.plot}")
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """Entry point of `twfbip fit`; `argv` excludes the subcommand name."""
    parser = build_parser()
    try:
        args = parser.parse_args(sys.argv[1:] if argv is None else argv)
        return run(args)
    except UsageError as e:
        print(f"twfbip fit: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except SystemExit as e:  # --help
        return int(e.code or 0)


if __name__ == "__main__":
    sys.exit(main())
