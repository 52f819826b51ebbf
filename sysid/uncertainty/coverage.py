"""Coverage of the intervals, measured: how often a 95 % interval holds the truth.

`R` replicate logs of one experiment are its clean response at the truth plus fresh Gaussian
noise of the problem's sigmas (`bootstrap.replicate_outputs`, parametric, from the truth), so the
noise model is right by construction and any miscoverage is the interval's. Every replicate is
fitted from the fit's usual start (one vmapped batch, `bootstrap.refit_replicates`); its Wald
interval comes from its own Jacobian (`estimate +- 1.96 stderr`, the standard error on the
physical scale by the delta method, as a fit reports it), and with `bootstrap = B` its percentile
interval from `B` parametric replicates of its own estimate (all `R B` refits batched, chunk by
chunk). Reported per value: the fraction of replicates whose interval holds the truth (with its
binomial standard error), and the spread of the z-scores `(estimate - truth) / stderr` (1 when the
standard errors are right).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Float

from sysid.results.identifiability import Z95
from sysid.uncertainty.bootstrap import refit_replicates, replicate_outputs
from sysid.uncertainty.profile import covariance_z


@dataclass(frozen=True)
class Coverage:
    """Per replicate and value: the estimates, Wald standard errors, and whether each kind of
    interval (`covered[kind]`, `(R, p)`) holds `truth`; `converged` per replicate."""

    labels: list[str]
    truth: np.ndarray
    values: np.ndarray
    stderr: np.ndarray
    converged: np.ndarray
    covered: dict[str, np.ndarray]
    seconds: dict[str, float]
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def z_scores(self) -> np.ndarray:
        return (self.values - self.truth) / self.stderr

    def fractions(self) -> dict[str, np.ndarray]:
        ok = self.converged
        return {kind: c[ok].mean(axis=0) for kind, c in self.covered.items()}

    def to_json(self) -> dict[str, Any]:
        ok = self.converged
        n = int(ok.sum())
        z = self.z_scores[ok]
        return {
            "replicates": len(self.values), "converged": n, "labels": self.labels,
            "truth": dict(zip(self.labels, self.truth.tolist())),
            "coverage": {kind: dict(zip(self.labels, f.tolist())) for kind, f in self.fractions().items()},
            # binomial standard error of a fraction near the nominal 95 %
            "coverage_stderr": math.sqrt(0.95 * 0.05 / max(n, 1)),
            "z_std": dict(zip(self.labels, z.std(axis=0, ddof=1).tolist())) if n > 1 else None,
            "z_std_all": float(np.std(z, ddof=1)) if n > 1 else None,
            "mean_stderr": dict(zip(self.labels, np.nanmean(self.stderr[ok], axis=0).tolist())),
            "seconds": self.seconds, **self.extra,
        }

    def table(self) -> str:
        fr = self.fractions()
        kinds = list(fr)
        z = self.z_scores[self.converged]
        lines = [f"{'parameter':<14} {'truth':>12} " + " ".join(f"{k + ' 95 %':>14}" for k in kinds) + f" {'z std':>7}"]
        for j, label in enumerate(self.labels):
            lines.append(f"{label:<14} {self.truth[j]:12.6g} " + " ".join(f"{100 * fr[k][j]:13.1f}%" for k in kinds)
                         + f" {np.std(z[:, j], ddof=1):7.3f}")
        n = int(self.converged.sum())
        lines.append(f"{n} of {len(self.values)} replicates converged; a coverage's binomial standard error is "
                     f"{100 * math.sqrt(0.95 * 0.05 / max(n, 1)):.1f} %")
        return "\n".join(lines)


def coverage(problem, z_true: Float[np.ndarray, " p"], R: int, *, z_start: Float[np.ndarray, " p"] | None = None,
             bootstrap: int = 0, seed: int = 0, chunk: int = 64, max_steps: int = 100,
             say: Callable[[str], None] | None = None) -> Coverage:
    """The coverage of `problem`'s intervals at the truth `z_true` over `R` replicate logs, each
    fitted from `z_start` (default `z = 0`, the problem's initial guess); `bootstrap`: replicates
    per fit for the percentile interval (0: Wald only)."""
    say = say or (lambda msg: None)
    free = problem.free
    z_true = np.asarray(z_true, dtype=float)
    truth = np.asarray(free.values(jnp.asarray(z_true)))
    clean = [np.asarray(s) for s in problem.simulate_outputs(jnp.asarray(z_true))]
    measured = replicate_outputs(problem, clean, R, "parametric", seed)
    start = np.zeros_like(z_true) if z_start is None else np.asarray(z_start, dtype=float)
    Z, ok, seconds, J = refit_replicates(problem, start, measured, chunk=chunk, max_steps=max_steps, say=say,
                                         jacobians=True)
    values = np.asarray(jax.vmap(free.values)(jnp.asarray(Z)))
    dvalues = np.abs(np.asarray(jax.vmap(lambda z: jnp.diag(jax.jacfwd(free.values)(z)))(jnp.asarray(Z))))
    stderr = np.stack([dvalues[r] * np.sqrt(np.diag(covariance_z(J[r], 1.0))) for r in range(R)])
    covered = {"wald": np.abs(values - truth) <= Z95 * stderr}
    times = {"fits": seconds}
    if bootstrap:
        started = time.perf_counter()
        sims = [np.asarray(s) for s in jax.vmap(problem.simulate_outputs)(jnp.asarray(Z))]
        reps = [replicate_outputs(problem, [s[r] for s in sims], bootstrap, "parametric", seed + 1 + r) for r in range(R)]
        stacked = [np.concatenate([rep[k] for rep in reps]) for k in range(len(sims))]
        Zb, okb, _ = refit_replicates(problem, np.repeat(Z, bootstrap, axis=0), stacked, chunk=chunk,
                                      max_steps=max_steps, say=say)
        vb = np.asarray(jax.vmap(free.values)(jnp.asarray(Zb))).reshape(R, bootstrap, -1)
        okb = okb.reshape(R, bootstrap)
        inside = np.zeros_like(covered["wald"])
        for r in range(R):
            lo, hi = np.quantile(vb[r][okb[r]], [0.025, 0.975], axis=0) if okb[r].any() else (np.nan, np.nan)
            inside[r] = (lo <= truth) & (truth <= hi)
        covered["bootstrap"] = inside
        times["bootstrap"] = time.perf_counter() - started
    return Coverage(free.labels, truth, values, stderr, ok, covered, times)
