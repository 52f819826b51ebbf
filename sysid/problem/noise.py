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
weight of a sigma of 1e-18.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from jaxtyping import Float

from twfbip_jax.structure.outputs import output_table

from sysid.problem.experiment import Experiment

MAD_TO_SIGMA = 1.482602218505602  # sigma / MAD of a Gaussian
SETTLED = 0.02  # relative change of every sigma between rounds below which they have settled
MAX_ROUNDS = 8


def resolution(experiment: Experiment, name: str) -> float:
    """The smallest noise sigma of output `name` the simulation can resolve: `rtol * max|y| + atol`."""
    y = experiment.log.outputs[name]
    scale = float(np.max(np.abs(y[np.isfinite(y)])))
    return experiment.options.rtol * scale + experiment.options.atol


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
    (each at that round's sigmas), every start's final cost and the `statuses`."""

    names: list[tuple[str, ...]]
    sigma: list[Float[np.ndarray, " m"]]
    given: list[Float[np.ndarray, " m"]]
    floor: list[Float[np.ndarray, " m"]]
    iterations: list[int]
    costs: list[float] = field(default_factory=list)
    start_costs: list[list[float]] = field(default_factory=list)
    statuses: list[str | None] = field(default_factory=list)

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


def _ml_sigmas(problem, out) -> list[Float[np.ndarray, " m"]]:
    """sqrt(mean raw residual^2) per log and output, from the weighted residual vector."""
    sigmas, start = [], 0
    for d in problem.experiments:
        K, m = d.mask.shape
        r = np.asarray(out.r[start:start + K * m]).reshape(K, m) * np.asarray(d.scale)
        start += K * m
        mask = np.asarray(d.mask)
        sigmas.append(np.sqrt(np.sum(np.where(mask, r, 0.0) ** 2, axis=0) / np.maximum(mask.sum(axis=0), 1)))
    return sigmas


def fit_noise(
    problem, experiments: Sequence[Experiment], z0: Float[np.ndarray, "S p"], solve: Callable,
) -> tuple[object, object, NoiseModel]:
    """Fit with the noise model: `solve(problem, z0)` (a `SolverOutput`), re-estimating
    the sigmas that are not given from its residuals until they settle.

    Returns the problem with the final sigmas, the last solver output and the `NoiseModel`.
    """
    names = [e.log.output_names for e in experiments]
    given = [np.array([n in e.noise for n in ns]) for e, ns in zip(experiments, names)]
    floor = [np.array([resolution(e, n) for n in ns]) for e, ns in zip(experiments, names)]
    sigma = [np.asarray(d.scale) for d in problem.experiments]
    out = solve(problem, z0)
    rounds = [out]
    while len(rounds) < MAX_ROUNDS and not all(g.all() for g in given) and out.converged:
        new = [np.where(g, s, np.maximum(ml, f)) for g, s, ml, f in zip(given, sigma, _ml_sigmas(problem, out), floor)]
        change = max(float(np.max(np.abs(n / s - 1))) for n, s in zip(new, sigma))
        if change < SETTLED:
            break
        sigma = new
        problem = problem.with_sigmas(sigma)
        out = solve(problem, out.z[None])
        rounds.append(out)
    return problem, out, NoiseModel(
        names, sigma, given, floor, [o.iterations for o in rounds], costs=[float(o.cost) for o in rounds],
        start_costs=[list(o.start_costs) for o in rounds],
        statuses=[None if o.status is None else o.status.label for o in rounds],
    )
