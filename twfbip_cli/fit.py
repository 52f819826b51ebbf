"""`twfbip fit`: identify parameters from test logs (`sysid` on the command line).

    twfbip fit LOG.csv [LOG2.csv ...] --rig {clamped,robot,planar} --free NAMES
        [--modes N] [--set NAME=VALUE]... [--init NAME=VALUE]... [--y0 NAME=VALUE]...
        [--outputs NAMES] [--intersample CHANNEL=KIND]... [--noise NAME=SIGMA]...
        [--out result.json] [--plot fit.png] [--resid resid.png] [--optimizer {lm,adam}] [--starts K]
        [--max-iterations N] [--ode-steps {grid,adaptive}] [--shooting SECONDS] [--policy {paper,none,GAINS.json}]
        [--prior 'NAME~DIST(a,b)']... [--bootstrap B [--bootstrap-kind {parametric,residual}]]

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

import numpy as np

from twfbip_jax.control.digital import load_controller
from twfbip_jax.physics.params import ParameterError, Params
from twfbip_jax.structure.state import STATE_NAME_PATTERN

from sysid.data.inputs import DEFAULT_INTERSAMPLE, KINDS
from sysid.data.logs import OUTPUT_COLUMNS, LogError, UnknownColumnError, load_log
from sysid.data.sidecar import SidecarError, load_sidecar
from sysid.problem.robust import Loss, LossError
from sysid.fitting import (
    Adam, FitError, FitSettings, LevenbergMarquardt, ShootingSettings, StartStateError, fit,
)
from sysid.problem.experiment import FIT_OPTIONS, STEPS, ExperimentError, ZeroOutputError
from sysid.problem.fitted import MOTOR_POLICIES
from sysid.problem.free import FreeParameterError, FreeParameters, build_free, split_names
from sysid.shooting.multiple import ShootingError
from sysid.solvers.progress import Progress, ProgressBar
from sysid.solvers.status import Status

from .aliases import deprecated_alias
from .args import (
    EXIT_FAILED,
    Parser,
    UsageError,
    add_log_options,
    add_model_options,
    add_parameter_options,
    add_tolerance_options,
    assignments,
    check_memory,
    check_modes,
    check_output_paths,
    int_at_least,
    model_from_args,
    positive_float,
    say_on_stderr,
    write_results,
)


def _plot_fit(result, path) -> None:
    # The figures' modules are imported when a figure is asked for: matplotlib is about 2 s
    # of the command's start, which a fit without --plot or --resid need not pay.
    from sysid.results.plots import plot_fit

    plot_fit(result, path)


def _plot_residuals(analysis, path) -> None:
    from sysid.results.residual_plots import plot_residuals

    plot_residuals(analysis, path)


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
                   help="initial guess of a free parameter, JSON value (y0.theta1 for a free initial state; default: "
                        "its --set, sidecar or paper value)")
    p.add_argument("--y0", action="append", default=[], metavar="NAME=VALUE",
                   help="fixed initial state, e.g. theta1=0.05 (default rest)")
    p.add_argument("--out", metavar="result.json", help="write the result (JSON, atomically; default: not written)")
    p.add_argument("--plot", metavar="fit.png",
                   help="plot measured vs simulated and residuals (.png, .pdf, .svg; default: none)")
    p.add_argument("--resid", metavar="resid.png",
                   help="plot the residual analysis: autocorrelation and cross-correlation with each input "
                        "(.png, .pdf, .svg; default: none)")
    p.add_argument("--optimizer", choices=("lm", "adam"), default="lm",
                   help="optimiser: Levenberg-Marquardt (default) or Adam")
    deprecated_alias(p, "--solver", "--optimizer")
    p.add_argument("--starts", type=int_at_least(1), default=1, metavar="K",
                   help="multi-start: K initial guesses in one batch, best kept (default 1)")
    p.add_argument("--seed", type=int_at_least(0), default=0,
                   help="seed of the command's random numbers: the extra starting points of --starts (default 0)")
    p.add_argument("--max-iterations", type=int_at_least(1), default=None, metavar="N",
                   help="optimiser iterations at most (default lm 100, adam 1000)")
    deprecated_alias(p, "--max-steps", "--max-iterations")
    p.add_argument("--policy", default="paper", metavar="{paper,none,GAINS.json}",
                   help="motor voltages when a log has no Va1/Va2: the paper's law (default) or unpowered; a gains "
                        "file (docs/shooting.md) closes the loop with that digital controller instead of replaying Va1/Va2")
    p.add_argument("--shooting", type=positive_float, default=None, metavar="SECONDS",
                   help="multiple shooting: cut each log into segments of this length, each from its own estimated "
                        "state (for logs whose open-loop replay diverges, e.g. the balancing robot; docs/shooting.md; "
                        "default: single shooting)")
    p.add_argument("--outputs", metavar="NAMES", default=None,
                   help="comma list of the output columns to fit (default: every output column of the log)")
    p.add_argument("--intersample", action="append", default=[], metavar="[CHANNEL=]KIND",
                   help=f"intersample behaviour of the logged inputs, KIND for all of them or CHANNEL=KIND for one "
                        f"(V1, V2, Va1, Va2): {', '.join(KINDS)}, as MATLAB's iddata InterSample; zoh holds each "
                        "sample until the next, exactly (Va1=zoh and Va2=zoh: a digital controller's held output, "
                        "also under --shooting); spline the C2 cubic spline (a smooth input's best reading), pchip the "
                        "shape-preserving cubic; default auto (spline, or pchip for a channel with a step), or the sidecar's")
    deprecated_alias(p, "--interp", "--intersample", says="--intersample KIND", choices=KINDS + ("linear",),
                     convert=lambda kind: ["foh" if kind == "linear" else kind])
    deprecated_alias(p, "--hold-motor", "--intersample", says="--intersample Va1=zoh --intersample Va2=zoh",
                     nargs=0, convert=lambda _: ["Va1=zoh", "Va2=zoh"])
    p.add_argument("--noise", action="append", default=[], metavar="NAME=SIGMA",
                   help="known noise standard deviation of an output [its SI unit] (default: every output's is "
                        "estimated)")
    p.add_argument("--loss", default="squared", metavar="{squared,huber[:K],cauchy[:K]}",
                   help="loss on the residuals (default squared: least squares); huber or cauchy down-weight spikes "
                        "(K in noise sigmas, default 1.345 and 2.385), by iteratively reweighted least squares with "
                        "standard errors from the robust (sandwich) covariance; single and multiple shooting")
    p.add_argument("--ode-steps", choices=STEPS, default="grid",
                   help="ODE steps of the fit: fixed on the sample grid, checked against the adaptive solve (default; "
                        "a cost smooth in the parameters), or adaptive")
    deprecated_alias(p, "--steps", "--ode-steps")
    add_tolerance_options(p, rtol=FIT_OPTIONS.rtol, atol=FIT_OPTIONS.atol)
    p.add_argument("--prior", action="append", default=[], metavar="'NAME~DIST(a,b)'",
                   help="prior of a free value, making the fit a MAP estimate: normal(mean, sd), lognormal(median, "
                        "factor) or uniform(lo, hi) (bounds); repeatable (default: none, maximum likelihood; "
                        "docs/uncertainty.md)")
    p.add_argument("--bootstrap", type=int_at_least(2), default=None, metavar="B",
                   help="refit B bootstrap replicates of the logs as one batch and add percentile intervals to the "
                        "result (default: no bootstrap)")
    p.add_argument("--bootstrap-kind", choices=("parametric", "residual"), default="parametric",
                   help="replicates: the fit plus fresh noise of the noise model, or plus its residuals resampled in "
                        "blocks (default parametric)")
    p.add_argument("--bootstrap-chunk", type=int_at_least(1), default=32, metavar="N",
                   help="replicates refitted at a time; fewer need less memory (default 32)")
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
        print(f"note: {result.identifiability.note.replace('fix some of them', 'fix some of them (--set)')}", file=file)


def settings_from_args(args: argparse.Namespace) -> tuple[list, FreeParameters, FitSettings]:
    """The logs (as experiments: sidecars merged under the options), the free list and the settings."""
    sets = assignments(args.set, "--set")
    inits = assignments(args.init, "--init")
    y0 = assignments(args.y0, "--y0")
    # `--init` is an initial guess; on a coordinate or rate it was once the fixed initial
    # state (as `--y0`), and still is for one release, with a note of the new spelling.
    for name in [k for k in inits if STATE_NAME_PATTERN.fullmatch(k)]:
        y0[name] = inits.pop(name)
        print(f"twfbip fit: --init {name}=... as an initial state is deprecated and goes in the next release; "
              f"use --y0 {name}={y0[name]}", file=sys.stderr)
    for name, value in y0.items():
        if not isinstance(value, (int, float)):
            raise UsageError(f"--y0 {name}: expected a number, got {value!r}")
    if args.shooting is not None and (args.optimizer != "lm" or args.starts > 1):
        raise UsageError("--shooting runs its own Levenberg-Marquardt from one start: drop --optimizer adam / --starts")
    check_modes(args.modes, sets)
    outputs = output_names(args.outputs)
    every_input, intersample = _intersample(args.intersample)
    noise = assignments(args.noise, "--noise", json_values=False)
    steps = {} if args.max_iterations is None else {"max_steps": args.max_iterations}
    solver = LevenbergMarquardt(**steps) if args.optimizer == "lm" else Adam(**steps)
    if args.prior:
        solver = _map_solver(args, steps)
    settings = FitSettings(
        solver=solver, starts=args.starts, seed=args.seed, init=inits,
        shooting=None if args.shooting is None else ShootingSettings(args.shooting, hold=False),
        options=dataclasses.replace(FIT_OPTIONS, rtol=args.rtol, atol=args.atol), noise=noise, outputs=outputs,
        steps=args.ode_steps, loss=_loss(args.loss),
    )
    try:
        base = Params.from_overrides(sets, n_modes=args.modes)
        motor = motor_policy(args.policy, base.n_modes)
        experiments = []
        for path in args.logs:
            log, side = load_log(path, outputs, allow_slow_sampling=args.allow_slow_sampling), _sidecar(path)
            experiments.append(dataclasses.replace(settings, model=_model(args, log, side), n_modes=base.n_modes,
                                                   fixed={**side_params(side), **sets}, y0=y0, motor=motor,
                                                   intersample={**_all(DEFAULT_INTERSAMPLE), **side_field(side, "intersample"),
                                                                **_all(every_input), **intersample},
                                                   noise={**side_field(side, "noise"), **noise},
                                                   measurement=side_field(side, "measurement"),
                                                   quantum=side_field(side, "quantum")).experiment(log))
        unknown_noise = [k for k in noise if not any(k in e.log.outputs for e in experiments)]
        if unknown_noise:
            raise UsageError(f"--noise {unknown_noise[0]}: not a fitted output of any log")
        free = build_free(args.free, experiments, inits)
        if settings.shooting is not None:
            # Held motor voltages (a digital controller's output) are the zoh of Va1 and Va2:
            # multiple shooting then steps exactly at each change.
            hold = all(e.kinds["Va1"] == e.kinds["Va2"] == "zoh" for e in experiments if e.log.motor is not None)
            settings = dataclasses.replace(settings, shooting=ShootingSettings(args.shooting, hold=hold))
    except ZeroOutputError as e:
        kept = [n for n in log.output_names if n not in e.zero]
        raise UsageError(f"{e}; fit the other columns with --outputs {','.join(kept)}" if kept else str(e)) from None
    except UnknownColumnError as e:
        raise UsageError(f"{e} (--outputs NAMES)") from None
    except (LogError, ParameterError, ExperimentError, SidecarError) as e:
        raise UsageError(str(e)) from None
    except FreeParameterError as e:
        raise UsageError(_free_error(e)) from None
    return experiments, free, settings


def run(args: argparse.Namespace) -> int:
    check_output_paths({"--out": args.out, "--plot": args.plot, "--resid": args.resid}, figures=("--plot", "--resid"))
    experiments, free, settings = settings_from_args(args)
    if args.bootstrap and args.shooting is not None:
        raise UsageError("--bootstrap refits single-shooting fits: drop --shooting")
    if args.prior:
        from sysid.uncertainty.priors import PriorError, Priors

        try:  # every prior on a free value, said now rather than after the checks and the grid
            Priors.build(args.prior, free.labels)
        except PriorError as e:
            raise UsageError(f"--{e}") from None
    for exp in experiments:
        if exp.log.retimed:
            dt = float(exp.log.t[1] - exp.log.t[0])
            print(f"twfbip fit: note: {exp.log.path}: sample times read on a uniform grid of {dt:.6g} s (the logged "
                  f"ones are up to {100 * exp.log.retimed:.2g} % of an interval off it: rounded timestamps)",
                  file=sys.stderr)
    if settings.shooting is None:
        for exp in experiments:
            if exp.log.ignored:
                ignored = exp.log.ignored
                shown = ", ".join(ignored[:8]) + (f" and {len(ignored) - 8} more" if len(ignored) > 8 else "")
                print(f"twfbip fit: note: {exp.log.path}: columns not fitted, ignored: {shown}", file=sys.stderr)
            for line in exp.intersample_warnings():
                print(f"twfbip fit: warning: {line.replace('(intersample ', '(--intersample ')}", file=sys.stderr)
    progress = Progress() if args.quiet else ProgressBar()
    try:
        result = fit(experiments, free, settings, progress)
    except StartStateError as e:
        raise UsageError("; ".join(f"{m.message()}: set --y0 {m.name}={m.logged_state:.6g}, or estimate it with --free "
                                   f"...,y0.{m.name} (or, if the sensor reads an offset, --free ...,offset.{m.name})"
                                   for m in e.mismatches) + _unstable_hint(experiments)) from None
    except ShootingError as e:
        raise UsageError(f"{e}{SHOOTING_HINTS.get(e.reason, '')}") from None
    except (ExperimentError, LogError) as e:
        raise UsageError(str(e)) from None
    except FitError as e:
        hint = _unstable_hint(experiments) if settings.shooting is None else ""
        print(f"twfbip fit: error: {e}{_fit_hint(e, args)}{hint}", file=sys.stderr)
        return EXIT_FAILED
    if args.bootstrap:
        result = _with_bootstrap(result, args, progress.note)
    if args.prior:
        result = dataclasses.replace(result, extra={**result.extra, "priors": list(args.prior)})
    return _report_and_write(result, args, progress.note)


def _map_solver(args: argparse.Namespace, steps: dict):
    """`--prior`: the MAP fit (`sysid.uncertainty.priors.MAP`), its priors checked now."""
    from sysid.uncertainty.priors import MAP, PriorError, PriorSpec

    if args.optimizer != "lm" or args.shooting is not None:
        raise UsageError("--prior needs the single-shooting Levenberg-Marquardt fit: drop --optimizer adam / --shooting")
    for text in args.prior:
        try:
            PriorSpec.parse(text)
        except PriorError as e:
            raise UsageError(f"--{e}") from None
    return MAP(tuple(args.prior), **steps)


def _with_bootstrap(result, args: argparse.Namespace, say):
    """`--bootstrap B`: the replicates refitted as one batch; percentile intervals into the result."""
    from sysid.uncertainty.bootstrap import bootstrap, z_of_values

    problem = result.problem
    chunk = min(args.bootstrap_chunk, args.bootstrap)
    # The batch holds every replicate's outputs and, per row of a chunk, residuals and a Jacobian
    # with a tangent per free value: what the vmapped solve keeps alive at once (a few copies).
    samples = sum(int(np.prod(np.shape(d.measured))) for d in problem.experiments)
    need = 8 * samples * (args.bootstrap + 6 * chunk * (len(result.labels) + 2))
    check_memory(need, f"--bootstrap {args.bootstrap} (--bootstrap-chunk {chunk}) of {samples} samples",
                 "use a smaller --bootstrap-chunk or fewer replicates")
    say(f"bootstrap: {args.bootstrap} {args.bootstrap_kind} replicates, {chunk} at a time; the first batch compiles")
    boot = bootstrap(problem, z_of_values(problem.free, result.values), result.simulated, args.bootstrap,
                     kind=args.bootstrap_kind, seed=args.seed, chunk=chunk, say=say)
    say(f"bootstrap finished in {boot.seconds:.1f} s ({int(boot.converged.sum())} of {boot.replicates} converged)")
    print(f"{'parameter':<16} {'bootstrap stderr':>16} {'bootstrap 95 % interval':>29}")
    for label, se, (lo, hi) in zip(result.labels, boot.stderr, boot.ci95):
        print(f"{label:<16} {se:16.3g}   [{lo:12.6g}, {hi:12.6g}]")
    estimates = result.to_json()["estimates"]
    return dataclasses.replace(result, extra={**result.extra, "bootstrap": boot.to_json(estimates)})


# What to change on the command line when the logs or options do not allow multiple shooting.
SHOOTING_HINTS = {
    "segment": " (a longer --shooting)",
    "free_state": " (drop the y0.* entries of --free)",
    "controller": " (drop --policy GAINS.json, or drop --shooting; --intersample Va1=zoh --intersample Va2=zoh holds "
                  "the logged Va1, Va2)",
    "hold": " (drop --intersample Va1=zoh / Va2=zoh)",
    "delay": " (--init delay.COL=S near where it went: the segments reach back 1.5 times a delay's start; or, "
             "on a log whose open-loop replay holds, drop --shooting)",
}


def _loss(text: str) -> Loss:
    try:
        return Loss.parse(text)
    except LossError as e:
        raise UsageError(str(e)) from None


def _fit_hint(e: FitError, args: argparse.Namespace) -> str:
    """What to try, in the options' words, after a fit that gives no estimate."""
    if e.kind == "diverges":
        return ""
    if e.kind == "failed":
        return "; no result written"
    if args.shooting is not None:
        return "; no result written (try --max-iterations or shorter --shooting segments)"
    # A stall means no nearby point has a lower cost at the solver's accuracy: on a
    # model that misses dynamics the residuals are large and the adaptive solve's
    # jitter (relative 1e-3 of the cost at rtol 1e-6) hides the step's decrease.
    if e.status is Status.STALLED:
        return (f"; no result written (the ODE solver's jitter at rtol {args.rtol:g} hides the cost's decrease: try "
                "--rtol 1e-9 --atol 1e-13)")
    return "; no result written (try --max-iterations, --init closer to the solution, or --starts)"


