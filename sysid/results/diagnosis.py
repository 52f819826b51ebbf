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

import jax.numpy as jnp
import numpy as np
from jaxtyping import Float

from twfbip_jax.structure.outputs import output_table

from sysid.problem.measurement import delayed

SPIKE_SIGMAS = 6.0
MIN_SPIKES = 2
# Spikes hidden under a sensor term's residual are named only if what the terms leave has
# heavy tails (0.5 % spikes of 10-40 sigma give an excess kurtosis above 100, Gaussian noise 0).
SPIKE_KURTOSIS = 10.0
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


@dataclass
class _Regression:
    """The residual regressed on the terms' shapes: per term its estimate (in its unit), t
    statistic, share of the residual's sum of squares and RMS size; and the fit's RSS."""

    estimates: np.ndarray
    tstat: np.ndarray
    share: np.ndarray
    size: np.ndarray
    rss: float
    total: float
    remainder: np.ndarray  # the residual less the terms' fitted shapes, at every sample


def _regress(t, e, s, use, terms=(0, 1, 2, 3)) -> _Regression:
    """Least squares of `e` on `[1, s, -ds/dt, t - t0]` (the columns `terms`) over `use`."""
    rate = np.gradient(s, t)
    X_all = np.stack([np.ones_like(t), s, -rate, t - t[0]], axis=1)[:, list(terms)]
    X = X_all[use]
    # Unit-norm columns: the design's condition does not depend on the units.
    norms = np.linalg.norm(X, axis=0)
    norms = np.where(norms > 0, norms, 1.0)
    Xn = X / norms
    r = e[use]
    coef, *_ = np.linalg.lstsq(Xn, r, rcond=1e-12)
    rss = float(np.sum((r - Xn @ coef) ** 2))
    total = float(np.sum(r**2))
    cov = np.linalg.pinv(Xn.T @ Xn) * rss / max(r.size - len(terms), 1)
    out = _Regression(*(np.zeros(len(TERMS)) for _ in range(4)), rss, total, e - X_all @ (coef / norms))
    for k, i in enumerate(terms):
        others = [m for m in range(len(terms)) if m != k]
        c, *_ = np.linalg.lstsq(Xn[:, others], r, rcond=1e-12)
        out.share[i] = (float(np.sum((r - Xn[:, others] @ c) ** 2)) - rss) / max(total, 1e-300)
        out.estimates[i] = coef[k] / norms[k]
        out.tstat[i] = coef[k] / np.sqrt(max(cov[k, k], 1e-300))
        out.size[i] = abs(coef[k]) / np.sqrt(r.size)
    return out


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


def _excess_kurtosis(e: Float[np.ndarray, " N"]) -> float:
    z = (e - np.mean(e)) / max(float(np.std(e)), 1e-300)
    return float(np.mean(z**4) - 3.0)


def _spikes(e: Float[np.ndarray, " K"], ok: np.ndarray, floor: float) -> np.ndarray:
    """The samples beyond `SPIKE_SIGMAS` robust sigmas of `e` (and of the noise floor: a
    noise-free log's residual is the solver's error, whose tails say nothing of the sensor)."""
    sigma = _robust_sigma(e[ok])
    return ok & (np.abs(e - np.median(e[ok])) > SPIKE_SIGMAS * max(sigma, floor, 1e-300))


def _regress_terms(t, y, s, use) -> tuple[_Regression, float]:
    """The residual `y - s` regressed on the terms over `use`, with a delay found by shifting.

    A latency of a good fraction of a period is not linear in the delay (it also looks
    like a gain below 1): once the first regression sees one, shift the simulation by it
    until the delay's coefficient vanishes (Gauss-Newton on the delay), then regress again.
    Returns the regression (its delay estimate relative to the shift) and the shift."""
    delay = 0.0
    fit = _regress(t, y - s, s, use)
    for _ in range(8):
        if fit.tstat[2] < T_MIN or not np.isfinite(fit.estimates[2]):
            break
        delay = max(delay + float(fit.estimates[2]) / max(1.0 + float(fit.estimates[1]), 0.1), 0.0)
        shifted = np.asarray(delayed(jnp.asarray(t), jnp.asarray(s)[:, None], jnp.asarray([delay])))[:, 0]
        fit = _regress(t, y - shifted, shifted, use)
        if abs(fit.estimates[2]) < 1e-3 * delay:
            break
    return fit, delay


