"""The noise model of a fit: each output's noise standard deviation, given or estimated.

Residuals are divided by the noise sigma of their output (`residuals.py`). A
sigma is given (the sidecar `LOG.json`, the experiment's `noise`) or estimated as
MATLAB's `nlgreyest` does with `OutputWeight='noise'`: refitted with the sigmas
re-estimated from the residuals at the current estimate (`sigma_j^2 = mean
r_j^2`, the maximum-likelihood value for independent Gaussian noise of unknown
variance per output), until they settle. The first guess is robust and needs no
model: the median absolute deviation of the differenced samples, which removes a
smooth response and leaves the noise (scaled by 1.4826 / sqrt(2)).

Every sigma is floored at what the simulation itself resolves for that output,
`rtol * max|y| + atol`, the error the ODE solve is held to: a residual below it is
numerical error, not information. A channel that is numerically zero (a
symmetric run's heading, ~1e-18 rad) then carries no weight, instead of the
weight of a sigma of 1e-18. It is floored as well at the DAQ's quantisation: a
column whose values lie on a grid of step `q` (stated in the sidecar as
`channels.COL.quantum`, else detected from the logged values, `quantum`) cannot be
known better than the rounding's standard deviation `q / sqrt(12)`.

With a robust loss (`sysid.problem.robust`), each round also recomputes the samples'
weights from the residuals, and an estimated sigma is the residuals' robust scale
(`robust.robust_sigma`), which spikes do not inflate.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from jaxtyping import Float

from twfbip_jax.structure.outputs import output_table

from sysid.problem.experiment import Experiment
from sysid.problem.robust import Loss, Outliers, robust_sigma

MAD_TO_SIGMA = 1.482602218505602  # sigma / MAD of a Gaussian
SETTLED = 0.02  # relative change of every sigma between rounds below which they have settled
MAX_ROUNDS = 8
ROBUST_ROUNDS = 25  # rounds of reweighting a robust loss may take (each a short warm-started solve)
WEIGHTS_SETTLED = 0.01  # largest change of a robust weight between rounds below which they have settled
# A value grid must hold every sample to this fraction of its step to count as quantisation.
GRID_TOLERANCE = 1e-3
# ... and have at most this many distinct levels per sample: a continuous signal's samples
# are all distinct, and a step found among them would be an accident of rounding.
MAX_LEVELS_PER_SAMPLE = 0.5


def quantum(y: Float[np.ndarray, " K"]) -> float:
    """The step of the value grid the samples lie on (an ADC's LSB), or 0 if they lie on none.

    The step is the smallest gap between distinct values; the samples are quantised when
    every value is a whole number of steps from the smallest, to `GRID_TOLERANCE` of a step.
    """
    v = np.unique(np.asarray(y, float)[np.isfinite(y)])
    if v.size < 2 or v.size > MAX_LEVELS_PER_SAMPLE * np.sum(np.isfinite(y)):
        return 0.0
    gaps = np.diff(v)
    q = float(np.min(gaps))
    if q <= 1e-12 * float(np.max(np.abs(v))):
        return 0.0
    steps = (v - v[0]) / q
    return q if float(np.max(np.abs(steps - np.round(steps)))) < GRID_TOLERANCE else 0.0


def resolution(experiment: Experiment, name: str) -> float:
    """The smallest noise sigma of output `name` the data and the simulation resolve: the solver's
    error `rtol * max|y| + atol`, and at least the quantisation's `q / sqrt(12)` (the sidecar's
    step, else the one detected from the values)."""
    y = experiment.log.outputs[name]
    scale = float(np.max(np.abs(y[np.isfinite(y)])))
    q = experiment.quantum.get(name) or quantum(y)
    return max(experiment.options.rtol * scale + experiment.options.atol, q / np.sqrt(12.0))


def differenced_mad(y: Float[np.ndarray, " K"]) -> float:
    """Robust noise sigma from first differences of consecutive measured samples."""
    y = np.asarray(y, dtype=float)
    both = np.isfinite(y[1:]) & np.isfinite(y[:-1])
    d = (y[1:] - y[:-1])[both]
    if d.size == 0:
        return 0.0
    return float(MAD_TO_SIGMA * np.median(np.abs(d - np.median(d))) / np.sqrt(2.0))


def first_guess(experiment: Experiment) -> dict[str, float]:
    """Each output's sigma: the given one, else the differenced MAD, floored at `resolution`."""
    out = {}
    for name, y in experiment.log.outputs.items():
        if name in experiment.noise:
            out[name] = float(experiment.noise[name])
        else:
            out[name] = max(differenced_mad(y), resolution(experiment, name))
    return out


