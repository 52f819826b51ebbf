"""The result of a fit: estimates with their uncertainty, fit quality and the result file.

`summarize` turns a solver's final point into a `FitResult`; the uncertainties and
the identifiability verdict come from `sysid.results.identifiability.analyse`, and
`FitResult.to_json` lays them out as in docs/log_format.md.

Fit percent is MATLAB's `compare`: `100 (1 - ||y - y_hat|| / ||y - mean(y)||)`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Float

from twfbip_jax.physics.constraints import NonNegative, Positive
from twfbip_jax.physics.params import Params

from sysid.problem.experiment import Experiment
from sysid.problem.free import FreeParameters
from sysid.problem.fitted import settings_json
from sysid.results.identifiability import Z95, Identifiability, analyse
from twfbip_jax.files import json_safe, write_json
from sysid.problem.residuals import Problem
from sysid.problem.robust import Loss, sandwich
from sysid.solvers.solution import SolverOutput


def fit_percent(measured: Float[np.ndarray, " K"], simulated: Float[np.ndarray, " K"]) -> float:
    """MATLAB's normalised root-mean-square fit, in percent, over the finite samples."""
    y, y_hat = np.asarray(measured, float), np.asarray(simulated, float)
    ok = np.isfinite(y)
    y, y_hat = y[ok], y_hat[ok]
    if not np.all(np.isfinite(y_hat)):
        return float("-inf")
    spread = np.linalg.norm(y - y.mean())
    if spread == 0:
        return float("nan")
    return float(100.0 * (1.0 - np.linalg.norm(y - y_hat) / spread))


@dataclass(frozen=True, eq=False)
class FitResult:
    """Everything a fit reports (see `to_json` for the file layout)."""

    labels: list[str]
    values: Float[np.ndarray, " p"]
    stderr: Float[np.ndarray, " p"]
    correlation: Float[np.ndarray, "p p"]
    identifiability: Identifiability
    cost: float
    residual_variance: float
    n_samples: int
    iterations: int
    converged: bool
    message: str
    solver: str
    fit_percent: dict[str, float]
    fit_percent_per_log: list[dict[str, float]]
    params: list[Params]
    initial_states: list[dict[str, float]]
    problem: Problem
    experiments: Sequence[Experiment]
    simulated: list[Float[np.ndarray, "K m"]]
    start_costs: list[float] = field(default_factory=list)
    #: What scales the covariance: "noise sigmas" (as they are) or "residual variance".
    covariance_from: str = "residual variance"
    #: Further JSON keys from outside this module (noise model, steps, adequacy).
    extra: dict[str, Any] = field(default_factory=dict)
    #: Why the solver stopped (`Status.label`: "converged", "stalled", ...); None if it does not say.
    status: str | None = None
    #: The residual analysis of the fitted logs (`sysid.results.residual_analysis`), once made.
    analysis: Any = None

    @property
    def ci95(self) -> Float[np.ndarray, "p 2"]:
        return np.stack([self.values - Z95 * self.stderr, self.values + Z95 * self.stderr], axis=1)

    def estimate(self, label: str) -> float:
        return float(self.values[self.labels.index(label)])

    def standard_error(self, label: str) -> float:
        return float(self.stderr[self.labels.index(label)])

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict: parameter entries in the shapes of `Params` (see docs/log_format.md)."""
        elements = self.problem.free.elements
        base = self.params[0]
        estimates: dict[str, Any] = {}
        stderr: dict[str, Any] = {}
        ci95: dict[str, Any] = {}
        free_mask: dict[str, Any] = {}
        ci = self.ci95
        n_logs = len(self.experiments)
        for i, e in enumerate(elements):
            if e.is_measurement and e.experiment is None:  # one sensor chain for every log
                estimates[e.name], stderr[e.name], ci95[e.name] = float(self.values[i]), float(self.stderr[i]), ci[i]
                free_mask[e.name] = True
                continue
            if e.is_state or e.is_measurement:
                key = e.name
                if key not in estimates:
                    estimates[key], stderr[key], ci95[key] = [None] * n_logs, [None] * n_logs, [None] * n_logs
                    free_mask[key] = [False] * n_logs
                estimates[key][e.experiment] = float(self.values[i])
                stderr[key][e.experiment] = float(self.stderr[i])
                ci95[key][e.experiment] = ci[i]
                free_mask[key][e.experiment] = True
                continue
            key = e.name
            if key not in estimates:
                shape = np.shape(getattr(base, key))
                estimates[key] = np.asarray(getattr(base, key), dtype=float).copy()
                stderr[key] = np.full(shape, np.nan)
                ci95[key] = np.full(shape + (2,), np.nan)
                free_mask[key] = np.zeros(shape, bool)
            estimates[key][e.index] = self.values[i]
            stderr[key][e.index] = self.stderr[i]
            ci95[key][e.index] = ci[i]
            free_mask[key][e.index] = True
        out = {
            "logs": [exp.log.path for exp in self.experiments],
            "rig": [exp.rig for exp in self.experiments] if n_logs > 1 else self.experiments[0].rig,
            "free": list(self.labels),
            "estimates": estimates,
            "stderr": stderr,
            "ci95": ci95,
            "free_mask": free_mask,
            "fit_percent": self.fit_percent,
            "fit_percent_per_log": self.fit_percent_per_log,
            "cost": self.cost,
            "residual_variance": self.residual_variance,
            "covariance_from": self.covariance_from,
            "n_samples": self.n_samples,
            "iterations": self.iterations,
            "converged": self.converged,
            "status": self.status,
            "message": self.message,
            "solver": self.solver,
            "start_costs": self.start_costs,
            "correlation": {"labels": list(self.labels), "matrix": self.correlation},
            "identifiability": self.identifiability.to_json(len(self.labels)),
            "params": self.params[0].to_dict() if n_logs == 1 else [p.to_dict() for p in self.params],
            "initial_state": self.initial_states,
            # What rebuilds the simulation (`twfbip compare`): model, solver settings, inputs.
            **settings_json(self.experiments[0]),
        }
        # The sensor chain a held-out log is compared through (`twfbip compare`): the first
        # log's fixed terms and the shared free ones (a log's own terms stay with it).
        out["measurement"] = {**dict(self.experiments[0].measurement),
                              **{e.name: float(self.values[i]) for i, e in enumerate(elements)
                                 if e.is_measurement and e.experiment is None}}
        out["ci95"] = {k: _intervals(v) for k, v in ci95.items()}
        out.update(self.extra)
        return json_safe(out)

    def write_json(self, path: str | os.PathLike) -> None:
        """Write `to_json()` atomically, with the umask's permissions (`twfbip_jax.files`)."""
        write_json(path, self.to_json())


