"""`twfbip fit`: identify parameters from test logs (`sysid` on the command line).

    twfbip fit LOG.csv [LOG2.csv ...] --rig {clamped,robot,planar} --free NAMES
        [--modes N] [--set NAME=VALUE]... [--init NAME=VALUE]... [--y0 NAME=VALUE]...
        [--out result.json] [--plot fit.png] [--solver {lm,adam}] [--starts K]
        [--shooting SECONDS [--hold-motor]] [--policy {paper,none,GAINS.json}]

Values of `--set`/`--init` are JSON (`--set 'zeta=[[0.01,0.02],[0.01,0.02]]'`).
Exit status: 0 fitted, 1 the fit failed (nothing written), 2 bad input (one line on
stderr naming the file, row, column or parameter).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np

from twfbip_jax.digital import DigitalController, load_controller
from twfbip_jax.files import OutputPathError, check_writable, write_json, write_with_fallback
from twfbip_jax.params import ParameterError, Params
from twfbip_jax.policies import NoMotor, PaperLaw
from twfbip_jax.state import STATE_NAME_PATTERN

from sysid.experiment import FIT_OPTIONS, Experiment, ExperimentError
from sysid.free import FreeParameterError, build_free
from sysid.logs import LogError, load_log
from sysid.plots import plot_fit
from sysid.residuals import FAILED_RESIDUAL, Problem
from sysid.result import fit_percent, summarize
from sysid.solvers import run_solver, start_points

from .args import (
    EXIT_FAILED,
    EXIT_OK,
    Parser,
    UsageError,
    add_model_options,
    add_parameter_options,
    add_tolerance_options,
    assignments,
    int_at_least,
    model_from_args,
    positive_float,
)

PLOT_FORMATS = (".png", ".pdf", ".svg")
MOTOR_POLICIES = {"paper": PaperLaw, "none": NoMotor}
DIVERGED_FIT = -300.0  # percent: the tilt error of the replay at the initial guess is 4x the tilt's spread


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
    p.add_argument("--solver", choices=("lm", "adam"), default="lm", help="optimiser: Levenberg-Marquardt (default) or Adam")
    p.add_argument("--starts", type=int_at_least(1), default=1, metavar="K", help="multi-start: K initial guesses in one batch, best kept")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="seed of the extra starting points (>= 0)")
    p.add_argument("--max-steps", type=int_at_least(1), default=None, metavar="N", help="optimiser iterations (default lm 100, adam 2000)")
    p.add_argument("--policy", default="paper", metavar="{paper,none,GAINS.json}",
                   help="motor voltages when a log has no Va1/Va2: the paper's law (default) or unpowered; a gains "
                        "file (docs/shooting.md) closes the loop with that digital controller instead of replaying Va1/Va2")
    p.add_argument("--shooting", type=positive_float, default=None, metavar="SECONDS",
                   help="multiple shooting: cut each log into segments of this length, each from its own estimated "
                        "state (for logs whose open-loop replay diverges, e.g. the balancing robot; docs/shooting.md)")
    p.add_argument("--hold-motor", action="store_true",
                   help="with --shooting: Va1/Va2 are a digital controller's output, held from each sample to the next")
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
    try:
        for path, option in ((args.out, "--out"), (args.plot, "--plot")):
            if path is not None:
                check_writable(path, option)
    except OutputPathError as e:
        raise UsageError(str(e)) from None
    if args.plot is not None and not args.plot.lower().endswith(PLOT_FORMATS):
        raise UsageError(f"--plot {args.plot}: unsupported format; expected one of {', '.join(PLOT_FORMATS)}")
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
    if args.hold_motor and args.shooting is None:
        raise UsageError("--hold-motor needs --shooting (single shooting interpolates the logged inputs: --interp)")
    if args.shooting is not None and (args.solver != "lm" or args.starts > 1):
        raise UsageError("--shooting runs its own Levenberg-Marquardt from one start: drop --solver adam / --starts")
    try:
        base = Params.from_overrides(sets, n_modes=args.modes)
        motor = motor_policy(args.policy, base.n_modes)
        logs = [load_log(path) for path in args.logs]
        experiments = [
            Experiment(log, model=model, n_modes=base.n_modes, overrides=sets, y0=y0, options=options,
                       interpolation=args.interp, motor=motor)
            for log in logs
        ]
        free = build_free(args.free, experiments, inits)
    except (LogError, ParameterError, FreeParameterError, ExperimentError, ValueError) as e:
        raise UsageError(str(e)) from None
    if args.shooting is not None:
        return run_shooting(args, experiments, free, say)
    for log in logs:
        say(f"{log.path}: {len(log)} samples over {log.t[-1] - log.t[0]:g} s, outputs {', '.join(log.output_names)}")
    try:
        problem = Problem.build(experiments, free)
    except ExperimentError as e:
        raise UsageError(str(e)) from None
    z0 = start_points(len(free), args.starts, seed=args.seed)
    if diverges_open_loop(experiments, free, z0[0], say):
        return EXIT_FAILED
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
              f"simulated robot fell); no result written{_unstable_hint(experiments)}", file=sys.stderr)
        return EXIT_FAILED
    if not out.converged:
        print(f"twfbip fit: error: the fit did not converge: {out.message}; no result written "
              f"(try --max-steps, --init closer to the solution, or --starts){_unstable_hint(experiments)}",
              file=sys.stderr)
        return EXIT_FAILED
    result = summarize(problem, experiments, out)
    _print_summary(result)
    status = EXIT_OK
    for path, write in ((args.out, result.write_json), (args.plot, lambda p: plot_fit(result, p))):
        if path and not write_with_fallback(write, path, "twfbip fit"):
            status = EXIT_FAILED
        elif path:
            say(f"wrote {path}")
    return status


def motor_policy(name: str, n: int):
    """`--policy`: a named law, or a gains file's digital controller (closed loop)."""
    if name in MOTOR_POLICIES:
        return MOTOR_POLICIES[name]()
    if not name.lower().endswith(".json"):
        raise UsageError(f"--policy {name}: expected paper, none or a gains file GAINS.json")
    return load_controller(name, n)