def _free_error(e: FreeParameterError) -> str:
    """A free-list or initial-guess error in the options' words."""
    if e.init is not None:
        detail = e.detail.replace("(fix the others' values)", "(fix values with --set)")
        return f"--init {e.init}: {detail}"
    return str(e).replace("(give an initial guess)", "(use --init)")


def _report_and_write(result, args, say) -> int:
    """The summary, the residual analysis and the adequacy warnings; then the result files."""
    _print_summary(result)
    print(result.analysis.summary)
    if "robust" in result.extra:
        robust = result.extra["robust"]
        counts = [f"{n} {v['outliers']} ({v['down_weighted']} down-weighted)" for log in robust["logs"]
                  for n, v in log.items() if v["down_weighted"]]
        print(f"robust loss {robust['loss']}: outliers (weight < {robust['outlier_weight']:g}) per column: "
              + (", ".join(counts) or "none"))
    for reason in result.extra["adequacy"]["reasons"]:
        print(f"twfbip fit: warning: inadequate fit: {reason}", file=sys.stderr)
    writers = (
        (args.out, result.write_json),
        (args.plot, lambda p: _plot_fit(result, p)),
        (args.resid, lambda p: _plot_residuals(result.analysis, p)),
    )
    # What was written is a result, not progress: said under --quiet too.
    return write_results(writers, "twfbip fit", say_on_stderr)


