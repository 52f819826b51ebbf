"""Where a fit's free sensor terms start: a delay at its searched lag, an offset at the data's.

Levenberg-Marquardt refines a delay only within about a quarter period of the fastest
component it sees: from the start of one sample interval, a sensor latency of many samples
on a log with a fast component is out of reach, and the fit settles on a wrong, local answer
(a strain gauge 30 ms behind under a 3-90 Hz chirp: the delay fitted at 8.8 ms, the gauge
factor at 0.69 for 1.07, the column fitted to 23 %; `benchmarks/delay_search.py`). And it
moves an unknown by at most three of its scales per iteration (`solvers.loop.MAX_STEP`; an
offset's scale is its column's spread): an offset of hundreds of spreads (a current sensor's
10 mA zero error under a run's 30 uA) takes more iterations than the fit allows.

So before the fit, each free delay and offset that has no initial guess starts where the
data put it. A simulation at the initial guess (the open-loop replay: in single shooting on
the fit's step grid, with its program; in multiple shooting of a balancing log, whose
replay diverges, the segments from their start states, stitched) gives each column `y`.

A delay: for each lag `d` of whole sample intervals from 0 to `MAX_DELAY_S` (at most a
quarter of the log) the log is regressed on `y(t - d)` and a constant (and time, where the
column's drift is free), each log on its own, since gains and offsets are yet to be fitted;
the residual sums of squares of the logs the delay acts on are added. The lag of the
smallest sum, refined between samples by the parabola through its neighbours, is the
start, if the regression's slope there is positive (as a gain must be) and the sum is below
`ADOPT_RATIO` of the one at the default start; otherwise the default start stays (a log
whose delay the data do not locate, e.g. a column below its noise).

An offset: the mean over the logs it acts on of `log - gain * y(t - delay)`, at the start's
gain and delay (the searched one): its least-squares value given the simulation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Float

from twfbip_jax.structure.outputs import fields_for, output_columns

from sysid.problem.experiment import Experiment
from sysid.problem.free import FreeElement, FreeParameters, as_unconstrained, parse_name
from sysid.problem.grid import check_options, fit_options
from sysid.problem.measurement import TERMS, split_name

MAX_DELAY_S = 0.1  # the longest lag searched [s]: a DAQ's, a filter's or a camera's latency
ADOPT_RATIO = 0.9  # a searched start replaces the default where it explains this much more


@dataclass(frozen=True)
class DelayStart:
    """Where the search put one free delay: `value` [s], the residual sums of squares at it
    and at the default start, and whether it was adopted."""

    label: str
    value: float
    default: float
    rss: float
    rss_default: float
    adopted: bool

    def to_json(self) -> dict:
        return {"value": self.value, "default": self.default, "rss_ratio": self.rss / self.rss_default
                if self.rss_default > 0 else float("nan"), "adopted": self.adopted}

    def note(self) -> str:
        if not self.adopted:
            return (f"{self.label}: no lag up to the search's limit explains the log better than the start "
                    f"({self.default * 1e3:.3g} ms); the fit starts there")
        return (f"{self.label} starts at {self.value * 1e3:.3g} ms: the lag at which the simulation at the initial "
                f"guess best explains the log (residual {100 * self.rss / self.rss_default:.2g} % of that at "
                f"{self.default * 1e3:.3g} ms)")


@dataclass(frozen=True)
class OffsetStart:
    """Where one free offset starts: the mean of the log less the simulation, and the ideal
    sensor's value it replaces."""

    label: str
    value: float
    default: float

    def to_json(self) -> dict:
        return {"value": self.value, "default": self.default, "adopted": True}

    def note(self) -> str:
        return (f"{self.label} starts at {self.value:.4g}: the mean of the log less the simulation at the "
                "initial guess")


