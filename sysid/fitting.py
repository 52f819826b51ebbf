"""The fit as one call: logs and free parameters in, a `FitResult` out.

    result = sysid.fit([log], "zeta,gamma", FitSettings(model=Model(rig=Clamped())))

`fit` runs what `twfbip fit` runs, in this order: the logs become experiments
(`FitSettings.experiment`); single shooting checks that the log's first samples
agree with the fixed initial state (`start_state`) and, on a rig that can fall,
that the open-loop replay at the initial guess does not diverge (before the step
grid is checked, which would integrate a diverging replay several times); the
step grid is chosen (`grid.check_grid`); each free delay without an initial guess starts
at the lag the data put it (`sensor_starts`); the solver runs inside the noise-model
rounds (`noise.fit_noise`); the result is summarised, and the residual analysis
and the adequacy verdict go into it. Multiple shooting (`FitSettings.shooting`)
replaces the checks, the grid and the noise rounds by its own (`shooting.multiple`)
and is finished the same way.

Errors are exceptions that name the data (log, column, parameter), never an
option of the command line: bad input raises the `ValueError`s of the modules
that check it (`LogError`, `ExperimentError`, `FreeParameterError`,
`StartStateError`, `ShootingError`); a fit that gives no estimate raises `FitError`,
whose `kind` and `status` say why. The command line maps both to its options.
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from sysid.data.logs import Log, LogError, load_log
from sysid.problem.sensor_starts import replayed, start_sensor_terms
from sysid.problem.experiment import Conditions, Experiment, ExperimentError
from sysid.problem.free import FreeParameters, build_free
from sysid.problem.grid import GridCheck, check_grid, check_options
from sysid.problem.noise import fit_noise, resolution
from sysid.problem.robust import Loss
from sysid.problem.residuals import Problem
from sysid.problem.start_state import StartMismatch, start_mismatches
from sysid.results.adequacy import adequacy
from sysid.results.residual_analysis import analyse_logs
from sysid.results.result import FitResult, fit_percent, summarize
from sysid.shooting import multiple as shooting
from sysid.solvers.adam import adam
from sysid.solvers.lm import levenberg_marquardt
from sysid.solvers.multistart import start_points
from sysid.solvers.progress import Progress, as_progress
from sysid.solvers.solution import SolverOutput
from sysid.solvers.status import Status
from twfbip_jax.structure.outputs import fields_for

# Percent: a replay whose tilt fit is below this has an error several times the logged
# tilt's own spread (4x at -300 %): it departs from the log, it is not a poor guess.
DIVERGED_FIT = -300.0


class LevenbergMarquardt(eqx.Module):
    """Levenberg-Marquardt with the statistical stop (`sysid.solvers.lm`): at most
    `max_steps` iterations, converged when the Gauss-Newton step is below `tol` standard errors."""

    max_steps: int = 100
    tol: float = 0.1

    name = "lm"
    title = "Levenberg-Marquardt"

    def __call__(self, problem: Problem, z0, progress: Progress) -> SolverOutput:
        return levenberg_marquardt(problem, z0, max_steps=self.max_steps, tol=self.tol, progress=progress)


class Adam(eqx.Module):
    """Adam on reverse-mode gradients (`sysid.solvers.adam`), for many free elements."""

    learning_rate: float = 0.02
    max_steps: int = 1000
    atol: float = 1e-4
    chunk: int = 50
    tol: float = 0.1

    name = "adam"
    title = "Adam"

    def __call__(self, problem: Problem, z0, progress: Progress) -> SolverOutput:
        return adam(problem, z0, learning_rate=self.learning_rate, max_steps=self.max_steps, atol=self.atol,
                    chunk=self.chunk, tol=self.tol, progress=progress)


@dataclass(frozen=True)
class ShootingSettings:
    """Multiple shooting (docs/shooting.md): segments of `segment_s` seconds, each from its own
    estimated state; `hold`: the logged `Va1, Va2` are a digital controller's output, held from
    each sample to the next; the continuity penalties tried in turn and the defect tolerance."""

    segment_s: float
    hold: bool = False
    penalties: tuple[float, ...] = shooting.PENALTIES
    defect_tol: float = shooting.DEFECT_TOL


@dataclass(frozen=True)
class FitSettings(Conditions):
    """How to fit: the solver, the starts, multiple shooting or not, and, for logs that are not
    already `Experiment`s, what each log's experiment holds fixed.

    `solver`: `LevenbergMarquardt(...)` or `Adam(...)`; `starts` initial guesses (the given one
    and `starts - 1` random ones around it, `seed`) in one batch, the best kept; `init`: initial
    guesses of free parameters `{token: value}` (a free delay not named there starts at the lag
    the data put it, `sensor_starts`); `shooting`: `ShootingSettings` for multiple
    shooting (Levenberg-Marquardt from one start). For each log: `fixed` parameter values over
    the paper defaults, the `outputs` to fit (default every output column of the log),
    `allow_slow_sampling` (`load_log`'s, for logs given as paths) and the `Conditions` (`model`,
    `n_modes`, `y0`, `options`, `intersample`, `motor`, known `noise` sigmas by output, `steps`,
    fixed `measurement` terms, `quantum`), each log taking those of its own outputs; free
    measurement terms are named in `free`. `loss`: "squared" (least squares), "huber[:K]" or
    "cauchy[:K]" or a `Loss` (`sysid.problem.robust`; single and multiple shooting).
    """

    solver: LevenbergMarquardt | Adam = field(default_factory=LevenbergMarquardt)
    starts: int = 1
    seed: int = 0
    init: Mapping[str, Any] = field(default_factory=dict)
    shooting: ShootingSettings | None = None
    fixed: Mapping[str, Any] = field(default_factory=dict)
    outputs: tuple[str, ...] | None = None
    loss: Loss | str = "squared"
    allow_slow_sampling: bool = False

    def experiment(self, log: Experiment | Log | str | os.PathLike) -> Experiment:
        """`log` as an experiment with these settings (an `Experiment` is taken as it is)."""
        if isinstance(log, Experiment):
            return log
        if not isinstance(log, Log):
            log = load_log(log, self.outputs, allow_slow_sampling=self.allow_slow_sampling)
        elif self.outputs is not None:
            log = select_outputs(log, self.outputs)
        return Experiment(log, overrides=dict(self.fixed), **self.conditions_for(log))


def select_outputs(log: Log, outputs: Sequence[str]) -> Log:
    """`log` with only the output columns `outputs` fitted (`LogError` naming a missing one)."""
    missing = [n for n in outputs if n not in log.outputs]
    if missing:
        raise LogError(f"{log.path}: no column {', '.join(map(repr, missing))} for the fitted outputs; "
                       f"the log has outputs {', '.join(log.output_names) or 'none'}")
    ignored = log.ignored + tuple(n for n in log.output_names if n not in outputs)
    return dataclasses.replace(log, outputs={n: v for n, v in log.outputs.items() if n in outputs}, ignored=ignored)


class StartStateError(ExperimentError):
    """A log's first samples contradict the fixed initial state; `mismatches` say where."""

    def __init__(self, mismatches: Sequence[StartMismatch]):
        self.mismatches = list(mismatches)
        super().__init__("; ".join(f"{m.message()}: give it as the initial state or free y0.{m.name}"
                                   for m in self.mismatches))


