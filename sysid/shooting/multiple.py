"""Multiple shooting: fit logs whose open-loop replay diverges (the balancing robot).

Each log is cut into segments of `segment_s` seconds. Every segment starts from its
own state, estimated with the parameters (the first segment's too), and is
simulated only over its own span, so a growing tilt mode cannot carry an error
from one end of the log to the other. Continuity comes back as residuals: the
defect `F_k(s_k, z) - s_{k+1}` (simulated end of segment k minus the start of
k+1, in units of each state's typical size) enters with a weight `penalty` that is
raised (`PENALTIES`) until every defect is below `DEFECT_TOL`; at that weight the
defects cost nothing measurable against the measurement residuals and the estimate
is the single-shooting one with a free initial state (docs/shooting.md).

Structure: segments are independent given the parameters, so all of them are
simulated in one `vmap`, and each segment's Jacobian block is one `jacfwd` over its
own state and the parameters (`d + p` tangents). `sysid.shooting.block_lm` solves the
block-tridiagonal normal equations. States are minimal coordinates
(`twfbip_jax.structure.state.to_minimal`): on the robot the forward speed replaces
`(X_dot, Y_dot)`, so no estimated state slips sideways.

Starting states come from the data (`start_states`, the rule in docs/shooting.md).

Measurement terms (`sysid.problem.measurement`) are global parameters like the
physical ones: a segment's simulated outputs pass through its log's offset, gain,
delay and drift (the drift counted from the log's first sample, not the segment's), so
they enter each segment's Jacobian block `B_k` and nothing else changes. A delay needs
one thing more: the log at a segment's first samples shows the output before the
segment's first sample. So when any column has a delay (fixed or free), every segment
but a log's first starts `lead` samples (`DELAY_REACH_S`) before its first own sample,
from its own state there, and is simulated over the lead and its own span; its delayed
output at an own sample is the interpolant (`measurement.delayed`) of its own samples,
and the defect compares its state at the next segment's start, `lead` samples before
its end. Segments overlap by the lead, each log sample is still the residual of one
segment, and the blocks stay independent; at zero defects the overlapping spans are one
trajectory and the fit is single shooting's. A log's first segment starts at the first
sample, before which the output is held (as in single shooting). A delay must stay
below the lead less one sample (where the interpolant's slopes are central): a free delay
that ends beyond it starts the fit again from there with a longer lead (`fit`), and one
still beyond after `REACH_GROWTHS` such refits is an error (docs/shooting.md).

A robust loss (`sysid.problem.robust`) weighs each sample: the square roots of the weights
multiply the segments' residual rows (`Segments.root_weight`, runtime arrays), the noise
model's rounds recompute them from the stitched residuals (`fit_with_noise`), and the
covariance is the sandwich's with the segment states eliminated (`robust_covariance`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Sequence

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from twfbip_jax.structure.coordinates import coordinate_names, n_coordinates
from twfbip_jax.eom.dynamics import System
from twfbip_jax.physics.integrals import modal_integrals
from twfbip_jax.physics.kinematics import tip_deflection
from twfbip_jax.structure.model import Model
from twfbip_jax.integration.options import SolverOptions, step_grid
from twfbip_jax.integration.simulate import simulate_system
from twfbip_jax.structure.outputs import fields_for, output_columns
from twfbip_jax.physics.params import Params
from twfbip_jax.inputs.policies import GivenVoltages
from twfbip_jax.inputs.signals import Sampled, intersample_slopes, join_jump_times
from twfbip_jax.structure.state import from_minimal, minimal_names, minimal_size, to_minimal

from sysid.shooting.block_lm import (WHISKER, BlockSolution, Blocks, block_levenberg_marquardt, normal_equations,
                                     parameter_information, schur)
from sysid.problem.experiment import Experiment
from sysid.problem.free import FreeParameters
from sysid.problem.measurement import Measurement, delayed, split_name
from sysid.problem.grid import MAX_SUBSTEPS, REFERENCE_FACTOR, GridCheck
from sysid.solvers.status import Status
from sysid.solvers.loop import INITIAL_DAMPING
from sysid.data.logs import MOTOR_COLUMNS, PIEZO_COLUMNS, ROUNDED_TIMES, uniform_grid
from sysid.problem.noise import MAX_ROUNDS, ROBUST_ROUNDS, SETTLED, WEIGHTS_SETTLED, NoiseModel, first_guess, resolution
from sysid.problem.robust import Loss, Outliers, robust_sigma
from sysid.problem.residuals import FAILED_RESIDUAL, Problem, output_spreads
from sysid.data.smoothing import value_and_rate
from sysid.solvers.solution import SolverOutput

DEFECT_TOL = 1e-6  # largest continuity defect accepted, in units of each state's typical size
# The segments' solve: tolerances this fraction of the defect tolerance (rtol) and of it
# times the smallest state scale (atol), so that the integration's error and its jitter
# (adaptive steps change with the states) stay below the defects the fit must reach. At
# the fit's rtol 1e-6 / atol 1e-10 a clamped beam's modal state (scale 5e-6 m) is only
# held to 2e-5 of its scale: the defects stalled at 4.5e-5 (docs/shooting.md).
SOLVE_FRACTION = 1e-3
# How far back a segment reaches when a column has a delay: the longest delay it can
# apply (less one sample). A DAQ's or a sensor's latency is milliseconds; each segment
# simulates these extra samples.
DELAY_REACH_S = 0.02
# A free delay that goes past the reach starts a new fit from where it went, the segments
# then reaching back this factor times that delay (a shape of its own: a compile), at most
# `REACH_GROWTHS` times. A camera's or a filter's latency is tens of ms.
REACH_MARGIN = 1.5
REACH_GROWTHS = 3
PENALTIES = (1e2, 1e3, 1e4, 1e5, 1e6)  # defect weights tried in turn (measured: BENCHMARKS.md)
ENCODER_COLUMNS = ("enc1", "enc2")
# Floors of a state's typical size (rigid coordinates [m, rad], their rates, modal ones [m], rates).
STATE_FLOORS = {"rigid": 1e-3, "rigid_rate": 1e-2, "modal": 1e-7, "modal_rate": 1e-5}


class ShootingError(ValueError):
    """The logs or settings do not allow multiple shooting; the message says why.

    `reason`: a short key of what is wrong ("segment", "free_state", "controller",
    "hold", "delay", "uniform", "logs"), for a caller that words its own advice.
    """

    def __init__(self, message: str, reason: str = "logs"):
        super().__init__(message)
        self.reason = reason


class Segments(eqx.Module):
    """Every segment of every log, stacked on a leading axis `N`."""

    params: Params
    piezo: Sampled
    motor: eqx.Module
    measured: Float[Array, "N K m"]
    mask: Bool[Array, "N K m"]
    scale: Float[Array, "N m"]  # each output's noise sigma in the segment's log (`noise.first_guess`)
    root_weight: Float[Array, "N K m"]  # square roots of a robust loss's sample weights (1 for least squares)
    failed: Float[Array, "N m"]  # the residual of a sample that was not simulated
    t0: Float[Array, " N"]  # the segment's start time from its log's first sample
    end: Int[Array, " N"]  # the sample (local) whose state meets the next segment's start
    sensors: Measurement  # the fixed measurement terms of the segment's log, per column (N, m)
    # select[k, a, j, i] = 1 where free value i is term a (offset, gain, delay, drift) of column j of segment k's log.
    select: Float[Array, "N 4 m p"]


class ShootingProblem(eqx.Module):
    """The multiple-shooting fit: segments, weights and the static structure."""

    model: Model = eqx.field(static=True)
    options: SolverOptions  # its fixed step times (`segment_grid`) are runtime arrays
    outputs: tuple[str, ...] = eqx.field(static=True)
    hold: bool = eqx.field(static=True)
    lead: int = eqx.field(static=True)  # samples a segment (not a log's first) starts before its own (a delay's reach)
    observed: bool = eqx.field(static=True)  # whether any log's sensor is not ideal (else the terms are skipped)
    # The fitted encoder columns: each segment's state carries their readings at its start
    # (`ENCODER_COLUMNS`: they count from the log's first sample, not the segment's).
    encoders: tuple[str, ...] = eqx.field(static=True)
    free: FreeParameters
    segments: Segments
    ts: Float[Array, " K"]  # local sample times of one segment, 0 .. segment length (+ lead)
    state_scale: Float[Array, " d"]
    link: Float[Array, " N"]  # 1 where segment k+1 continues segment k, else 0
    penalty: Float[Array, ""]

    @property
    def n_modes(self) -> int:
        return int(np.shape(self.segments.params.zeta)[-1])

    @property
    def n_segments(self) -> int:
        return int(self.link.shape[0])

    @property
    def minimal_size(self) -> int:
        """The rig's minimal state (`structure.state.to_minimal`): a segment state's first entries."""
        return minimal_size(self.model.rig, self.n_modes)

    @property
    def state_size(self) -> int:
        """A segment's state: the minimal state and the encoders' readings at its start."""
        return self.minimal_size + len(self.encoders)

    @property
    def state_names(self) -> list[str]:
        return minimal_names(self.model.rig, self.n_modes) + list(self.encoders)

    @property
    def n_samples(self) -> int:
        return int(np.sum(np.asarray(self.segments.mask)))


@dataclass(frozen=True)
class Layout:
    """How one log is cut: `m` samples per segment, `n` segments, `padded` samples in all."""

    m: int
    n: int
    K: int

    @property
    def padded(self) -> int:
        return self.n * self.m + 1

    def first(self, k: int, lead: int) -> int:
        """The log sample at which segment `k` starts (its state's time): `lead` samples
        before its own first sample, except a log's first segment."""
        return k * self.m - (lead if k else 0)

    def own(self, k: int, lead: int) -> int:
        """The local index of segment `k`'s first own sample."""
        return k * self.m - self.first(k, lead)


def layout(experiment: Experiment, segment_s: float) -> Layout:
    """How `experiment`'s log is cut into segments of `segment_s` seconds (`ShootingError` if it
    cannot be: too few samples, or sample times off a uniform grid by more than the rounding
    the log reader reads on it, `logs.ROUNDED_TIMES` of an interval)."""
    t = experiment.times
    if t.size < 3:
        raise ShootingError(f"{experiment.log.path}: multiple shooting needs at least 3 samples, got {t.size}")
    dt = np.diff(t)
    # Segments share one grid of local sample times: a log's times must lie on a uniform grid,
    # to the rounding of timestamps written with a few decimals or stored in float32 (a log
    # built from arrays as `Log(...)` is not read onto it, `logs.uniform_times`).
    _, off = uniform_grid(t)
    if off > ROUNDED_TIMES:
        raise ShootingError(f"{experiment.log.path}: multiple shooting needs uniformly sampled logs; these sample "
                            f"times are up to {100 * off:.3g} % of the mean interval ({dt.mean():.6g} s) off a uniform "
                            f"grid (at most {100 * ROUNDED_TIMES:g} % is read as uniform): resample the log onto a "
                            "uniform grid, or fit it by single shooting", "uniform")
    m = int(round(segment_s / dt.mean()))
    if m < 2:
        raise ShootingError(f"{experiment.log.path}: segments of {segment_s:g} s: a segment needs at least 2 sample "
                            f"intervals ({2 * dt.mean():g} s at this log's rate)", "segment")
    n = -(-(t.size - 1) // m)
    return Layout(m, n, t.size)


def _pad(a: np.ndarray, L: int, fill=None) -> np.ndarray:
    extra = L - a.shape[0]
    if extra <= 0:
        return a[:L]
    tail = np.repeat(a[-1:], extra, axis=0) if fill is None else np.full((extra,) + a.shape[1:], fill)
    return np.concatenate([a, tail], axis=0)


def held_segment(local: np.ndarray, values: np.ndarray, n_ticks: int) -> Sampled:
    """The held voltages of one segment: a `zoh` signal with a sample at the segment's start
    and at every change (its jump times), padded past the segment's end (never reached)
    to `n_ticks` + 2 samples so that every segment's signal has the same shape."""
    change = np.concatenate([[True], np.any(np.diff(values, axis=0) != 0, axis=1)])
    change[-1] = False  # a change at the end sample belongs to the next segment
    ticks, held = local[change], values[change]
    pad = n_ticks + 2 - ticks.size
    # Pads 1, 2, 4, ... s past the end: never a uniform grid, so every segment reads its
    # samples by search (`Sampled.uniform` is static structure and must agree to stack).
    ticks = np.concatenate([ticks, local[-1] + 2.0 ** np.arange(pad)])
    held = np.concatenate([held, np.repeat(held[-1:], pad, axis=0)])
    signal = Sampled(ticks, held, "zoh")
    assert not signal.uniform
    return signal


def _segments_of(exp: Experiment, lay: Layout, names: tuple[str, ...], hold: bool, lead: int = 0,
                 weights: np.ndarray | None = None) -> list[dict]:
    """Per segment: its parameters, inputs and measured samples (local times from 0, `m + lead + 1`
    of them); samples that are not the segment's own are NaN in `measured`. `weights`: the log's
    robust sample weights `(K, outputs)` (default 1)."""
    L, m = lay.padded + lead, lay.m
    dt = float(np.mean(np.diff(exp.times)))
    t = np.arange(L) * dt
    piezo = _pad(exp.log.piezo, L)
    piezo_kinds = tuple(exp.kinds[c] for c in PIEZO_COLUMNS)
    motor_kinds = tuple(exp.kinds[c] for c in MOTOR_COLUMNS)
    # The whole log's slopes (pchip, spline), so that a segment reads its inputs as the whole log does.
    slopes = intersample_slopes(t, piezo, piezo_kinds)
    motor = None if exp.log.motor is None else _pad(exp.log.motor, L)
    motor_slopes = None if motor is None else intersample_slopes(t, motor, motor_kinds)
    meas = _pad(np.stack([exp.log.outputs[n] for n in names], axis=1), L, np.nan)
    weights = _pad(np.ones(meas.shape) if weights is None else np.asarray(weights, float), L, 1.0)
    local = t[: m + lead + 1]
    out = []
    # Jump times: the samples where a held voltage changes (every one of them at most);
    # the same count for every segment, so that they stack.
    hold_ticks = 1
    if motor is not None and hold:
        changes = np.any(np.diff(motor, axis=0) != 0, axis=1)
        hold_ticks = max(1 + int(np.sum(changes[lay.first(k, lead): lay.first(k, lead) + m + lead]))
                         for k in range(lay.n))
    for k in range(lay.n):
        g = lay.first(k, lead)
        sl = slice(g, g + m + lead + 1)
        pz = eqx.tree_at(lambda x: x.slopes, Sampled(local, piezo[sl], piezo_kinds), jnp.asarray(slopes[sl]))
        if motor is None:
            mo = exp.motor
        elif hold:
            mo = GivenVoltages(held_segment(local, motor[sl], hold_ticks))
        else:
            mo = GivenVoltages(eqx.tree_at(lambda x: x.slopes, Sampled(local, motor[sl], motor_kinds),
                                           jnp.asarray(motor_slopes[sl])))
        y = meas[sl].copy()
        own = np.zeros(y.shape[0], bool)
        r0 = lay.own(k, lead)
        own[r0: r0 + m + (k == lay.n - 1)] = True  # the shared end sample belongs to the next segment
        y[~own] = np.nan
        end = m if k else m - lead  # the next segment's start, local
        out.append(dict(params=exp.params, piezo=pz, motor=mo, measured=y, weight=weights[sl], t0=g * dt, end=end))
    return out


def build(experiments: Sequence[Experiment], free: FreeParameters, segment_s: float, *, hold: bool = False,
          weights: Sequence[np.ndarray] | None = None) -> ShootingProblem:
    """The multiple-shooting problem of `experiments` (same model, options, outputs, sample rate).
    `weights`: per log, a robust loss's sample weights `(K, outputs)` (`fit_with_noise`; default 1)."""
    if any(e.is_state for e in free.elements):
        raise ShootingError("multiple shooting estimates every segment's state: drop the free initial states (y0.*)",
                            "free_state")
    first = experiments[0]
    for exp in experiments[1:]:
        if exp.model != first.model or exp.options != first.options or exp.log.output_names != first.log.output_names:
            raise ShootingError(f"{exp.log.path}: multiple shooting fits logs of one model with the same output columns")
        if exp.params.n_modes != first.params.n_modes:
            raise ShootingError(f"{exp.log.path}: every log needs the same number of modes")
    if any(e.motor.holds_samples for e in experiments):
        raise ShootingError("multiple shooting replays the logged Va1, Va2 (held from sample to sample for a digital "
                            "controller's output), it does not close the loop with a digital controller: fit the closed "
                            "loop by single shooting", "controller")
    if hold and any(e.log.motor is None for e in experiments):
        raise ShootingError("holding the motor voltages needs the logged Va1, Va2, but a log has no such columns", "hold")
    if not isinstance(segment_s, (int, float)) or not segment_s > 0:
        raise ShootingError(f"segment length must be > 0 s, got {segment_s!r}")
    layouts = [layout(e, segment_s) for e in experiments]
    if len({lay.m for lay in layouts}) > 1:
        raise ShootingError("multiple shooting needs every log at the same sample rate")
    names = first.log.output_names
    spreads = output_spreads(experiments)
    lead = delay_lead(experiments, free, layouts[0].m)
    rows, link, sigma, sensors, select = [], [], [], [], []
    for k, (exp, lay) in enumerate(zip(experiments, layouts)):
        rows += _segments_of(exp, lay, names, hold, lead, None if weights is None else weights[k])
        link += [1.0] * (lay.n - 1) + [0.0]
        noise = first_guess(exp)
        sigma += [[noise[n] for n in names]] * lay.n
        sensors += [Measurement.build(names, exp.measurement)] * lay.n
        select += [_selection(free, k, names)] * lay.n
    sigma = np.asarray(sigma)
    stack = lambda *xs: jnp.stack([jnp.asarray(x) for x in xs])
    measured = np.stack([r["measured"] for r in rows])
    mask = np.isfinite(measured)
    segments = Segments(
        params=jax.tree.map(stack, *[r["params"] for r in rows]),
        piezo=jax.tree.map(stack, *[r["piezo"] for r in rows]),
        motor=jax.tree.map(stack, *[r["motor"] for r in rows]),
        measured=jnp.asarray(np.where(mask, measured, 0.0)), mask=jnp.asarray(mask), scale=jnp.asarray(sigma),
        root_weight=jnp.asarray(np.sqrt(np.stack([r["weight"] for r in rows]))),
        failed=jnp.asarray(FAILED_RESIDUAL * np.array([spreads[n] for n in names]) / sigma),
        t0=jnp.asarray([r["t0"] for r in rows]), end=jnp.asarray([r["end"] for r in rows]),
        sensors=jax.tree.map(stack, *sensors), select=jnp.asarray(np.array(select)),
    )
    m = layouts[0].m
    dt = float(np.mean(np.diff(first.times)))
    encoders = tuple(n for n in names if n in ENCODER_COLUMNS)
    d = minimal_size(first.model.rig, first.params.n_modes) + len(encoders)
    return ShootingProblem(
        model=first.model, options=dataclasses.replace(first.options, adjoint=diffrax.ForwardMode()),
        outputs=names, hold=hold, lead=lead,
        observed=bool(np.any(select) or any(e.measurement for e in experiments)), encoders=encoders,
        free=free, segments=segments, ts=jnp.asarray(np.arange(m + lead + 1) * dt),
        state_scale=jnp.ones(d), link=jnp.asarray(link),
        penalty=jnp.asarray(PENALTIES[0]),
    )


_SELECTED = ("offset", "gain", "delay", "drift")  # the measurement terms of `Segments.select`


def _delays(experiments: Sequence[Experiment], free: FreeParameters) -> tuple[list[str], float]:
    """The delayed columns' names (free or fixed at a value > 0) and the longest fixed or starting delay [s]."""
    named, longest = [], 0.0
    values = np.asarray(free.values(jnp.zeros(len(free))))
    for e, v in zip(free.elements, values):
        if e.is_measurement and split_name(e.name)[0] == "delay":
            named.append(e.label)
            longest = max(longest, float(v))
    for exp in experiments:
        for name, v in exp.measurement.items():
            if split_name(name)[0] == "delay" and v != 0:
                named.append(f"{name} = {v:g} s in {exp.log.path}")
                longest = max(longest, float(v))
    return named, longest


def delay_lead(experiments: Sequence[Experiment], free: FreeParameters, m: int) -> int:
    """Samples each segment reaches back before its own (0 without a delay): `DELAY_REACH_S`,
    or more for a longer fixed or starting delay; `ShootingError` if a segment is not longer."""
    named, longest = _delays(experiments, free)
    if not named:
        return 0
    dt = float(np.mean(np.diff(experiments[0].times)))
    lead = max(int(np.ceil(DELAY_REACH_S / dt - 1e-9)), int(np.ceil(REACH_MARGIN * longest / dt - 1e-9)) + 2)
    if lead >= m:
        raise ShootingError(f"a delay ({', '.join(named)}) in multiple shooting needs segments longer than the "
                            f"{lead * dt:g} s each reaches back ({m * dt:g} s)", "segment")
    return lead


def delays_beyond(problem: ShootingProblem, z) -> list[tuple[str, float]]:
    """The free delays at `z` that reach further back than the segments do (less one sample)."""
    reach = (problem.lead - 1) * float(problem.ts[1] - problem.ts[0])
    return [(e.label, float(v)) for e, v in zip(problem.free.elements, np.asarray(problem.free.values(jnp.asarray(z))))
            if e.is_measurement and split_name(e.name)[0] == "delay" and v > reach]


def check_delays(problem: ShootingProblem, z) -> None:
    """`ShootingError` if a free delay at `z` reaches further back than the segments do."""
    beyond = delays_beyond(problem, z)
    if beyond:
        reach = (problem.lead - 1) * float(problem.ts[1] - problem.ts[0])
        label, v = beyond[0]
        raise ShootingError(f"{label} = {v:g} s: beyond the {reach:g} s that multiple shooting's segments reach "
                            f"back after {REACH_GROWTHS} refits that each reached further", "delay")


def _selection(free: FreeParameters, k: int, names: tuple[str, ...]) -> np.ndarray:
    """`Segments.select` of log `k`: which free value is which term of which column."""
    select = np.zeros((len(_SELECTED), len(names), len(free)))
    for i, e in enumerate(free.elements):
        if e.is_measurement and e.applies_to(k):
            term, column = split_name(e.name)
            if column in names:
                select[_SELECTED.index(term), names.index(column), i] = 1.0
    return select


def _sensors(problem: ShootingProblem, seg: Segments, values) -> Measurement:
    """The segment's measurement model at the free `values` (its log's fixed terms elsewhere)."""
    terms = {}
    for a, term in enumerate(_SELECTED):
        chosen = seg.select[a]  # (m, p)
        terms[term] = jnp.where(jnp.any(chosen != 0, axis=1), chosen @ values, getattr(seg.sensors, term))
    return eqx.tree_at(lambda m: (m.offset, m.gain, m.delay, m.drift), seg.sensors,
                       tuple(terms[k] for k in ("offset", "gain", "delay", "drift")))


def _segment(problem: ShootingProblem, s, z, seg: Segments, tolerances=None):
    """One segment from scaled minimal state `s`: scaled residual rows, scaled end state, outputs.
    `tolerances`: `(rtol, atol, dt0)` as runtime values for an adaptive solve (default the options')."""
    rig, n, d0 = problem.model.rig, problem.n_modes, problem.minimal_size
    values = problem.free.values(z)
    params = problem.free.params(seg.params, values)
    system = System.build(problem.model, params, seg.piezo, seg.motor)
    state = s * problem.state_scale
    y0 = from_minimal(rig, n, state[:d0])
    # Held voltages jump where the log's change (zoh inputs at every sample): the solver
    # stops exactly there (`integrate` reads the inputs' jump times).
    sim, trajectory = simulate_system(system, problem.options, y0, problem.ts, problem.ts[-1],
                                      fields=fields_for(problem.outputs), tolerances=tolerances)
    y_end = trajectory.y_end
    if problem.lead:
        # The next segment starts `lead` samples before this one's end (`Layout.first`).
        y_end = jnp.where(trajectory.valid[seg.end], trajectory.ys[seg.end], jnp.nan)
    out = output_columns(sim, problem.outputs)
    end = to_minimal(rig, n, y_end)
    if problem.encoders:
        # The simulation's encoders count from the segment's start; the log's from its first
        # sample: the readings at the segment's start are part of its state, carried to the
        # next segment's start through the defect.
        cols = np.array([problem.outputs.index(c) for c in problem.encoders])
        at_start = state[d0:]
        end = jnp.concatenate([end, at_start + out[seg.end, cols]])
        out = out.at[:, cols].add(at_start)
    if problem.observed:
        # The drift runs from the log's first sample; a delay reads the segment's own
        # samples (its lead covers the delay, `delay_lead`).
        sensors = _sensors(problem, seg, values)
        if problem.lead:
            out = delayed(problem.ts, out, sensors.delay)
        out = sensors.gain * out + sensors.offset + sensors.drift * (seg.t0 + problem.ts)[:, None]
    r = (out - seg.measured) / seg.scale * seg.root_weight
    r = jnp.where(seg.mask, jnp.where(jnp.isfinite(out), r, seg.failed), 0.0)
    return r.reshape(-1), end / problem.state_scale, out


def linearise(s: Float[Array, "N d"], z: Float[Array, " p"], problem: ShootingProblem) -> tuple[Blocks, Array]:
    """Residual and Jacobian blocks of every segment: one vmapped `jacfwd` over `(s_k, z)`."""
    d = s.shape[1]

    def one(s_k, seg):
        def f(x):
            r, end, out = _segment(problem, x[:d], x[d:], seg)
            return (r, end), (r, end, out)

        (Jr, Je), (r, end, out) = jax.jacfwd(f, has_aux=True)(jnp.concatenate([s_k, z]))
        return Jr, Je, r, end, out

    Jr, Je, r, end, out = jax.vmap(one)(s, problem.segments)
    e = end - jnp.concatenate([s[1:], s[-1:]])
    w = problem.link * problem.penalty
    return Blocks(r=r, A=Jr[..., :d], B=Jr[..., d:], e=e, Phi=Je[..., :d], G=Je[..., d:], w=w), out


# --- starting states from the data ----------------------------------------------------------


def measurement_rows(model: Model, params: Params, names: tuple[str, ...]) -> tuple[list[str], np.ndarray]:
    """The outputs that are linear in the state and their rows on the rig's state `(q_r, q_r_dot)`:
    coordinates (`X`, `theta1`, ...) and tip deflections (`w_j = W(L) . q_j`); each gives a
    value row and a rate row."""
    n = params.n_modes
    N = n_coordinates(n)
    coords = coordinate_names(n)
    E = model.rig.embedding(n)
    tips = np.asarray(jax.jacfwd(lambda q: tip_deflection(q, params, modal_integrals(params, model.basis)))(jnp.zeros(N)))
    used, rows = [], []
    for name in names:
        if name in coords:
            row = np.eye(N)[coords.index(name)]
        elif name in ("w1_tip", "w2_tip"):
            row = tips[int(name[1]) - 1]
        else:
            continue
        q_row = row @ E
        if not np.any(q_row):
            continue
        used.append(name)
        z = np.zeros_like(q_row)
        rows += [np.concatenate([q_row, z]), np.concatenate([z, q_row])]
    return used, np.array(rows).reshape(-1, 2 * E.shape[1])


class SweepData(eqx.Module):
    """What `_sweep` needs to propagate start states from the data: per segment the smoothed
    data `targets` of the outputs linear in the state, their rows `C` on the state and `C`'s
    pseudo-inverse, whether the segment is its log's first, and the encoders' readings at its start."""

    targets: Float[Array, "N c"]
    C: Float[Array, "N c R"]
    C_pinv: Float[Array, "N R c"]
    first: Bool[Array, " N"]
    encoders: Float[Array, "N e"]


@eqx.filter_jit
def _sweep(problem: ShootingProblem, z, s_given, given, data: SweepData, tolerances):
    """Every segment in turn (`lax.scan`): from `s_given[k]` where `given[k]`, else from the
    previous segment's end (rest for a log's first) changed by the least amount that matches
    the smoothed data. Returns the scaled starts, scaled ends and outputs.

    One compiled program serves the start states and the grid check's adaptive reference
    (the tolerances are runtime values), and a scan traces one segment's solve where a
    `vmap` over segments batches diffrax's nested loops while tracing (BENCHMARKS.md,
    "Multiple shooting of a balancing log")."""
    rig, n, d0 = problem.model.rig, problem.n_modes, problem.minimal_size
    rest = jnp.zeros(data.C.shape[-1])

    def body(y_end_prev, xs):
        seg, s_k, given_k, target, Ck, Pk, first_k, encoders = xs
        y = jnp.where(first_k, rest, y_end_prev)
        y = y + Pk @ (target - Ck @ y)  # minimal-norm change that matches the smoothed data
        found = jnp.concatenate([to_minimal(rig, n, y), encoders]) / problem.state_scale
        s = jnp.where(given_k, s_k, found)
        _, end, out = _segment(problem, s, z, seg, tolerances)
        return from_minimal(rig, n, end[:d0] * problem.state_scale[:d0]), (s, end, out)

    xs = (problem.segments, s_given, given, data.targets, data.C, data.C_pinv, data.first, data.encoders)
    _, (S, ends, out) = jax.lax.scan(body, rest, xs)
    return S, ends, out


def _tolerances(options: SolverOptions, factor: float = 1.0):
    return (jnp.asarray(options.rtol * factor, float), jnp.asarray(options.atol * factor, float), options.dt0)


def _sensor_input(exp: Experiment, name: str) -> np.ndarray:
    """The logged column `name` with its fixed offset, drift and gain undone (the free
    terms start at the ideal sensor's values)."""
    y = np.asarray(exp.log.outputs[name], float)
    fixed = exp.measurement
    drift = fixed.get(f"drift.{name}", 0.0) * (exp.times - exp.times[0])
    return (y - fixed.get(f"offset.{name}", 0.0) - drift) / fixed.get(f"gain.{name}", 1.0)


def sweep_data(problem: ShootingProblem, experiments: Sequence[Experiment], segment_s: float) -> SweepData:
    """The smoothed data each segment's start state is matched to (`start_states`)."""
    names = problem.outputs
    used, rows = measurement_rows(problem.model, experiments[0].params, names)
    targets, Cs, Ps, first, encoders = [], [], [], [], []
    for exp in experiments:
        lay = layout(exp, segment_s)
        t = exp.times
        sigma = first_guess(exp)
        readings = {name: _sensor_input(exp, name) for name in problem.encoders}
        for k in range(lay.n):
            i = min(lay.first(k, problem.lead), t.size - 1)
            encoders.append([_reading_at(t, readings[name], i, sigma[name]) for name in problem.encoders])
            vals = []
            for name in used:
                vals += list(value_and_rate(t, _sensor_input(exp, name), i, sigma[name]))
            vals = np.asarray(vals)
            ok = np.isfinite(vals)
            C = np.where(ok[:, None], rows, 0.0)
            targets.append(np.where(ok, vals, 0.0))
            Cs.append(C)
            Ps.append(np.linalg.pinv(C, rcond=1e-10))
            first.append(k == 0)
    R = rows.shape[1]
    if not used:
        targets, Cs, Ps = [np.zeros(1)] * len(first), [np.zeros((1, R))] * len(first), [np.zeros((R, 1))] * len(first)
    return SweepData(jnp.asarray(np.array(targets)), jnp.asarray(np.array(Cs)), jnp.asarray(np.array(Ps)),
                     jnp.asarray(first), jnp.asarray(np.array(encoders, float).reshape(len(first), -1)))


def _reading_at(t: np.ndarray, y: np.ndarray, i: int, sigma: float) -> float:
    """The smoothed reading of column `y` at sample `i` (`smoothing.value_and_rate`), or the
    nearest measured sample's where that has no value."""
    value = value_and_rate(t, y, i, sigma)[0]
    if np.isfinite(value):
        return float(value)
    ok = np.flatnonzero(np.isfinite(y))
    return float(y[ok[np.argmin(np.abs(ok - i))]]) if ok.size else 0.0


def start_states(problem: ShootingProblem, experiments: Sequence[Experiment], segment_s: float, z,
                 data: SweepData | None = None) -> np.ndarray:
    """Minimal start states `(N, d)` [SI] by the rule of docs/shooting.md.

    At each segment start: a propagated state (rest for a log's first segment, else the
    end of simulating the previous segment from its own start, at the initial parameters),
    changed by the least amount that makes every measured coordinate and tip deflection
    and their rates equal to the smoothed data (a local quadratic whose window follows
    from the output's noise, `smoothing.value_and_rate`).
    """
    data = sweep_data(problem, experiments, segment_s) if data is None else data
    unit = eqx.tree_at(lambda p: p.state_scale, problem, jnp.ones_like(problem.state_scale))
    N, d = problem.n_segments, problem.state_size
    S, _, _ = _sweep(unit, jnp.asarray(z, float), jnp.zeros((N, d)), jnp.zeros(N, bool), data,
                     _tolerances(problem.options))
    return np.asarray(S)


def state_scales(problem: ShootingProblem, S: np.ndarray) -> np.ndarray:
    """Typical size of each segment state (RMS over segments, with `STATE_FLOORS`; an encoder
    reading is a rigid coordinate's)."""
    names = problem.state_names
    floors = []
    for name in names:
        modal = name.startswith("q")
        rate = name.endswith("_dot") or name == "v"
        floors.append(STATE_FLOORS[("modal" if modal else "rigid") + ("_rate" if rate else "")])
    rms = np.sqrt(np.mean(np.asarray(S) ** 2, axis=0))
    return np.maximum(rms, np.asarray(floors))


# --- the fit --------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ShootingFit:
    """The result of `fit`: the problem at the final penalty, the solution, and per round
    `(penalty, iterations, largest defect, cost, status)`."""

    problem: ShootingProblem
    solution: BlockSolution
    rounds: list[tuple[float, int, float, float, Status]]
    segment_s: float
    steps: GridCheck  # the segments' fixed steps (`segment_grid`; substeps 0: adaptive)

    @property
    def max_defect(self) -> float:
        return self.rounds[-1][2]

    @property
    def iterations(self) -> int:
        return sum(r[1] for r in self.rounds)

    @property
    def converged(self) -> bool:
        return self.rounds[-1][4] is Status.CONVERGED and self.max_defect < DEFECT_TOL


def segment_options(options: SolverOptions, scale: np.ndarray, defect_tol: float = DEFECT_TOL) -> SolverOptions:
    """`options` with tolerances tight enough for defects of `defect_tol` (`SOLVE_FRACTION`)."""
    rtol = min(float(options.rtol), SOLVE_FRACTION * defect_tol)
    atol = min(float(options.atol), SOLVE_FRACTION * defect_tol * float(np.min(scale)))
    return dataclasses.replace(options, rtol=rtol, atol=atol)


def _forward(problem: ShootingProblem, s, z, data: SweepData | None = None, tolerances=None):
    """Every segment's outputs and scaled end state from scaled starts `s` (`_sweep`; `data`
    only sets the compiled program's shapes: pass the start states' to share theirs)."""
    N = problem.n_segments
    if data is None:
        R = 2 * problem.model.rig.embedding(problem.n_modes).shape[1]
        data = SweepData(jnp.zeros((N, 1)), jnp.zeros((N, 1, R)), jnp.zeros((N, R, 1)), jnp.zeros(N, bool),
                         jnp.zeros((N, len(problem.encoders))))
    tolerances = _tolerances(problem.options) if tolerances is None else tolerances
    _, end, out = _sweep(problem, jnp.asarray(z, float), jnp.asarray(s, float), jnp.ones(N, bool), data, tolerances)
    return out, end


def _jump_times(problem: ShootingProblem) -> np.ndarray | None:
    """The local times inside a segment where any segment's inputs jump (held voltages, zoh)."""
    T = float(problem.ts[-1])
    found = []
    for k in range(problem.n_segments):
        seg = jax.tree.map(lambda x: x[k], problem.segments)
        j = join_jump_times(seg.piezo, seg.motor)
        if j is not None:
            j = np.asarray(j, float).ravel()
            found.append(j[(j > 0) & (j < T)])
    return np.unique(np.concatenate(found)) if found else None


def segment_grid(problem: ShootingProblem, s, z, data: SweepData | None = None) -> tuple[ShootingProblem | None, GridCheck]:
    """Fixed steps on the segments' sample grid, as `sysid.problem.grid` gives single shooting.

    Adaptive segment solves need tolerances far below the defect tolerance
    (`SOLVE_FRACTION`), because their steps, and with them the end states, jitter with
    the parameters; on fixed steps the segment map is a smooth function and the defects
    can vanish whatever the step. The grid (each sample interval cut into `m` substeps,
    every input jump stepped to) is accepted at the smallest `m` whose outputs, from the
    starting states at the initial parameters, are within the fit's tolerances
    (`rtol * max|y| + atol` per output) of an adaptive solve `REFERENCE_FACTOR` tighter.
    Returns the problem on that grid (None if no grid up to `MAX_SUBSTEPS` is) and the check.
    `data`: the start states' `SweepData`, so that the reference runs their compiled program.
    """
    options = problem.options
    reference, _ = _forward(problem, s, z, data, _tolerances(options, REFERENCE_FACTOR))
    reference = np.asarray(reference)
    if not np.all(np.isfinite(reference)):
        return None, GridCheck(0, 0, np.nan)
    tolerance = options.rtol * np.max(np.abs(reference), axis=(0, 1)) + options.atol
    jumps = _jump_times(problem)
    ratio, m = np.inf, 1
    while m <= MAX_SUBSTEPS:
        grid = step_grid(np.asarray(problem.ts), m, jumps)
        fixed = dataclasses.replace(problem, options=dataclasses.replace(options, step_ts=jnp.asarray(grid)))
        out, _ = _forward(fixed, s, z, data)
        out = np.asarray(out)
        ratio = float(np.max(np.abs(out - reference) / tolerance)) if np.all(np.isfinite(out)) else np.inf
        if ratio <= 1.0:
            return fixed, GridCheck(m, len(grid) - 1, ratio)
        m *= 2
    return None, GridCheck(0, 0, ratio)


def max_defect(b: Blocks) -> float:
    e = np.abs(np.asarray(b.e)) * (np.asarray(b.w)[:, None] > 0)
    return float(np.max(e)) if e.size else 0.0


def fit(
    experiments: Sequence[Experiment], free: FreeParameters, segment_s: float, *, hold: bool = False,
    z0=None, max_steps: int = 100, tol: float = 0.1, penalties: Sequence[float] = PENALTIES,
    defect_tol: float = DEFECT_TOL, progress=False, restart: "ShootingFit | None" = None,
    weights: Sequence[np.ndarray] | None = None,
) -> ShootingFit:
    """Multiple-shooting Levenberg-Marquardt, the penalty raised until the defects are below `defect_tol`.

    `z0`: the start of the free values (default: `free`'s start). `restart`: a fit of the
    same logs and free values whose solution (values and segment states) and step grid
    this one starts from, where only the weights changed (`fit_with_noise`). `weights`: per log,
    a robust loss's sample weights (`build`).

    A free delay that ends past the segments' reach starts the fit again from where it
    ended, its segments reaching back `REACH_MARGIN` times that delay (`REACH_GROWTHS`
    times at most; then `ShootingError`)."""
    for growth in range(REACH_GROWTHS + 1):
        fitted = _fit_rounds(experiments, free, segment_s, hold=hold, z0=z0, max_steps=max_steps, tol=tol,
                             penalties=penalties, defect_tol=defect_tol, progress=progress, restart=restart,
                             weights=weights)
        problem, z = fitted.problem, fitted.solution.z
        beyond = delays_beyond(problem, z) if problem.lead else []
        if not beyond or growth == REACH_GROWTHS:
            break
        free, z0, restart = rebased(problem.free, z), None, None
        dt = float(problem.ts[1] - problem.ts[0])
        reach = (problem.lead - 1) * dt
        if hasattr(progress, "note"):
            progress.note(f"{beyond[0][0]} went to {1e3 * beyond[0][1]:.3g} ms, past the {1e3 * reach:.3g} ms the "
                          "segments reach back: fitting again from there, the segments reaching back "
                          f"{1e3 * REACH_MARGIN * max(v for _, v in beyond):.3g} ms")
    if problem.lead:
        check_delays(problem, z)
    return fitted


def fit_with_noise(
    experiments: Sequence[Experiment], free: FreeParameters, segment_s: float, *, progress=False,
    loss: Loss | None = None, **options,
) -> tuple[ShootingFit, NoiseModel, list[tuple]]:
    """`fit` inside the noise model's rounds, as single shooting's `noise.fit_noise`: each
    output's sigma not given is re-estimated from its residual (the log less the stitched
    segments: the maximum-likelihood sigma, floored at its `resolution`) and the fit run again
    from its estimate until every sigma settles (`SETTLED`, `MAX_ROUNDS` fits at most).
    With a robust `loss` (`sysid.problem.robust`) each round also recomputes every sample's
    weight from the stitched residuals, and an estimated sigma is their robust scale
    (iteratively reweighted least squares, until the weights settle too: `WEIGHTS_SETTLED`,
    `ROBUST_ROUNDS` fits at most).

    The first round weighs each output by its differenced MAD (`first_guess`), which a
    signal that changes much from sample to sample inflates: on a 200 Hz balancing log the
    beams' tips and the motor currents 7-15 times their noise, so the tilts and the position
    carried the fit and one variance scale set every standard error (`K_t`'s 95 % interval
    held the truth in 90 % of replicate logs, `zeta`'s standard errors were 2-5 times the
    estimates' spread; BENCHMARKS.md, "Multiple shooting through sensors"). Returns the last
    fit, the `NoiseModel` (its sigmas are the last fit's weights; its `outliers` with a robust
    loss), and every fit's penalty rounds as `(noise round, *ShootingFit.rounds[i])`."""
    loss = loss or Loss()
    given = [{n: n in e.noise for n in e.log.output_names} for e in experiments]
    floor = [{n: resolution(e, n) for n in e.log.output_names} for e in experiments]
    fitted = fit(experiments, free, segment_s, progress=progress, **options)
    fits = [fitted]
    sigma = [first_guess(e) for e in experiments]
    weights = [np.ones((e.log.t.size, len(e.log.output_names))) for e in experiments]
    max_rounds = ROBUST_ROUNDS if loss.robust else MAX_ROUNDS
    while (fitted.converged and len(fits) < max_rounds
           and (loss.robust or not all(all(g.values()) for g in given))):
        raw = residuals(fitted, experiments)
        spread = [np.array([robust_sigma(r[np.isfinite(r[:, j]), j]) for j in range(r.shape[1])]) if loss.robust
                  else np.sqrt(np.nanmean(r**2, axis=0)) for r in raw]
        new = [{n: sig[n] if g[n] else max(float(ml), floor_[n]) for n, ml in zip(e.log.output_names, spread_)}
               for e, sig, g, floor_, spread_ in zip(experiments, sigma, given, floor, spread)]
        change = max(abs(n_[k] / s_[k] - 1.0) for n_, s_ in zip(new, sigma) for k in n_)
        new_weights = weights
        if loss.robust:
            new_weights = []
            for r, sig, e in zip(raw, new, experiments):
                u = np.nan_to_num(r) / np.array([sig[n] for n in e.log.output_names])
                new_weights.append(np.where(np.isfinite(r), loss.weights(u), 1.0))
        moved = max(float(np.max(np.abs(a - b))) for a, b in zip(new_weights, weights))
        if change < SETTLED and moved < WEIGHTS_SETTLED:
            break
        sigma, weights = new, new_weights
        experiments = [dataclasses.replace(e, noise=dict(sig)) for e, sig in zip(experiments, sigma)]
        if hasattr(progress, "note"):
            what = f"the sigmas moved by up to {100 * change:.0f} %"
            if loss.robust:
                what += f", the sample weights by up to {moved:.2f}"
            progress.note(f"noise model: {what}; fitting again with them")
        # Only the weights changed: from the last solution and its step grid, at its final
        # penalty (and the higher ones if the defects need them). Should that not converge,
        # the whole continuation again from the last estimate.
        mu = fitted.rounds[-1][0]
        last = dict(options, penalties=tuple(p for p in options.get("penalties", PENALTIES) if p >= mu) or (mu,))
        robust = dict(weights=weights) if loss.robust else {}
        again = fit(experiments, fitted.problem.free, segment_s, restart=fitted, progress=progress, **robust, **last)
        if not again.converged:
            again = fit(experiments, fitted.problem.free, segment_s, z0=fitted.solution.z, progress=progress,
                        **robust, **options)
        fitted = again
        fits.append(fitted)
    names = [e.log.output_names for e in experiments]
    outliers = None
    if loss.robust:
        outliers = Outliers.find(loss, names, [e.log.t for e in experiments], weights,
                                 [np.stack([np.isfinite(e.log.outputs[n]) for n in e.log.output_names], axis=1)
                                  for e in experiments])
    model = NoiseModel(
        names, [np.array([sig[n] for n in ns]) for sig, ns in zip(sigma, names)],
        [np.array([g[n] for n in ns]) for g, ns in zip(given, names)],
        [np.array([f[n] for n in ns]) for f, ns in zip(floor, names)],
        [f.iterations for f in fits], costs=[f.rounds[-1][3] for f in fits], start_costs=[[] for _ in fits],
        statuses=[f.rounds[-1][4].label for f in fits], outliers=outliers,
    )
    rounds = [(k, *r) for k, f in enumerate(fits) for r in f.rounds]
    return fitted, model, rounds


def residuals(fit: ShootingFit, experiments: Sequence[Experiment]) -> list[Float[np.ndarray, "K m"]]:
    """Each log's residuals `(K, outputs)` in the outputs' units: the log less the stitched
    segments, NaN where a sample is missing."""
    return [np.stack([np.asarray(exp.log.outputs[n], float) for n in exp.log.output_names], axis=1) - sim
            for exp, sim in zip(experiments, stitched(fit, experiments))]


def rebased(free: FreeParameters, z) -> FreeParameters:
    """`free` parametrised from its values at `z`: `build` then gives segments whose lead covers them."""
    return eqx.tree_at(lambda f: f.u0, free, free.u0 + free.scale * jnp.asarray(z, float))


def _fit_rounds(
    experiments: Sequence[Experiment], free: FreeParameters, segment_s: float, *, hold: bool, z0, max_steps: int,
    tol: float, penalties: Sequence[float], defect_tol: float, progress, restart=None, weights=None,
) -> ShootingFit:
    """`fit` with the segments' reach as `free`'s start sets it (`delay_lead`)."""
    problem = build(experiments, free, segment_s, hold=hold, weights=weights)
    if restart is not None:  # its states, scales and steps; this problem's weights
        s, z, steps = restart.solution.s, restart.solution.z, restart.steps
        problem = dataclasses.replace(problem, options=restart.problem.options, state_scale=restart.problem.state_scale)
    else:
        z = jnp.zeros(len(free)) if z0 is None else jnp.asarray(z0, float)
        data = sweep_data(problem, experiments, segment_s)
        S = start_states(problem, experiments, segment_s, z, data)
        scale = state_scales(problem, S)
        problem = eqx.tree_at(lambda p: p.state_scale, problem, jnp.asarray(scale))
        s = jnp.asarray(S / scale)
        on_grid, steps = ((None, GridCheck(0, 0, np.nan)) if experiments[0].steps == "adaptive"
                          else segment_grid(problem, s, z, data))
        problem = on_grid if on_grid is not None else dataclasses.replace(
            problem, options=segment_options(problem.options, scale, defect_tol))
    # A restart is at an optimum already, where Gauss-Newton steps are good: its final damping.
    rounds, start, damping = [], None, INITIAL_DAMPING if restart is None else restart.solution.damping
    penalties = [float(mu) for mu in penalties]
    for i, mu in enumerate(penalties):
        problem = eqx.tree_at(lambda p: p.penalty, problem, jnp.asarray(mu))
        sol = block_levenberg_marquardt(linearise, s, z, problem, n_samples=problem.n_samples, max_steps=max_steps,
                                        tol=tol, progress=progress, start=start, damping=damping,
                                        desc=f"fit (multiple shooting, penalty {mu:g})")
        status = Status(int(sol.status))
        defect = max_defect(sol.blocks)
        rounds.append((mu, int(sol.steps), defect, float(sol.cost), status))
        s, z = sol.s, sol.z
        if status is Status.FAILED or (status is Status.CONVERGED and defect < defect_tol):
            break
        # The next round starts where this one ended, already linearised: its blocks with
        # the defect rows re-weighted (`linearise` only scales them by the penalty).
        if i + 1 < len(penalties):
            start = (eqx.tree_at(lambda b: b.w, sol.blocks, problem.link * penalties[i + 1]), sol.aux)
            # And with this round's final damping: it starts at the last optimum, where
            # Gauss-Newton steps are good. From the loop's initial damping, the later rounds
            # of the balancing benchmark took 4-6 steps each, the damping shrinking each
            # step's reach (BENCHMARKS.md, "Multiple shooting of a balancing log").
            damping = sol.damping
    return ShootingFit(problem, sol, rounds, float(segment_s), steps)


def start_outputs(experiments: Sequence[Experiment], free: FreeParameters, segment_s: float, *,
                  hold: bool = False) -> list[list[np.ndarray]]:
    """Each log's fitted columns at `free`'s start, every segment from its start state (the
    fit's rule, `start_states`), stitched, with the start's delays taken back out: what a
    free delay's start is searched on (`sysid.problem.sensor_starts`)."""
    problem = build(experiments, free, segment_s, hold=hold)
    z = jnp.zeros(len(free))
    data = sweep_data(problem, experiments, segment_s)
    S = start_states(problem, experiments, segment_s, z, data)
    scale = state_scales(problem, S)
    problem = eqx.tree_at(lambda p: p.state_scale, problem, jnp.asarray(scale))
    out, _ = _forward(problem, jnp.asarray(S / scale), z, data)
    values = np.asarray(free.values(z))
    logs = []
    for k, (exp, y) in enumerate(zip(experiments, stitch(np.asarray(out), experiments, segment_s, problem.lead))):
        t = np.asarray(exp.times, float)
        columns = []
        for j, name in enumerate(problem.outputs):
            delay = sum(float(v) for e, v in zip(free.elements, values)
                        if e.is_measurement and e.applies_to(k) and e.name == f"delay.{name}")
            columns.append(np.interp(t + delay, t, y[:, j]) if delay else y[:, j])
        logs.append(columns)
    return logs


def stitched(fit: ShootingFit, experiments: Sequence[Experiment]) -> list[np.ndarray]:
    """Simulated outputs of every log at its own samples, each from its segment's start."""
    return stitch(np.asarray(fit.solution.aux), experiments, fit.segment_s, fit.problem.lead)


def stitch(out: np.ndarray, experiments: Sequence[Experiment], segment_s: float, lead: int = 0) -> list[np.ndarray]:
    """Every log's samples from the segments' outputs `out` `(N, m + lead + 1, outputs)`: each
    sample from the segment it belongs to."""
    logs, k0 = [], 0
    for exp in experiments:
        lay = layout(exp, segment_s)
        parts = [out[k0 + k, lay.own(k, lead): lay.own(k, lead) + lay.m] for k in range(lay.n)]
        parts.append(out[k0 + lay.n - 1, lay.own(lay.n - 1, lead) + lay.m:])
        logs.append(np.concatenate(parts)[: lay.K])
        k0 += lay.n
    return logs


def robust_covariance(fit: ShootingFit, loss: Loss) -> Float[np.ndarray, "p p"]:
    """The sandwich covariance `[A^-1 B A^-1]_zz` of the free values (the fit's coordinates) of
    an M-estimate by multiple shooting, every segment state a nuisance value.

    `A` is the Hessian of the loss (`J^T diag(psi'(u)) J` over the measurement rows, `u` the
    residuals in noise sigmas without the robust weights, plus the defect rows as the fit
    weighs them: continuity is a constraint, not data) and `B = J^T diag(psi(u)^2) J`
    (`sysid.problem.robust.sandwich`, single shooting's). The states are eliminated as in
    `parameter_information`: `A^-1`'s columns for `z` are `[-A_ss^-1 A_sz; I] S^-1` with
    `S` the Schur complement, so `[A^-1 B A^-1]_zz = S^-1 Jz^T diag(psi^2) Jz S^-1` with
    `Jz = J_z - J_s A_ss^-1 A_sz`, the measurement rows' Jacobian along the states' response.
    """
    b = fit.solution.blocks
    root = np.asarray(fit.problem.segments.root_weight).reshape(b.r.shape)
    kept = root > 0
    root = np.where(kept, root, 1.0)
    u = np.where(kept, np.asarray(b.r) / root, 0.0)
    A_rows, B_rows = np.asarray(b.A) / root[..., None], np.asarray(b.B) / root[..., None]
    for curvature in (loss.dpsi(u), loss.weights(u)):
        # Cauchy's psi' is negative beyond K: if that leaves A indefinite, the IRLS weights'
        # Hessian (as single shooting's `sandwich`).
        c = np.sqrt(np.maximum(curvature, 0.0)) * kept
        hessian = Blocks(r=jnp.asarray(u), A=jnp.asarray(A_rows * c[..., None]), B=jnp.asarray(B_rows * c[..., None]),
                         e=b.e, Phi=b.Phi, G=b.G, w=b.w)
        S, Xz, _ = schur(normal_equations(hessian), WHISKER)
        S, Xz = np.asarray(S), np.asarray(Xz)
        if np.all(curvature >= 0) or np.min(np.linalg.eigvalsh((S + S.T) / 2)) > 0:
            break
    Jz = B_rows - np.einsum("nrd,ndp->nrp", A_rows, Xz)
    psi2 = loss.psi(u) ** 2 * kept
    middle = np.einsum("nrp,nr,nrq->pq", Jz, psi2, Jz)
    S_inv = np.linalg.pinv((S + S.T) / 2)
    return S_inv @ middle @ S_inv


def solver_output(fit: ShootingFit, experiments: Sequence[Experiment],
                  loss: Loss | None = None) -> tuple[SolverOutput, int]:
    """A `SolverOutput` for `sysid.results.result.summarize` and the nuisance count (segment states).

    Its `J` is a square root of the parameters' Schur complement (`J^T J = S`), so the
    covariance `summarize` forms is that of the parameters with the states eliminated;
    with a robust `loss`, of the inverse of the sandwich covariance (`robust_covariance`).
    """
    sol = fit.solution
    if loss is not None and loss.robust:
        S = np.linalg.pinv(robust_covariance(fit, loss))
    else:
        S = parameter_information(sol.blocks)
    lam, Q = np.linalg.eigh((S + S.T) / 2)
    J = np.sqrt(np.maximum(lam, 0.0))[:, None] * Q.T
    status = Status(int(sol.status))
    message = status.message(tol=0.1, max_steps=0, distance=float(sol.distance))
    message += (f"; multiple shooting, {fit.problem.n_segments} segments of {fit.segment_s:g} s, penalty "
                f"{fit.rounds[-1][0]:g}, largest continuity defect {fit.max_defect:.2g} (tolerance {DEFECT_TOL:g})")
    out = SolverOutput(
        solver="lm", z=np.asarray(sol.z), cost=float(sol.cost), iterations=fit.iterations, converged=fit.converged,
        message=message, r=np.asarray(sol.blocks.residuals()), J=J, simulated=stitched(fit, experiments),
    )
    return out, int(np.asarray(sol.s).size)


def report(fit: ShootingFit) -> dict:
    """The `shooting` entry of a result file (docs/shooting.md)."""
    p = fit.problem
    S = np.asarray(fit.solution.s) * np.asarray(p.state_scale)
    names = p.state_names
    return {
        "segment_s": fit.segment_s,
        "segments": p.n_segments,
        "lead_samples": p.lead,
        "state": names,
        "segment_states": S.tolist(),
        "state_scale": np.asarray(p.state_scale).tolist(),
        "defect_tolerance": DEFECT_TOL,
        "steps": fit.steps.to_json(),
        "max_defect": fit.max_defect,
        "rounds": [{"penalty": mu, "iterations": it, "max_defect": dmax, "cost": c, "status": st.name.lower()}
                   for mu, it, dmax, c, st in fit.rounds],
    }


def summarize(fit: ShootingFit, experiments: Sequence[Experiment], *, noise_model: bool = False,
              loss: Loss | None = None):
    """The `FitResult` of a multiple-shooting fit (standard errors with the states as nuisance values).

    `noise_model`: the weights are the noise model's sigmas (`fit_with_noise`), so the
    covariance is taken as it stands; else it is scaled by the residual variance. `loss`: a
    robust loss the fit used: the covariance is the sandwich's (`robust_covariance`)."""
    from sysid.results.result import summarize as summarize_fit

    out, nuisance = solver_output(fit, experiments, loss)
    # The logs' data, for fit percent and plots; adaptive steps, so that no step grid is
    # checked (the check simulates each whole log three times and is not used here).
    problem = Problem.build([dataclasses.replace(e, steps="adaptive") for e in experiments], fit.problem.free)
    result = summarize_fit(problem, experiments, out, nuisance=nuisance, noise_model=noise_model)
    p = fit.problem
    S = np.asarray(fit.solution.s) * np.asarray(p.state_scale)
    names = [f"{c}" for c in p.model.rig.free_names(p.n_modes)]
    starts, k0 = [], 0
    for exp in experiments:
        y = np.asarray(from_minimal(p.model.rig, p.n_modes, jnp.asarray(S[k0][:p.minimal_size])))
        k = len(names)
        starts.append({**{c: float(v) for c, v in zip(names, y[:k])}, **{f"{c}_dot": float(v) for c, v in zip(names, y[k:])}})
        k0 += layout(exp, fit.segment_s).n
    return dataclasses.replace(result, initial_states=starts)