@dataclass(frozen=True)
class NoiseModel:
    """Per log, per output: `sigma` [SI unit], whether it was `given`, its `floor`
    (`resolution`); per round of re-estimation the solver's `iterations`, its final `costs`
    (each at that round's sigmas), every start's final cost and the `statuses`;
    `outliers`: what a robust loss down-weighted (None for least squares)."""

    names: list[tuple[str, ...]]
    sigma: list[Float[np.ndarray, " m"]]
    given: list[Float[np.ndarray, " m"]]
    floor: list[Float[np.ndarray, " m"]]
    iterations: list[int]
    costs: list[float] = field(default_factory=list)
    start_costs: list[list[float]] = field(default_factory=list)
    statuses: list[str | None] = field(default_factory=list)
    outliers: Outliers | None = None

    @property
    def rounds(self) -> int:
        return len(self.iterations)

    def rounds_json(self) -> list[dict]:
        """One entry per round: `{round, iterations, cost, start_costs, status}`."""
        return [{"round": k, "iterations": it, "cost": c, "start_costs": sc, "status": st}
                for k, (it, c, sc, st) in enumerate(zip(self.iterations, self.costs, self.start_costs, self.statuses))]

    def to_json(self, residuals: Sequence[Float[np.ndarray, "K m"]],
                masks: Sequence[Float[np.ndarray, "K m"]] | None = None) -> list[dict]:
        """Per log `{output: {sigma, unit, source, floor, at_floor, cost_share, rms_ratio}}`;
        `residuals` are each log's weighted residuals (`r / sigma`), masked samples zero
        (`masks`: which samples are data; default all). `rms_ratio` is the residuals' RMS
        in sigmas: about 1 when the model and the sigma are right."""
        total = sum(float(np.sum(np.asarray(r) ** 2)) for r in residuals) or 1.0
        table = output_table(1)
        masks = [np.ones(np.shape(r), bool) for r in residuals] if masks is None else masks
        logs = []
        for names, sigma, given, floor, r, mask in zip(self.names, self.sigma, self.given, self.floor, residuals, masks):
            r = np.asarray(r)
            share = np.sum(r**2, axis=0) / total
            rms = np.sqrt(np.sum(np.where(mask, r, 0.0) ** 2, axis=0) / np.maximum(np.sum(mask, axis=0), 1))
            logs.append({
                n: {"sigma": float(sigma[j]), "unit": table[n].unit, "source": "given" if given[j] else "estimated",
                    "floor": float(floor[j]), "at_floor": bool(not given[j] and sigma[j] <= floor[j]),
                    "cost_share": float(share[j]), "rms_ratio": float(rms[j]),
                    "samples": int(np.sum(mask[:, j]))}
                for j, n in enumerate(names)
            })
        return logs


def raw_residuals(problem, r: Float[np.ndarray, " M"]) -> list[Float[np.ndarray, "K m"]]:
    """Each log's residuals in the outputs' units, without the robust weights (masked samples 0)."""
    out, start = [], 0
    for d in problem.experiments:
        K, m = d.mask.shape
        w = np.asarray(d.root_weight)
        part = np.asarray(r[start:start + K * m]).reshape(K, m) / np.where(w > 0, w, 1.0) * np.asarray(d.scale)
        start += K * m
        out.append(np.where(np.asarray(d.mask), part, 0.0))
    return out


def _sigmas(problem, out, loss: Loss) -> list[Float[np.ndarray, " m"]]:
    """Per log and output: sqrt(mean raw residual^2) (the maximum-likelihood sigma), or with a
    robust loss the residuals' robust scale."""
    sigmas = []
    for d, r in zip(problem.experiments, raw_residuals(problem, out.r)):
        mask = np.asarray(d.mask)
        if loss.robust:
            sigmas.append(np.array([robust_sigma(r[mask[:, j], j]) for j in range(r.shape[1])]))
        else:
            sigmas.append(np.sqrt(np.sum(r**2, axis=0) / np.maximum(mask.sum(axis=0), 1)))
    return sigmas


def robust_weights(problem, r: Float[np.ndarray, " M"], sigma, loss: Loss) -> list[Float[np.ndarray, "K m"]]:
    """The loss's weights of every sample at the residual vector `r`, with the sigmas `sigma`."""
    return [loss.weights(raw / s) for raw, s in zip(raw_residuals(problem, r), sigma)]


def fit_noise(
    problem, experiments: Sequence[Experiment], z0: Float[np.ndarray, "S p"], solve: Callable,
    loss: Loss | None = None,
) -> tuple[object, object, NoiseModel]:
    """Fit with the noise model: `solve(problem, z0)` (a `SolverOutput`), re-estimating
    the sigmas that are not given from its residuals until they settle; with a robust
    `loss`, the samples' weights too (iteratively reweighted least squares).

    Returns the problem with the final sigmas (and weights), the last solver output and
    the `NoiseModel` (its `outliers` with a robust loss).
    """
    loss = loss or Loss()
    names = [e.log.output_names for e in experiments]
    given = [np.array([n in e.noise for n in ns]) for e, ns in zip(experiments, names)]
    floor = [np.array([resolution(e, n) for n in ns]) for e, ns in zip(experiments, names)]
    sigma = [np.asarray(d.scale) for d in problem.experiments]
    weights = [np.ones(d.mask.shape) for d in problem.experiments]
    out = solve(problem, z0)
    rounds = [out]
    max_rounds = ROBUST_ROUNDS if loss.robust else MAX_ROUNDS
    while len(rounds) < max_rounds and (loss.robust or not all(g.all() for g in given)) and out.converged:
        new = [np.where(g, s, np.maximum(ml, f)) for g, s, ml, f in zip(given, sigma, _sigmas(problem, out, loss), floor)]
        change = max(float(np.max(np.abs(n / s - 1))) for n, s in zip(new, sigma))
        new_weights = robust_weights(problem, out.r, new, loss) if loss.robust else weights
        moved = max(float(np.max(np.abs(a - b))) for a, b in zip(new_weights, weights))
        if change < SETTLED and moved < WEIGHTS_SETTLED:
            break
        sigma, weights = new, new_weights
        problem = problem.with_sigmas(sigma)
        if loss.robust:
            problem = problem.with_weights(weights)
        out = solve(problem, out.z[None])
        rounds.append(out)
    outliers = None
    if loss.robust:
        outliers = Outliers.find(loss, names, [e.log.t for e in experiments], weights,
                                 [np.asarray(d.mask) for d in problem.experiments])
    return problem, out, NoiseModel(
        names, sigma, given, floor, [o.iterations for o in rounds], costs=[float(o.cost) for o in rounds],
        start_costs=[list(o.start_costs) for o in rounds],
        statuses=[None if o.status is None else o.status.label for o in rounds], outliers=outliers,
    )