class FitError(RuntimeError):
    """The fit gives no estimate; the message says why and names the log.

    `kind`: "diverges" (the open-loop replay at the initial guess falls or departs from the
    log; refused before the solver runs), "failed" (the simulation fails at the solver's
    final point) or "not_converged" (`status` says how it stopped); `unstable`: the rig can
    fall and is replayed open loop (multiple shooting or the known controller would help);
    `output`: the solver's final point, when it ran.
    """

    def __init__(self, message: str, *, kind: str, status: Status | None = None, unstable: bool = False,
                 output: SolverOutput | None = None):
        super().__init__(message)
        self.kind, self.status, self.unstable, self.output = kind, status, unstable, output


def unstable_open_loop(experiments: Sequence[Experiment]) -> bool:
    """Whether the fit replays logged voltages open loop on a rig that can fall."""
    return experiments[0].model.rig.can_fall and not experiments[0].motor.holds_samples


def check_replay(experiments: Sequence[Experiment], free: FreeParameters, z0) -> None:
    """Single shooting of a rig that can fall: `FitError` at once when the replay at `z0` falls
    or departs from the log (fit of the tilt below `DIVERGED_FIT`)."""
    if not unstable_open_loop(experiments):
        return
    values = np.asarray(free.values(z0))
    for k, exp in enumerate(experiments):
        y0 = free.initial_state(exp, k, values)
        # The fitted columns' fields alone: the program of the grid check's adaptive solve.
        sim = exp.simulate(free.params(exp.params, values), y0, options=check_options(exp.options),
                           fields=fields_for(exp.log.output_names))
        where = f"{exp.log.path}: replaying the logged inputs open loop from the initial guess, "
        if bool(sim.fell):
            raise FitError(where + f"the simulated robot falls at t = {float(sim.t_fall):.3g} s of "
                           f"{exp.times[-1]:.3g} s", kind="diverges", unstable=True)
        for name in ("theta1", "theta2"):
            if name in exp.log.outputs:
                pct = fit_percent(exp.log.outputs[name], np.asarray(sim.output(name)))
                if pct < DIVERGED_FIT:
                    raise FitError(where + f"the simulated {name} departs from the log (fit {pct:.0f} %)",
                                   kind="diverges", unstable=True)