def _intervals(x):
    """Nested lists of `[lo, hi]` pairs; null (not `[null, null]`) where no interval exists."""
    if x is None:
        return None
    if isinstance(x, list):  # one entry per log (initial states)
        return [_intervals(v) for v in x]
    a = np.asarray(x, dtype=float)
    if a.ndim == 1:
        return [float(a[0]), float(a[1])] if np.all(np.isfinite(a)) else None
    return [_intervals(v) for v in a]


@eqx.filter_jit
def _values_and_params(free: FreeParameters, z, bases: list[Params]):
    """The free values at `z`, their derivatives in `z` and each log's parameters: one small
    program (eagerly, some thirty of them, each compiled on a first run)."""
    values = free.values(z)
    return values, jnp.diag(jax.jacfwd(free.values)(z)), [free.params(b, values) for b in bases]


def summarize(
    problem: Problem, experiments: Sequence[Experiment], out: SolverOutput, *, noise_model: bool = False,
    nuisance: int = 0, loss: Loss | None = None,
) -> FitResult:
    """The `FitResult` at the solver's final point.

    `noise_model`: the problem's sigmas are the noise model's (`noise.fit_noise`: given
    or re-estimated until they settled), so the standard errors come from them alone;
    otherwise (a first guess) they are scaled by the residual variance.

    `nuisance`: unknowns estimated besides `out.z` and already eliminated from `out.J`
    (multiple shooting's segment states): they take degrees of freedom from the residual variance.

    `loss`: a robust loss (`sysid.problem.robust`) the fit used; the standard errors and
    correlations are then the sandwich covariance's.
    """
    free = problem.free
    values, dvalues, params = jax.tree_util.tree_map(
        np.asarray, _values_and_params(free, jnp.asarray(out.z), [d.params for d in problem.experiments]))
    n_samples = problem.n_samples
    log_space = [isinstance(e.constraint, (Positive, NonNegative)) for e in free.elements]
    stderr, corr, ident, variance = analyse(out.J, out.r, n_samples - nuisance, values, dvalues, free.labels,
                                            log_space, scale_by_residuals=not noise_model)
    if loss is not None and loss.robust:
        stderr, corr = _robust_covariance(problem, out, loss, dvalues, stderr, corr)
    per_log, pooled_y, pooled_yhat = [], {}, {}
    for data, sim in zip(problem.experiments, out.simulated):
        meas = np.where(np.asarray(data.mask), np.asarray(data.measured), np.nan)
        row = {}
        for j, name in enumerate(data.outputs):
            row[name] = fit_percent(meas[:, j], sim[:, j])
            pooled_y.setdefault(name, []).append(meas[:, j])
            pooled_yhat.setdefault(name, []).append(sim[:, j])
        per_log.append(row)
    pooled = {n: fit_percent(np.concatenate(pooled_y[n]), np.concatenate(pooled_yhat[n])) for n in pooled_y}
    states = []
    for k, exp in enumerate(experiments):
        s = {e.state: float(values[i]) for i, e in enumerate(free.elements) if e.is_state and e.experiment == k}
        states.append({**{name: float(v) for name, v in exp.y0.items()}, **s})
    return FitResult(
        labels=free.labels, values=values, stderr=stderr, correlation=corr, identifiability=ident,
        cost=out.cost, residual_variance=variance, n_samples=n_samples, iterations=out.iterations,
        converged=out.converged, message=out.message, solver=out.solver, fit_percent=pooled,
        covariance_from="noise sigmas" if noise_model else "residual variance",
        fit_percent_per_log=per_log, params=params, initial_states=states, problem=problem,
        experiments=experiments, simulated=out.simulated, start_costs=out.start_costs,
        status=None if out.status is None else out.status.label,
    )


def _robust_covariance(problem, out, loss, dvalues, stderr, corr):
    """Standard errors and correlations from the sandwich covariance of an M-estimate; the
    parameters the identifiability analysis left without (NaN) stay so."""
    root = np.concatenate([np.asarray(d.root_weight).reshape(-1) for d in problem.experiments])
    root = np.where(root > 0, root, 1.0)
    u, J = np.asarray(out.r) / root, np.asarray(out.J) / root[:, None]
    cov = sandwich(u, J, loss) * np.outer(dvalues, dvalues)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        robust_corr = cov / np.outer(sd, sd)
    keep = np.isfinite(stderr)
    stderr = np.where(keep, sd, np.nan)
    corr = np.where(np.outer(keep, keep), robust_corr, corr)
    return stderr, corr
