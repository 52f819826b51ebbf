"""`twfbip fit`: identify parameters from test logs (`sysid` on the command line).

    twfbip fit LOG.csv [LOG2.csv ...] --rig {clamped,robot,planar} --free NAMES
        [--modes N] [--set NAME=VALUE]... [--init NAME=VALUE]... [--y0 NAME=VALUE]...
        [--out result.json] [--plot fit.png] [--resid resid.png] [--solver {lm,adam}] [--starts K]

Values of `--set`/`--init` are JSON (`--set 'zeta=[[0.01,0.02],[0.01,0.02]]'`).
The residual analysis (`sysid.residual_analysis`, MATLAB's `resid`) goes into the
JSON (`residual_analysis`, `adequate`) and `--resid`'s figure; when the residuals are
not white or not independent of the inputs a warning line says so (exit status 0).
Exit status: 0 fitted, 1 the fit failed (nothing written), 2 bad input (one line on
stderr naming the file, row, column or parameter).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np

from twfbip_jax.files import write_json
from twfbip_jax.params import ParameterError, Params
from twfbip_jax.state import STATE_NAME_PATTERN

from sysid.experiment import FIT_OPTIONS, Experiment, ExperimentError
from sysid.fitted import MOTOR_POLICIES
from sysid.free import FreeParameterError, build_free
from sysid.logs import LogError, load_log
from sysid.plots import plot_fit
from sysid.residual_analysis import analyse_logs
from sysid.residual_plots import plot_residuals
from sysid.residuals import FAILED_RESIDUAL, Problem
from sysid.result import summarize
from sysid.solvers import run_solver, start_points

from .args import (
    EXIT_FAILED,
    Parser,
    UsageError,
    add_model_options,
    add_parameter_options,
    add_tolerance_options,
    assignments,
    check_modes,
    check_output_paths,
    int_at_least,
    model_from_args,
    write_results,
)


def build_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="twfbip fit",
        description="Fit model parameters to measured logs (CSV, see docs/log_format.md) and report "
        "estimates with standard errors, 95 % intervals and fit percent.",
    )
    p.add_argument("logs", nargs="+", metavar="LOG.csv", help="one or more log files, fitted jointly")
    add_model_options(p, rig_required=True)
    p.add_argument("--free", required=True, action="append", metavar="NAMES",
                   help="comma list of free parameters: fields (zeta,gamma), elements (zeta[0,1]) or initial states (y0.theta1)")
    add_parameter_options(p, params_file=False)
    p.add_argument("--init", action="append", default=[], metavar="NAME=VALUE",
                   help="initial guess of a free parameter (JSON value); on a coordinate or rate (theta1, phi_dot) "
                        "the fixed initial state, as --y0")
    p.add_argument("--y0", action="append", default=[], metavar="NAME=VALUE", help="fixed initial state, e.g. theta1=0.05 (default rest)")
    p.add_argument("--out", metavar="result.json", help="write the result (JSON, atomically)")
    p.add_argument("--plot", metavar="fit.png", help="plot measured vs simulated and residuals (.png, .pdf, .svg)")
    p.add_argument("--resid", metavar="resid.png",
                   help="plot the residual analysis: autocorrelation and cross-correlation with each input (.png, .pdf, .svg)")
    p.add_argument("--solver", choices=("lm", "adam"), default="lm", help="optimiser: Levenberg-Marquardt (default) or Adam")
    p.add_argument("--starts", type=int_at_least(1), default=1, metavar="K", help="multi-start: K initial guesses in one batch, best kept")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="seed of the extra starting points (>= 0)")
    p.add_argument("--max-steps", type=int_at_least(1), default=None, metavar="N", help="optimiser iterations (default lm 100, adam 2000)")
    p.add_argument("--policy", choices=tuple(MOTOR_POLICIES), default="paper",
                   help="motor voltages when a log has no Va1/Va2: the paper's law (default) or unpowered")
    p.add_argument("--interp", choices=("pchip", "linear"), default="pchip", help="interpolation of the logged inputs")
    add_tolerance_options(p, rtol=FIT_OPTIONS.rtol, atol=FIT_OPTIONS.atol)
    p.add_argument("--quiet", action="store_true", help="no progress output")
    return p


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
    check_output_paths({"--out": args.out, "--plot": args.plot, "--resid": args.resid}, figures=("--plot", "--resid"))
    sets = assignments(args.set, "--set")
    inits = assignments(args.init, "--init")
    y0 = assignments(args.y0, "--y0")
    # As in `twfbip simulate`, `--init` on a coordinate or rate sets the initial state;
    # on a parameter it sets the initial guess. The two sets of names do not overlap.
    for name in [k for k in inits if STATE_NAME_PATTERN.fullmatch(k)]:
        y0[name] = inits.pop(name)
    for name, value in y0.items():
        if not isinstance(value, (int, float)):
            raise UsageError(f"--y0 {name}: expected a number, got {value!r}")
    model = model_from_args(args)
    options = dataclasses.replace(FIT_OPTIONS, rtol=args.rtol, atol=args.atol)
    check_modes(args.modes, sets)
    try:
        base = Params.from_overrides(sets, n_modes=args.modes)
        logs = [load_log(path) for path in args.logs]
        experiments = [
            Experiment(log, model=model, n_modes=base.n_modes, overrides=sets, y0=y0, options=options,
                       interpolation=args.interp, motor=MOTOR_POLICIES[args.policy]())
            for log in logs
        ]
        free = build_free(args.free, experiments, inits)
    except (LogError, ParameterError, FreeParameterError, ExperimentError) as e:
        raise UsageError(str(e)) from None
    for log in logs:
        say(f"{log.path}: {len(log)} samples over {log.t[-1] - log.t[0]:g} s, outputs {', '.join(log.output_names)}")
    try:
        problem = Problem.build(experiments, free)
    except ExperimentError as e:
        raise UsageError(str(e)) from None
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
    analysis = analyse_logs(logs, result.simulated)
    print(analysis.summary)
    if not analysis.adequate:
        print(f"twfbip fit: warning: the residuals say the model misses something: {analysis.reason}", file=sys.stderr)
    writers = (
        (args.out, lambda p: write_json(p, {**result.to_json(), **analysis.to_json()})),
        (args.plot, lambda p: plot_fit(result, p)),
        (args.resid, lambda p: plot_residuals(analysis, p)),
    )
    return write_results(writers, "twfbip fit", say)


def main(argv: list[str]) -> int:
    """Entry point of `twfbip fit`; `argv` excludes the subcommand name."""
    return run(build_parser().parse_args(argv))