def fit(
    logs: Sequence[Experiment | Log | str | os.PathLike] | Experiment | Log | str | os.PathLike,
    free: str | Sequence[str] | FreeParameters,
    settings: FitSettings = FitSettings(),
    progress: bool | Progress | None = None,
) -> FitResult:
    """Fit the free parameters `free` (`"zeta,gamma"`, `["K_t", "y0.theta1"]`, or `FreeParameters`)
    to `logs` (paths, `Log`s or `Experiment`s, fitted jointly) with `settings`.

    Returns the `FitResult` with the noise model, the steps, every round, the residual
    analysis and the adequacy in its `extra` (the JSON file's keys). `progress`: `True` for a
    bar and notes on stderr, or a `Progress`. Raises `FitError` when the fit gives no estimate.
    """
    if isinstance(logs, (Experiment, Log, str, os.PathLike)):
        logs = [logs]
    progress = as_progress(progress)
    experiments = [settings.experiment(x) for x in logs]
    unknown = [k for k in settings.noise if not any(k in e.log.outputs for e in experiments)]
    if unknown:
        raise ExperimentError(f"noise of {unknown[0]!r}: not a fitted output of any log")
    if not isinstance(free, FreeParameters):
        free = build_free(free, experiments, dict(settings.init))
    if settings.shooting is not None:
        return _fit_shooting(experiments, free, settings, progress)
    for exp in experiments:
        log = exp.log
        progress.note(f"{log.path}: {len(log)} samples over {log.t[-1] - log.t[0]:g} s, outputs "
                      f"{', '.join(log.output_names)}")
    for k, exp in enumerate(experiments):
        terms = {e.name for e in free.elements if e.is_measurement and e.applies_to(k)}
        mismatches = start_mismatches(exp, np.any(free.state_matrix(exp, k) != 0, axis=0), terms)
        if mismatches:
            raise StartStateError(mismatches)
    z0 = start_points(len(free), settings.starts, seed=settings.seed)
    check_replay(experiments, free, z0[0])
    grids = [check_grid(exp)[1] for exp in experiments]
    for exp, grid in zip(experiments, grids):
        progress.note(f"{exp.log.path}: " + (
            "the exact solution of the linear rig from sample to sample" if grid.exact else
            f"fixed steps, {grid.substeps} per sample interval ({grid.n_steps} in all; off a 1e4 times tighter "
            f"solve by {grid.error_ratio:.2g} tolerances, the adaptive solve by {grid.adaptive_error_ratio:.2g})"
            if grid.substeps else "adaptive steps"))
    free, term_starts = start_sensor_terms(experiments, free, settings.init)
    for start in term_starts:
        progress.note(start.note())
    problem = Problem.build(experiments, free)
    solver = settings.solver
    progress.note(f"fitting {len(free)} free values ({', '.join(free.labels)}) with {solver.title}"
                  f"{f', {settings.starts} starts' if settings.starts > 1 else ''}; the first fit of this shape "
                  "compiles (half a minute on the clamped rig, minutes on the robot; the command's compilation "
                  "cache keeps it for the next run)")
    started = time.perf_counter()
    loss = settings.loss if isinstance(settings.loss, Loss) else Loss.parse(settings.loss)
    problem, out, noise_model = fit_noise(problem, experiments, z0, lambda p, z: solver(p, z, progress), loss)
    progress.note(f"solver finished in {time.perf_counter() - started:.1f} s ({noise_model.rounds} noise-model rounds)")
    unstable = unstable_open_loop(experiments)
    if not np.isfinite(out.cost) or problem.failed(out.simulated):
        raise FitError("the simulation fails at the solver's final point (solver diverged or the simulated robot "
                       "fell)", kind="failed", status=out.status, unstable=unstable, output=out)
    if not out.converged:
        raise FitError(f"the fit did not converge: {out.message}", kind="not_converged", status=out.status,
                       unstable=unstable, output=out)
    result = summarize(problem, experiments, out, noise_model=True, loss=loss)
    residuals = [np.asarray(_weighted_residuals(d, jnp.asarray(sim))) for d, sim in zip(problem.experiments, result.simulated)]
    noise = noise_model.to_json(residuals, [np.asarray(d.mask) for d in problem.experiments])
    extra = {"noise": noise, "iterations_per_round": noise_model.iterations}
    if term_starts:
        extra["sensor_starts"] = {start.label: start.to_json() for start in term_starts}
    if noise_model.outliers is not None:
        extra["robust"] = noise_model.outliers.to_json()
    return _finish(result, grids, noise_model.rounds_json(), extra, robust=loss.robust)


