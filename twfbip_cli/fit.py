"""`twfbip fit`: identify parameters from test logs (`sysid` on the command line).

    twfbip fit LOG.csv [LOG2.csv ...] --rig {clamped,robot,planar} --free NAMES
        [--modes N] [--set NAME=VALUE]... [--init NAME=VALUE]... [--y0 NAME=VALUE]...
        [--outputs NAMES] [--intersample CHANNEL=KIND]... [--noise NAME=SIGMA]...
        [--out result.json] [--plot fit.png] [--resid resid.png] [--solver {lm,adam}] [--starts K]
        [--shooting SECONDS [--hold-motor]] [--policy {paper,none,GAINS.json}]

Values of `--set`/`--init` are JSON (`--set 'zeta=[[0.01,0.02],[0.01,0.02]]'`). A
sidecar `LOG.json` beside a log gives its rig, fixed parameters, intersample
behaviours, units and noise (`sysid.data.sidecar`); the options override it. The residual
analysis (`sysid.results.residual_analysis`, MATLAB's `resid`) goes into the JSON
(`residual_analysis`) and `--resid`'s figure; it is one of the adequacy checks. Exit
status: 0 fitted (an inadequate fit warns and is still written), 1 the fit failed
(nothing written), 2 bad input (one line on stderr naming the file, row, column,
key or parameter).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np

from twfbip_jax.control.digital import DigitalController, load_controller
from twfbip_jax.physics.params import ParameterError, Params
from twfbip_jax.inputs.signals import INTERSAMPLE
from twfbip_jax.structure.state import STATE_NAME_PATTERN

from sysid.results.adequacy import adequacy
from sysid.problem.experiment import FIT_OPTIONS, STEPS, Experiment, ExperimentError
from sysid.problem.fitted import MOTOR_POLICIES
from sysid.problem.free import FreeParameterError, build_free, split_names
from sysid.problem.grid import check_grid
from sysid.data.logs import OUTPUT_COLUMNS, LogError, load_log
from sysid.problem.noise import fit_noise
from sysid.results.plots import plot_fit
from sysid.results.residual_analysis import analyse_logs
from sysid.results.residual_plots import plot_residuals
from sysid.problem.residuals import Problem
from sysid.results.result import fit_percent, summarize
from sysid.data.sidecar import SidecarError, load_sidecar
from sysid.solvers.registry import run_solver, start_points
from sysid.problem.start_state import start_mismatches

from .args import (
    EXIT_FAILED,
    Parser,
    UsageError,
    add_log_options,
    add_model_options,
    add_parameter_options,
    add_tolerance_options,
    assignments,
    check_modes,
    check_output_paths,
    int_at_least,
    model_from_args,
    positive_float,
    write_results,
)

DIVERGED_FIT = -300.0  # percent: the tilt error of the replay at the initial guess is 4x the tilt's spread


def build_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="twfbip fit",
        description="Fit model parameters to measured logs (CSV, see docs/log_format.md) and report "
        "estimates with standard errors, 95 % intervals and fit percent.",
    )
    p.add_argument("logs", nargs="+", metavar="LOG.csv", help="one or more log files, fitted jointly")
    add_model_options(p, rig_default=None)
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
    p.add_argument("--policy", default="paper", metavar="{paper,none,GAINS.json}",
                   help="motor voltages when a log has no Va1/Va2: the paper's law (default) or unpowered; a gains "
                        "file (docs/shooting.md) closes the loop with that digital controller instead of replaying Va1/Va2")
    p.add_argument("--shooting", type=positive_float, default=None, metavar="SECONDS",
                   help="multiple shooting: cut each log into segments of this length, each from its own estimated "
                        "state (for logs whose open-loop replay diverges, e.g. the balancing robot; docs/shooting.md)")
    p.add_argument("--hold-motor", action="store_true",
                   help="with --shooting: Va1/Va2 are a digital controller's output, held from each sample to the next")
    p.add_argument("--outputs", metavar="NAMES", default=None,
                   help="comma list of the output columns to fit (default: every output column of the log)")
    p.add_argument("--interp", choices=INTERSAMPLE + ("linear",), default="pchip",
                   help="intersample behaviour of every logged input (default pchip; linear is foh)")
    p.add_argument("--intersample", action="append", default=[], metavar="CHANNEL=KIND",
                   help=f"intersample behaviour of one input (V1, V2, Va1, Va2): {', '.join(INTERSAMPLE)}, as MATLAB's "
                        "iddata InterSample; zoh holds each sample until the next, exactly")
    p.add_argument("--noise", action="append", default=[], metavar="NAME=SIGMA",
                   help="known noise standard deviation of an output [its SI unit]; the others are estimated")
    p.add_argument("--steps", choices=STEPS, default="grid",
                   help="ODE steps of the fit: fixed on the sample grid, checked against the adaptive solve (default; "
                        "a cost smooth in the parameters), or adaptive")
    add_tolerance_options(p, rtol=FIT_OPTIONS.rtol, atol=FIT_OPTIONS.atol)
    p.add_argument("--quiet", action="store_true", help="no progress output")
    add_log_options(p)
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
    options = dataclasses.replace(FIT_OPTIONS, rtol=args.rtol, atol=args.atol)
    if args.hold_motor and args.shooting is None:
        raise UsageError("--hold-motor needs --shooting (single shooting reads the logged inputs as --intersample says)")
    if args.shooting is not None and (args.solver != "lm" or args.starts > 1):
        raise UsageError("--shooting runs its own Levenberg-Marquardt from one start: drop --solver adam / --starts")
    check_modes(args.modes, sets)
    outputs = _output_names(args.outputs)
    intersample = _intersample(args.intersample)
    noise = assignments(args.noise, "--noise", json_values=False)
    try:
        base = Params.from_overrides(sets, n_modes=args.modes)
        motor = motor_policy(args.policy, base.n_modes)
        logs = [load_log(path, outputs, allow_slow_sampling=args.allow_slow_sampling) for path in args.logs]
        sidecars = [_sidecar(path) for path in args.logs]
        experiments = [
            Experiment(log, model=_model(args, log, side), n_modes=base.n_modes, overrides={**side_params(side), **sets},
                       y0=y0, options=options, intersample={**_all(args.interp), **side_field(side, "intersample"), **intersample},
                       motor=motor, steps=args.steps,
                       noise={k: v for k, v in {**side_field(side, "noise"), **noise}.items() if k in log.outputs})
            for log, side in zip(logs, sidecars)
        ]
        unknown_noise = [k for k in noise if not any(k in log.outputs for log in logs)]
        if unknown_noise:
            raise UsageError(f"--noise {unknown_noise[0]}: not a fitted output of any log")
        free = build_free(args.free, experiments, inits)
    except (LogError, ParameterError, FreeParameterError, ExperimentError, SidecarError) as e:
        raise UsageError(str(e)) from None
    if args.shooting is not None:
        return run_shooting(args, experiments, free, say)
    for log in logs:
        say(f"{log.path}: {len(log)} samples over {log.t[-1] - log.t[0]:g} s, outputs {', '.join(log.output_names)}")
        if log.ignored:
            shown = ", ".join(log.ignored[:8]) + (f" and {len(log.ignored) - 8} more" if len(log.ignored) > 8 else "")
            print(f"twfbip fit: note: {log.path}: columns not fitted, ignored: {shown}", file=sys.stderr)
    for exp in experiments:
        for line in exp.intersample_warnings():
            print(f"twfbip fit: warning: {line}", file=sys.stderr)
    for k, exp in enumerate(experiments):
        mismatches = start_mismatches(exp, np.any(free.state_matrix(exp, k) != 0, axis=0))
        if mismatches:
            raise UsageError("; ".join(m.message() for m in mismatches) + _unstable_hint(experiments))
    # Before the fit's grid check, which would integrate a diverging replay several times.
    if diverges_open_loop(experiments, free, start_points(len(free), 1)[0], say):
        return EXIT_FAILED
    try:
        problem = Problem.build(experiments, free)
    except ExperimentError as e:
        raise UsageError(str(e)) from None
    for exp in experiments:
        grid = check_grid(exp)[1]
        say(f"{exp.log.path}: " + (f"fixed steps, {grid.substeps} per sample interval ({grid.n_steps} in all; "
                                   f"off a 1e4 times tighter solve by {grid.error_ratio:.2g} tolerances, the "
                                   f"adaptive solve by {grid.adaptive_error_ratio:.2g})"
                                   if grid.substeps else "adaptive steps"))
    z0 = start_points(len(free), args.starts, seed=args.seed)
    solver_name = {"lm": "Levenberg-Marquardt", "adam": "Adam"}[args.solver]
    say(f"fitting {len(free)} free values ({', '.join(free.labels)}) with {solver_name}"
        f"{f', {args.starts} starts' if args.starts > 1 else ''}; the first call compiles (about a minute)")
    kwargs = {"progress": not args.quiet}
    if args.max_steps is not None:
        kwargs["max_steps"] = args.max_steps
    started = time.perf_counter()
    problem, out, noise_model = fit_noise(problem, experiments, z0, lambda p, z: run_solver(p, z, args.solver, **kwargs))
    say(f"solver finished in {time.perf_counter() - started:.1f} s ({noise_model.rounds} noise-model rounds)")
    if not np.isfinite(out.cost) or problem.failed(out.simulated):
        print("twfbip fit: error: the simulation fails at the solver's final point (solver diverged or the "
              f"simulated robot fell); no result written{_unstable_hint(experiments)}", file=sys.stderr)
        return EXIT_FAILED
    if not out.converged:
        # A stall means no nearby point has a lower cost at the solver's accuracy: on a
        # model that misses dynamics the residuals are large and the adaptive solve's
        # jitter (relative 1e-3 of the cost at rtol 1e-6) hides the step's decrease.
        hint = (f"the ODE solver's jitter at rtol {args.rtol:g} hides the cost's decrease: try --rtol 1e-9 "
                "--atol 1e-13" if out.message.startswith("stalled") else
                "try --max-steps, --init closer to the solution, or --starts")
        print(f"twfbip fit: error: the fit did not converge: {out.message}; no result written "
              f"({hint}){_unstable_hint(experiments)}",
              file=sys.stderr)
        return EXIT_FAILED
    result = summarize(problem, experiments, out, noise_model=True)
    analysis = analyse_logs(logs, result.simulated)
    result = with_reports(result, problem, experiments, noise_model, analysis)
    return _report_and_write(result, analysis, args, say)


def _report_and_write(result, analysis, args, say) -> int:
    """The summary, the residual analysis and the adequacy warnings; then the result files."""
    _print_summary(result)
    print(analysis.summary)
    for reason in result.extra["adequacy"]["reasons"]:
        print(f"twfbip fit: warning: inadequate fit: {reason}", file=sys.stderr)
    writers = (
        (args.out, result.write_json),
        (args.plot, lambda p: plot_fit(result, p)),
        (args.resid, lambda p: plot_residuals(analysis, p)),
    )
    return write_results(writers, "twfbip fit", say)


def with_reports(result, problem, experiments, noise_model, analysis):
    """The result with the noise model, the steps, the residual analysis and the adequacy in its JSON."""
    residuals = [np.asarray(d.residuals(np.asarray(sim))) for d, sim in zip(problem.experiments, result.simulated)]
    extra = {"noise": noise_model.to_json(residuals, [np.asarray(d.mask) for d in problem.experiments]), "iterations_per_round": noise_model.iterations,
             "steps": [check_grid(e)[1].to_json() for e in experiments],
             "residual_analysis": analysis.to_json()["residual_analysis"]}
    result = dataclasses.replace(result, extra=extra)
    verdict = adequacy(result)
    return dataclasses.replace(result, extra={**extra, "adequacy": verdict, "adequate": verdict["adequate"]})


def _output_names(text: str | None) -> tuple[str, ...] | None:
    if text is None:
        return None
    names = split_names(text)
    bad = [n for n in names if n not in OUTPUT_COLUMNS]
    if bad or not names:
        raise UsageError(f"--outputs {text!r}: {'unknown output ' + repr(bad[0]) if bad else 'no output'}; "
                         f"expected a comma list of {', '.join(OUTPUT_COLUMNS)}")
    return tuple(names)


def _intersample(items: list[str]) -> dict[str, str]:
    from sysid.data.inputs import channel_kinds

    out: dict[str, str] = {}
    for item in items:
        name, sep, kind = (x.strip() for x in item.partition("="))
        if not sep or not name:
            raise UsageError(f"--intersample {item!r}: expected CHANNEL=KIND")
        if name in out:
            raise UsageError(f"--intersample {name}: given twice")
        out[name] = kind
    try:
        channel_kinds(out)
    except ValueError as e:
        raise UsageError(f"--intersample: {e}") from None
    return out


def _all(kind: str) -> dict[str, str]:
    from twfbip_jax.structure.outputs import INPUT_CHANNELS

    return {c: kind for c in INPUT_CHANNELS}


def _sidecar(path: str):
    side = load_sidecar(path)
    if side is not None and side.params:
        try:
            Params.from_overrides(side.params)
        except ParameterError as e:
            raise SidecarError(f"{side.path}: key 'params': {e}") from None
    return side


def side_params(side) -> dict:
    return {} if side is None else dict(side.params)


def side_field(side, name: str) -> dict:
    return {} if side is None else dict(getattr(side, name))


def _model(args, log, side):
    rig = args.rig or (side.rig if side is not None else None)
    if rig is None:
        raise UsageError(f"twfbip fit: --rig is required: {log.path} has no sidecar with a 'rig'")
    return model_from_args(argparse.Namespace(**{**vars(args), "rig": rig}))


def motor_policy(name: str, n: int):
    """`--policy`: a named law (`paper`, `none`), or a gains file's digital controller (closed loop)."""
    if name in MOTOR_POLICIES:
        return MOTOR_POLICIES[name]()
    if not name.lower().endswith(".json"):
        raise UsageError(f"--policy {name!r}: expected {', '.join(MOTOR_POLICIES)} or a gains file GAINS.json "
                         "(a digital controller, docs/shooting.md)")
    try:
        return load_controller(name, n)
    except ValueError as e:
        raise UsageError(f"--policy: {e}") from None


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
    from sysid.shooting import multiple as shooting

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
    analysis = analyse_logs([e.log for e in experiments], result.simulated)
    extra = {"steps": [{"kind": "adaptive", "substeps": 0, "n_steps": 0, "error_ratio": None}] * len(experiments),
             "residual_analysis": analysis.to_json()["residual_analysis"], "shooting": shooting.report(fit)}
    result = dataclasses.replace(result, extra=extra)
    verdict = adequacy(result)
    result = dataclasses.replace(result, extra={**extra, "adequacy": verdict, "adequate": verdict["adequate"]})
    return _report_and_write(result, analysis, args, say)


def main(argv: list[str]) -> int:
    """Entry point of `twfbip fit`; `argv` excludes the subcommand name."""
    return run(build_parser().parse_args(argv))