def output_names(text: str | None) -> tuple[str, ...] | None:
    if text is None:
        return None
    names = split_names(text)
    bad = [n for n in names if n not in OUTPUT_COLUMNS]
    if bad or not names:
        raise UsageError(f"--outputs {text!r}: {'unknown output ' + repr(bad[0]) if bad else 'no output'}; "
                         f"expected a comma list of {', '.join(OUTPUT_COLUMNS)}")
    return tuple(names)


def _intersample(items: list[str]) -> tuple[str | None, dict[str, str]]:
    """`--intersample`: the KIND given for every input (or None), and the per-channel ones."""
    from sysid.data.inputs import channel_kinds

    every: str | None = None
    out: dict[str, str] = {}
    for item in items:
        name, sep, kind = (x.strip() for x in item.partition("="))
        if not sep:
            if name not in KINDS:
                raise UsageError(f"--intersample {item!r}: expected KIND or CHANNEL=KIND, KIND one of "
                                 f"{', '.join(KINDS)}")
            every = name
            continue
        if not name:
            raise UsageError(f"--intersample {item!r}: expected KIND or CHANNEL=KIND")
        if name in out:
            raise UsageError(f"--intersample {name}: given twice")
        out[name] = kind
    try:
        channel_kinds(out)
    except ValueError as e:
        raise UsageError(f"--intersample: {e}") from None
    return every, out


def _all(kind: str | None) -> dict[str, str]:
    from twfbip_jax.structure.outputs import INPUT_CHANNELS

    return {} if kind is None else {c: kind for c in INPUT_CHANNELS}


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
    if not experiments[0].model.rig.can_fall or experiments[0].motor.holds_samples:
        return ""
    return ("; the robot is unstable open loop, so replaying logged voltages diverges: use --shooting SECONDS "
            "(multiple shooting, e.g. --shooting 0.5) or --policy GAINS.json (closed loop with the known controller)")


def main(argv: list[str]) -> int:
    """Entry point of `twfbip fit`; `argv` excludes the subcommand name."""
    return run(build_parser().parse_args(argv))