def lag_scores(t: Float[np.ndarray, " K"], logged: Float[np.ndarray, " K"], simulated: Float[np.ndarray, " K"],
               lags: Float[np.ndarray, " J"], drift: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Residual sum of squares and slope of `logged ~ a simulated(t - lag) + b (+ c t)` per lag.

    `simulated(t - lag)` interpolates linearly between samples and holds the first value
    before the first sample (the measurement model's rule). Non-finite samples are left out."""
    t, logged, simulated = (np.asarray(x, float) for x in (t, logged, simulated))
    keep = np.isfinite(logged)
    finite = np.isfinite(simulated)
    rss, slope = np.full(len(lags), np.inf), np.zeros(len(lags))
    if not np.all(finite):
        return rss, slope
    tk, yk = t[keep], logged[keep]
    # The constant is taken out by centring; the rest is a normal equation of one or two columns.
    yc = yk - yk.mean()
    trend = [tk - tk.mean()] if drift else []
    for j, lag in enumerate(lags):
        shifted = np.interp(tk - lag, t, simulated, left=simulated[0])
        X = np.stack([shifted - shifted.mean(), *trend], axis=1)
        gram, b = X.T @ X, X.T @ yc
        if gram[0, 0] <= 0:
            continue
        coef = np.linalg.lstsq(gram, b, rcond=None)[0]
        rss[j], slope[j] = max(float(yc @ yc - coef @ b), 0.0), float(coef[0])
    return rss, slope


def _refined(lags: np.ndarray, rss: np.ndarray, j: int) -> float:
    """The lag of the smallest `rss`, between samples: the vertex of the parabola through `j`'s neighbours."""
    if 0 < j < len(lags) - 1 and np.all(np.isfinite(rss[j - 1:j + 2])):
        a, b, c = rss[j - 1], rss[j], rss[j + 1]
        curvature = a - 2 * b + c
        if curvature > 0:
            return float(lags[j] + 0.5 * (a - c) / curvature * (lags[1] - lags[0]))
    return float(lags[j])


def start_sensor_terms(
    experiments: Sequence[Experiment], free: FreeParameters, init: Mapping[str, object] = (),
    simulate: Callable[[], Sequence[Sequence[np.ndarray]]] | None = None,
) -> tuple[FreeParameters, list[DelayStart | OffsetStart]]:
    """`free` with each free delay and offset not named in `init` started where the data put it,
    and a record of each start (`DelayStart`, `OffsetStart`).

    `simulate()`: each log's fitted columns at the initial guess through ideal sensors,
    called only if a term is started (default: the open-loop replay on the fit's step grid;
    multiple shooting of a balancing log passes its segments' stitched outputs)."""
    params = experiments[0].params
    given: set[FreeElement] = set()
    for token in init:
        given.update(parse_name(token, params, len(experiments)))
    targets = [(i, e) for i, e in enumerate(free.elements)
               if e.is_measurement and split_name(e.name)[0] == "delay" and e not in given]
    offsets = [(i, e) for i, e in enumerate(free.elements)
               if e.is_measurement and split_name(e.name)[0] == "offset" and e not in given]
    if not targets and not offsets:
        return free, []
    values = np.asarray(free.values(jnp.zeros(len(free))))
    simulated = simulate() if simulate is not None else replayed(experiments, free)
    u0 = np.asarray(free.u0, dtype=float).copy()
    starts = []
    for i, e in targets:
        column = split_name(e.name)[1]
        drift = any(x.is_measurement and x.name == f"drift.{column}" for x in free.elements)
        default = float(values[i])
        total, slopes, lags = None, [], None
        for k, exp in enumerate(experiments):
            if not (e.applies_to(k) and column in exp.log.outputs):
                continue
            t = np.asarray(exp.times, float)
            dt = float(np.median(np.diff(t)))
            if lags is None:
                reach = min(MAX_DELAY_S, 0.25 * float(t[-1] - t[0]))
                lags = np.arange(0, int(reach / dt) + 1) * dt
            y = simulated[k][exp.log.output_names.index(column)]
            rss, slope = lag_scores(t, exp.log.outputs[column], y, lags, drift)
            total = rss if total is None else total + rss
            slopes.append(slope)
        if total is None or not np.any(np.isfinite(total)):
            continue
        positive = np.all(np.stack(slopes) > 0, axis=0)
        candidates = np.where(positive, total, np.inf)
        j = int(np.argmin(candidates))
        rss_default = float(np.interp(default, lags, total))
        value = max(_refined(lags, candidates, j), 0.0)
        adopted = bool(np.isfinite(candidates[j]) and candidates[j] < ADOPT_RATIO * rss_default and value > 0)
        starts.append(DelayStart(e.label, value if adopted else default, default, float(candidates[j]),
                                 rss_default, adopted))
        if adopted:
            u0[i] = as_unconstrained(e, value)
    started = eqx.tree_at(lambda f: f.u0, free, jnp.asarray(u0))
    values = np.asarray(started.values(jnp.zeros(len(free))))
    for i, e in offsets:
        column = split_name(e.name)[1]
        differences = []
        for k, exp in enumerate(experiments):
            if not (e.applies_to(k) and column in exp.log.outputs):
                continue
            t = np.asarray(exp.times, float)
            y = np.asarray(simulated[k][exp.log.output_names.index(column)], float)
            gain, delay = (_term(started, values, exp, k, term, column) for term in ("gain", "delay"))
            shifted = np.interp(t - delay, t, y, left=y[0]) if delay else y
            logged = np.asarray(exp.log.outputs[column], float)
            keep = np.isfinite(logged) & np.isfinite(shifted)
            differences.append(logged[keep] - gain * shifted[keep])
        found = np.concatenate(differences) if differences else np.array([])
        if found.size:
            value = float(np.mean(found))
            starts.append(OffsetStart(e.label, value, float(values[i])))
            u0[i] = as_unconstrained(e, value)
    return eqx.tree_at(lambda f: f.u0, free, jnp.asarray(u0)), starts


def _term(free: FreeParameters, values: np.ndarray, exp: Experiment, k: int, term: str, column: str) -> float:
    """A sensor term of `column` in log `k` at the start: free, else fixed in the log's sidecar, else ideal."""
    for e, v in zip(free.elements, values):
        if e.is_measurement and e.name == f"{term}.{column}" and e.applies_to(k):
            return float(v)
    return float(exp.measurement.get(f"{term}.{column}", TERMS[term].default))


def replayed(experiments: Sequence[Experiment], free: FreeParameters, adaptive: bool = False) -> list[list[np.ndarray]]:
    """Each log's fitted columns at `free`'s start through ideal sensors: the open-loop replay on
    the fit's step grid (the program of the grid's check: the same options and fields), or with
    the log's adaptive options (`adaptive`: multiple shooting, which checks no grid)."""
    values = np.asarray(free.values(jnp.zeros(len(free))))
    logs = []
    for k, exp in enumerate(experiments):
        y0 = free.initial_state(exp, k, values)
        options = check_options(exp.options if adaptive else fit_options(exp))
        sim = exp.simulate(free.params(exp.params, values), y0, options=options, fields=fields_for(exp.log.output_names))
        logs.append(list(np.asarray(output_columns(sim, exp.log.output_names)).T))
    return logs