def _unstable_hint(experiments) -> str:
    if not experiments[0].model.rig.can_fall or isinstance(experiments[0].motor, DigitalController):
        return ""
    return ("; the robot is unstable open loop, so replaying logged voltages diverges: use --shooting SECONDS "
            "(multiple shooting, e.g. --shooting 0.5) or --policy GAINS.json (closed loop with the known controller)")


def diverges_open_loop(experiments, free, z0, say) -> bool:
    """Single shooting of a rig that can fall: refuse at once when the replay at the initial guess falls."""
    hint = _unstable_hint(experiments)
    if not hint:
        return False
    values = np.asarray(free.values(z0))
    for k, exp in enumerate(experiments):
        D = free.state_matrix(exp, k)
        y0 = exp.initial_state() + D.T @ np.where(np.any(D != 0, axis=1), values, 0.0)
        sim = exp.simulate(free.params(exp.params, values), y0)
        if bool(sim.fell):
            print(f"twfbip fit: error: {exp.log.path}: replaying the logged inputs open loop from the initial guess, "
                  f"the simulated robot falls at t = {float(sim.t_fall):.3g} s of {exp.times[-1]:.3g} s{hint}",
                  file=sys.stderr)
            return True
        # Still standing but already far off: a fit % of the tilt below DIVERGED_FIT means the
        # replay's error is several times the logged tilt's own variation (not a poor guess).
        for name in ("theta1", "theta2"):
            if name in exp.log.outputs:
                fit = fit_percent(exp.log.outputs[name], np.asarray(sim.output(name)))
                if fit < DIVERGED_FIT:
                    print(f"twfbip fit: error: {exp.log.path}: replaying the logged inputs open loop from the initial "
                          f"guess, the simulated {name} departs from the log (fit {fit:.0f} %){hint}", file=sys.stderr)
                    return True
    return False


def run_shooting(args, experiments, free, say) -> int:
    """`--shooting`: the multiple-shooting fit, its summary and its result file."""
    from sysid import shooting

    say(f"multiple shooting: segments of {args.shooting:g} s, {len(free)} free values ({', '.join(free.labels)}) "
        "and every segment's state; the first call compiles (minutes)")
    started = time.perf_counter()
    try:
        fit = shooting.fit(experiments, free, args.shooting, hold=args.hold_motor, progress=not args.quiet,
                           **({} if args.max_steps is None else {"max_steps": args.max_steps}))
    except (shooting.ShootingError, ExperimentError) as e:
        raise UsageError(str(e)) from None
    say(f"solver finished in {time.perf_counter() - started:.1f} s")
    result = shooting.summarize(fit, experiments)
    if not fit.converged:
        print(f"twfbip fit: error: the multiple-shooting fit did not converge: {result.message}; no result written "
              "(try --max-steps or shorter --shooting segments)", file=sys.stderr)
        return EXIT_FAILED
    _print_summary(result)
    data = {**result.to_json(), "shooting": shooting.report(fit)}
    status = EXIT_OK
    for path, write in ((args.out, lambda p: write_json(p, data)), (args.plot, lambda p: plot_fit(result, p))):
        if path and not write_with_fallback(write, path, "twfbip fit"):
            status = EXIT_FAILED
        elif path:
            say(f"wrote {path}")
    return status


def main(argv: list[str]) -> int:
    """Entry point of `twfbip fit`; `argv` excludes the subcommand name."""
    return run(build_parser().parse_args(argv))
