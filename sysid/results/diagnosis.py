"""Diagnoses that name the cause: which term of a sensor chain would explain the residuals.

A fit through ideal sensors of a log whose sensors are not ideal leaves the sensor's
defect in the residual `e = y_log - y_sim` (measured minus simulated), in a shape of
its own (`sysid.problem.measurement`, linearised about the ideal sensor):

    offset   e ~ offset                         a residual mean far from zero
    gain     e ~ (gain - 1) y_sim               a residual correlating with the output
    delay    e ~ -delay dy_sim/dt               the log lags the simulation
    drift    e ~ drift (t - t0)                 a residual growing in time
    spikes   a few samples many sigmas out      heavy tails

Each output's residual is regressed on the four shapes at once (the samples beyond
`SPIKE_SIGMAS` robust sigmas left out, so spikes do not bias it), which gives each
term's estimate and its t statistic; a term is named when it is significant
(`|t| > T_MIN`, far beyond the chance of a right fit's residual) and explains a
share of the residual's sum of squares of at least `SHARE_MIN` (so a model that
misses dynamics, whose coloured residual inflates every t, is not blamed on a
sensor). The delay is also measured directly, as the lag of the peak of the
cross-correlation between the logged and the simulated output. Spikes are named when
`MIN_SPIKES` samples lie beyond `SPIKE_SIGMAS` robust sigmas (Gaussian noise puts one
there in 5e8 samples). Each diagnosis is one line with the `--free` name (or
`--loss huber`) that fixes it. A column whose signal and residual are below its
noise floor carries no information and is not diagnosed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from jaxtyping import Float

from twfbip_jax.structure.outputs import output_table

SPIKE_SIGMAS = 6.0
MIN_SPIKES = 2
T_MIN = 5.0
SHARE_MIN = 0.05
MAX_LAG_SAMPLES = 25
MAD_TO_SIGMA = 1.482602218505602
TERMS = ("offset", "gain", "delay", "drift")


@dataclass(frozen=True)
class Diagnosis:
    """One named cause: `term` (a measurement term, or "spikes"), the `log` and `output`,
    the `estimate` (in the term's unit; for spikes their count), the share of the residual
    it explains and the one-line `message`."""

    log: str
    output: str
    term: str
    estimate: float
    share: float
    message: str

    @property
    def fix(self) -> str:
        return "--loss huber" if self.term == "spikes" else f"--free {self.term}.{self.output}"

    def to_json(self) -> dict:
        return {"log": self.log, "output": self.output, "term": self.term, "estimate": self.estimate,
                "share": self.share, "fix": self.fix, "message": self.message}


def _robust_sigma(e: Float[np.ndarray, " N"]) -> float:
    return float(MAD_TO_SIGMA * np.median(np.abs(e - np.median(e))))


def peak_lag(t: Float[np.ndarray, " K"], measured: Float[np.ndarray, " K"], simulated: Float[np.ndarray, " K"],
             max_lag: int = MAX_LAG_SAMPLES) -> int:
    """The lag in samples (>= 0) at which the logged output best matches the simulated one
    shifted later: the peak of their cross-correlation."""
    ok = np.isfinite(measured)
    y = np.where(ok, measured - np.mean(measured[ok]), 0.0)
    s = simulated - np.mean(simulated[ok])
    K = y.shape[0]
    best, best_lag = -np.inf, 0
    for lag in range(0, min(max_lag, K // 4) + 1):
        a, b = y[lag:], s[: K - lag]
        w = ok[lag:]
        c = np.dot(a[w], b[w]) / np.sqrt(np.sum(a[w] ** 2) * np.sum(b[w] ** 2) + 1e-300)
        if c > best:
            best, best_lag = c, lag
    return best_lag


def diagnose_output(
    log: str, output: str, t: Float[np.ndarray, " K"], measured: Float[np.ndarray, " K"],
    simulated: Float[np.ndarray, " K"], floor: float = 0.0, free: Sequence[str] = (),
) -> list[Diagnosis]:
    """The sensor defects that would explain one output's residual (empty: none found).

    `floor`: the column's noise floor (a column below it is not diagnosed); `free`: the
    measurement terms already fitted (`offset.w1_tip`), not suggested again.
    """
    t, y, s = (np.asarray(a, float) for a in (t, measured, simulated))
    ok = np.isfinite(y) & np.isfinite(s)
    if np.sum(ok) < 10:
        return []
    e = y - s
    if np.std(y[ok]) <= floor and np.sqrt(np.mean(e[ok] ** 2)) <= floor:
        return []
    unit = output_table(1)[output].unit
    found: list[Diagnosis] = []
    sigma = _robust_sigma(e[ok])
    # Beyond the robust sigma and the floor: a noise-free log's residual is the solver's
    # error, whose tails say nothing of the sensor.
    spikes = ok & (np.abs(e - np.median(e[ok])) > SPIKE_SIGMAS * max(sigma, floor, 1e-300))
    n_spikes = int(np.sum(spikes))
    if n_spikes >= MIN_SPIKES:
        z = (e[ok] - np.mean(e[ok])) / np.std(e[ok])
        kurtosis = float(np.mean(z**4) - 3.0)
        share = float(np.sum((e[spikes] - np.median(e[ok])) ** 2) / np.sum((e[ok] - np.median(e[ok])) ** 2))
        found.append(Diagnosis(log, output, "spikes", float(n_spikes), share,
                               f"{output} in {log}: {n_spikes} samples beyond {SPIKE_SIGMAS:g} sigma of the residual "
                               f"(heavy tails, excess kurtosis {kurtosis:.3g}; first at t = {t[spikes][0]:.4g} s): "
                               "a robust loss down-weights them: --loss huber"))
    use = ok & ~spikes
    rate = np.gradient(s, t)
    X = np.stack([np.ones_like(t), s, -rate, t - t[0]], axis=1)[use]
    # Unit-norm columns: the design's condition does not depend on the units.
    norms = np.linalg.norm(X, axis=0)
    norms = np.where(norms > 0, norms, 1.0)
    Xn = X / norms
    r = e[use]
    coef, *_ = np.linalg.lstsq(Xn, r, rcond=1e-12)
    rss = float(np.sum((r - Xn @ coef) ** 2))
    total = float(np.sum(r**2))
    dof = max(int(np.sum(use)) - X.shape[1], 1)
    s2 = rss / dof
    cov = np.linalg.pinv(Xn.T @ Xn) * s2
    estimates = coef / norms
    tstat = coef / np.sqrt(np.maximum(np.diag(cov), 1e-300))
    for i, term in enumerate(TERMS):
        name = f"{term}.{output}"
        if name in free:
            continue
        others = [k for k in range(len(TERMS)) if k != i]
        c_drop, *_ = np.linalg.lstsq(Xn[:, others], r, rcond=1e-12)
        share = (float(np.sum((r - Xn[:, others] @ c_drop) ** 2)) - rss) / max(total, 1e-300)
        # The term's part of the residual must also stand above the noise floor.
        size = abs(coef[i]) / np.sqrt(np.sum(use))
        if abs(tstat[i]) < T_MIN or share < SHARE_MIN or size <= floor:
            continue
        value = float(estimates[i])
        if term == "delay" and value <= 0:
            continue  # the log leads the simulation: no latency explains that
        if term == "offset":
            what = f"residual mean far from zero: an offset of {value:.4g} {unit}"
        elif term == "gain":
            what = f"residual correlates with the simulated output: a gain of {1 + value:.4g}"
        elif term == "delay":
            lag = peak_lag(t, y, s)
            what = (f"the log lags the simulation by {1e3 * value:.3g} ms (cross-correlation peak at lag {lag} "
                    f"samples)")
        else:
            what = f"residual grows linearly in time: a drift of {value:.4g} {unit}/s"
        found.append(Diagnosis(log, output, term, value if term != "gain" else 1 + value, share,
                               f"{output} in {log}: {what}, explaining {100 * share:.0f} % of the residual "
                               f"(t = {tstat[i]:.3g}): --free {name}"))
    return found


def diagnose_logs(
    logs: Sequence, simulated: Sequence[Float[np.ndarray, "K m"]], floors: Sequence[dict[str, float]] | None = None,
    free: Sequence[str] = (),
) -> list[Diagnosis]:
    """Every log's and output's diagnoses (columns of `simulated` in each log's output order)."""
    found = []
    for k, (log, sim) in enumerate(zip(logs, simulated)):
        floor = floors[k] if floors is not None else {}
        for j, name in enumerate(log.output_names):
            found += diagnose_output(log.name, name, log.t, log.outputs[name], np.asarray(sim)[:, j],
                                     floor.get(name, 0.0), free)
    return found