def diagnose_output(
    log: str, output: str, t: Float[np.ndarray, " K"], measured: Float[np.ndarray, " K"],
    simulated: Float[np.ndarray, " K"], floor: float = 0.0, free: Sequence[str] = (), robust: bool = False,
) -> list[Diagnosis]:
    """The sensor defects that would explain one output's residual (empty: none found).

    `floor`: the column's noise floor (a column below it is not diagnosed); `free`: the
    measurement terms already fitted (`offset.w1_tip`), not suggested again; `robust`: the
    fit used a robust loss, which has dealt with the spikes (they are still left out of
    the regression).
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
    # Spikes are judged against what the sensor terms leave: a latency's or an offset's
    # residual can be many noise sigmas wide and would hide them. First against the raw
    # residual, then against the regression's remainder, and the regression once more
    # without the spikes that the remainder shows.
    spikes = _spikes(e, ok, floor)
    fit, delay = _regress_terms(t, y, s, ok & ~spikes)
    wider = _spikes(fit.remainder, ok, floor)
    # Only heavy tails count there: a noise-free log's remainder is the solver's error,
    # whose few largest samples are not spikes.
    if np.any(wider & ~spikes) and _excess_kurtosis(fit.remainder[ok]) > SPIKE_KURTOSIS:
        spikes = spikes | wider
        fit, delay = _regress_terms(t, y, s, ok & ~spikes)
    use = ok & ~spikes
    n_spikes = int(np.sum(spikes))
    if n_spikes >= MIN_SPIKES and not robust:
        rest = fit.remainder
        kurtosis = _excess_kurtosis(rest[ok])
        share = float(np.sum((rest[spikes] - np.median(rest[ok])) ** 2) / np.sum((e[ok] - np.median(e[ok])) ** 2))
        found.append(Diagnosis(log, output, "spikes", float(n_spikes), share,
                               f"{output} in {log}: {n_spikes} samples beyond {SPIKE_SIGMAS:g} sigma of the residual "
                               f"(heavy tails, excess kurtosis {kurtosis:.3g}; first at t = {t[spikes][0]:.4g} s): "
                               "a robust loss down-weights them: --loss huber"))
    if delay > 0:
        # The delay's share: what the shift removes from the residual of the other three terms.
        without = _regress(t, e, s, use, terms=(0, 1, 3))
        fit.share[2] = (without.rss - fit.rss) / max(without.total, 1e-300)
        fit.tstat[2] = np.inf if fit.share[2] > 0 else 0.0
        fit.estimates[2] += delay
    for i, term in enumerate(TERMS):
        name = f"{term}.{output}"
        if name in free:
            continue
        share = float(fit.share[i])
        # The term's part of the residual must also stand above the noise floor.
        if abs(fit.tstat[i]) < T_MIN or share < SHARE_MIN or fit.size[i] <= floor:
            continue
        value = float(fit.estimates[i])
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
        strength = f"t = {fit.tstat[i]:.3g}, " if np.isfinite(fit.tstat[i]) else ""
        found.append(Diagnosis(log, output, term, value if term != "gain" else 1 + value, share,
                               f"{output} in {log}: {what}, explaining {100 * share:.0f} % of the residual "
                               f"({strength}{int(np.sum(use))} samples): --free {name}"))
    return found


def diagnose_logs(
    logs: Sequence, simulated: Sequence[Float[np.ndarray, "K m"]], floors: Sequence[dict[str, float]] | None = None,
    free: Sequence[str] = (), robust: bool = False,
) -> list[Diagnosis]:
    """Every log's and output's diagnoses (columns of `simulated` in each log's output order)."""
    found = []
    for k, (log, sim) in enumerate(zip(logs, simulated)):
        floor = floors[k] if floors is not None else {}
        for j, name in enumerate(log.output_names):
            found += diagnose_output(log.name, name, log.t, log.outputs[name], np.asarray(sim)[:, j],
                                     floor.get(name, 0.0), free, robust)
    return found