# One program for the weighted residuals of the noise model's report (eagerly, six).
_weighted_residuals = eqx.filter_jit(lambda data, simulated: data.residuals(simulated))


def _fit_shooting(experiments: Sequence[Experiment], free: FreeParameters, settings: FitSettings,
                  progress: Progress) -> FitResult:
    solver, sh = settings.solver, settings.shooting
    loss = settings.loss if isinstance(settings.loss, Loss) else Loss.parse(settings.loss)
    if not isinstance(solver, LevenbergMarquardt) or settings.starts > 1:
        raise shooting.ShootingError("multiple shooting runs its own Levenberg-Marquardt from one start")
    # A log whose open-loop replay holds is searched on it; a balancing one on its segments,
    # each from its start state (matched to the delayed data: a weaker guide).
    free, term_starts = start_sensor_terms(
        experiments, free, settings.init,
        simulate=(lambda: shooting.start_outputs(experiments, free, sh.segment_s, hold=sh.hold))
        if unstable_open_loop(experiments) else (lambda: replayed(experiments, free, adaptive=True)))
    for start in term_starts:
        progress.note(start.note())
    progress.note(f"multiple shooting: segments of {sh.segment_s:g} s, {len(free)} free values "
                  f"({', '.join(free.labels)}) and every segment's state; the first call compiles (minutes)")
    started = time.perf_counter()
    fitted, noise_model, all_rounds = shooting.fit_with_noise(
        experiments, free, sh.segment_s, hold=sh.hold, max_steps=solver.max_steps, tol=solver.tol,
        penalties=sh.penalties, defect_tol=sh.defect_tol, progress=progress, loss=loss)
    progress.note(f"solver finished in {time.perf_counter() - started:.1f} s ({noise_model.rounds} noise-model rounds)")
    result = shooting.summarize(fitted, experiments, noise_model=True, loss=loss)
    status = fitted.rounds[-1][4]
    if not fitted.converged:
        raise FitError(f"the multiple-shooting fit did not converge: {result.message}", kind="not_converged",
                       status=status)
    # Every penalty round of every noise-model round (the last noise round's are the
    # `shooting` entry's rounds).
    rounds = [{"round": k, "noise_round": n, "penalty": mu, "iterations": it, "cost": c, "max_defect": dmax,
               "status": st.label} for k, (n, mu, it, dmax, c, st) in enumerate(all_rounds)]
    weighted = [r / sigma for r, sigma in zip(shooting.residuals(fitted, experiments), noise_model.sigma)]
    masks = [np.isfinite(r) for r in weighted]
    noise = noise_model.to_json([np.where(m, r, 0.0) for r, m in zip(weighted, masks)], masks)
    # Every segment of every log runs on the one grid `segment_grid` chose (or adaptively).
    extra = {"shooting": shooting.report(fitted), "noise": noise, "iterations_per_round": noise_model.iterations}
    if term_starts:
        extra["sensor_starts"] = {start.label: start.to_json() for start in term_starts}
    if noise_model.outliers is not None:
        extra["robust"] = noise_model.outliers.to_json()
    return _finish(result, [fitted.steps] * len(experiments), rounds, extra, robust=loss.robust)


def _finish(result: FitResult, steps: Sequence[GridCheck], rounds: list[dict], extra: dict,
            robust: bool = False) -> FitResult:
    """The result with its steps, rounds, residual analysis and adequacy (single and multiple shooting alike).

    The residual analysis leaves out the columns below their noise floor, and its
    diagnoses do not suggest the measurement terms that were free (nor spikes after a
    robust loss)."""
    floors = [{n: resolution(e, n) for n in e.log.output_names} for e in result.experiments]
    terms = [e.name for e in result.problem.free.elements if e.is_measurement]
    analysis = analyse_logs([e.log for e in result.experiments], result.simulated, floors=floors, free=terms,
                            robust=robust)
    iterations = sum(r["iterations"] for r in rounds)
    extra = {**extra, "steps": [g.to_json() for g in steps], "rounds": rounds, "iterations_total": iterations,
             "residual_analysis": analysis.to_json()["residual_analysis"]}
    result = dataclasses.replace(result, extra=extra, iterations=iterations, analysis=analysis,
                                 status=rounds[-1]["status"] if rounds else result.status)
    verdict = adequacy(result)
    return dataclasses.replace(result, extra={**extra, "adequacy": verdict, "adequate": verdict["adequate"]})
