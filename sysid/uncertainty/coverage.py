"""Coverage of the intervals, measured: how often a 95 % interval holds the truth.

`R` replicate logs of one experiment are its clean response at the truth plus fresh Gaussian
noise of the problem's sigmas (`bootstrap.replicate_outputs`, parametric), so the noise model is
right by construction and any miscoverage is the interval's. The clean response should come from
another path than the fit's own (`clean`, e.g. a tight adaptive solve), so that the fit's
discretisation is tested too; by default it is the fit's simulation at the truth. Every replicate
is fitted from the fit's usual start (one vmapped batch, `bootstrap.refit_replicates`); its Wald
interval comes from its own Jacobian (`estimate +- 1.96 stderr`, the standard error on the
physical scale by the delta method, as a fit reports it); with `profile = n` the first `n`
replicates get their profile likelihood intervals (every value profiled, `profile_likelihood` on
the replicate's data: one compiled batch serves all replicates; an open side counts as reaching
the bound); with `bootstrap = B` each replicate gets its percentile interval from `B` parametric
replicates of its own estimate (all `R B` refits batched, chunk by chunk). Reported per value: the
fraction of replicates whose interval holds the truth (with its binomial standard error), and the
spread of the z-scores `(estimate - truth) / stderr` (1 when the standard errors are right).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Float

from sysid.results.identifiability import Z95
from sysid.uncertainty.bootstrap import refit_replicates, replicate_outputs
from sysid.problem.residuals import residuals_and_jacobian
from sysid.uncertainty.profile import covariance_z, profile_likelihood


@dataclass(frozen=True)
class Coverage:
    """Per replicate and value: the estimates, Wald standard errors, and whether each kind of
    interval (`covered[kind]`, `(R, p)`: 1 or 0, NaN for a replicate the kind was not run on)
    holds `truth`; `converged` per replicate."""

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
        return {kind: np.nanmean(c[ok], axis=0) for kind, c in self.covered.items()}

    def counts(self) -> dict[str, int]:
        """Per kind, the converged replicates it was measured on."""
        ok = self.converged
        return {kind: int(np.sum(np.all(np.isfinite(c[ok]), axis=1))) for kind, c in self.covered.items()}

    def to_json(self) -> dict[str, Any]:
        ok = self.converged
        n = int(ok.sum())
        z = self.z_scores[ok]
        return {
            "replicates": len(self.values), "converged": n, "labels": self.labels,
            "truth": dict(zip(self.labels, self.truth.tolist())),
            "coverage": {kind: dict(zip(self.labels, f.tolist())) for kind, f in self.fractions().items()},
            "coverage_replicates": self.counts(),
            # binomial standard error of a fraction near the nominal 95 %, per kind
            "coverage_stderr": {kind: math.sqrt(0.95 * 0.05 / max(c, 1)) for kind, c in self.counts().items()},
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
        lines.append(f"{n} of {len(self.values)} replicates converged; " + ", ".join(
            f"{k} on {c} (binomial standard error {100 * math.sqrt(0.95 * 0.05 / max(c, 1)):.1f} %)"
            for k, c in self.counts().items()))
        return "\n".join(lines)


def coverage(problem, z_true: Float[np.ndarray, " p"], R: int, *, z_start: Float[np.ndarray, " p"] | None = None,
             clean: Sequence[np.ndarray] | None = None, bootstrap: int = 0, profile: int = 0, seed: int = 0,
             chunk: int = 64, max_steps: int = 100, say: Callable[[str], None] | None = None) -> Coverage:
    """The coverage of `problem`'s intervals at the truth `z_true` over `R` replicate logs, each
    fitted from `z_start` (default `z = 0`, the problem's initial guess); `clean`: per log the
    `(K, m)` noise-free outputs at the truth (default: the fit's own simulation); `bootstrap`:
    replicates per fit for the percentile interval (0: none); `profile`: how many of the replicates
    (the first ones) get profile likelihood intervals (0: none)."""
    say = say or (lambda msg: None)
    free = problem.free
    z_true = np.asarray(z_true, dtype=float)
    truth = np.asarray(free.values(jnp.asarray(z_true)))
    if clean is None:
        clean = [np.asarray(s) for s in problem.simulate_outputs(jnp.asarray(z_true))]
    clean = [np.asarray(c, dtype=float) for c in clean]
    measured = replicate_outputs(problem, clean, R, "parametric", seed)
    start = np.zeros_like(z_true) if z_start is None else np.asarray(z_start, dtype=float)
    Z, ok, seconds, J = refit_replicates(problem, start, measured, chunk=chunk, max_steps=max_steps, say=say,
                                         jacobians=True)
    values = np.asarray(jax.vmap(free.values)(jnp.asarray(Z)))
    dvalues = np.abs(np.asarray(jax.vmap(lambda z: jnp.diag(jax.jacfwd(free.values)(z)))(jnp.asarray(Z))))
    stderr = np.stack([dvalues[r] * np.sqrt(np.diag(covariance_z(J[r], 1.0))) for r in range(R)])
    covered = {"wald": (np.abs(values - truth) <= Z95 * stderr).astype(float)}
    times = {"fits": seconds}
    if profile:
        n_prof = min(int(profile), R)
        inside = np.full((R, len(truth)), np.nan)
        started = time.perf_counter()
        for r in range(n_prof):
            data = eqx.tree_at(lambda p: [d.measured for d in p.experiments], problem,
                               [jnp.asarray(m[r]) for m in measured])
            prof = profile_likelihood(residuals_and_jacobian, data, Z[r], range(len(truth)), labels=free.labels,
                                      to_values=free.values, n_samples=problem.n_samples, sigma2=1.0)
            for j, pp in enumerate(prof.profiles):
                lo, hi = pp.interval
                inside[r, j] = float((lo is None or lo <= truth[j]) and (hi is None or truth[j] <= hi))
            # the running count, so that a long study shows its profile coverage as it goes
            held = ", ".join(f"{lab} {int(np.sum(inside[:r + 1, j]))}" for j, lab in enumerate(free.labels))
            say(f"profiled {r + 1} of {n_prof} replicates; intervals holding the truth: {held}")
        covered["profile"] = inside
        times["profile"] = time.perf_counter() - started
        times["profile_per_replicate"] = times["profile"] / n_prof
    if bootstrap:
        started = time.perf_counter()
        sims = [np.asarray(s) for s in jax.vmap(problem.simulate_outputs)(jnp.asarray(Z))]
        reps = [replicate_outputs(problem, [s[r] for s in sims], bootstrap, "parametric", seed + 1 + r) for r in range(R)]
        stacked = [np.concatenate([rep[k] for rep in reps]) for k in range(len(sims))]
        Zb, okb, _ = refit_replicates(problem, np.repeat(Z, bootstrap, axis=0), stacked, chunk=chunk,
                                      max_steps=max_steps, say=say)
        vb = np.asarray(jax.vmap(free.values)(jnp.asarray(Zb))).reshape(R, bootstrap, -1)
        okb = okb.reshape(R, bootstrap)
        inside = np.full_like(covered["wald"], np.nan)
        for r in range(R):
            if okb[r].any():
                lo, hi = np.quantile(vb[r][okb[r]], [0.025, 0.975], axis=0)
                inside[r] = (lo <= truth) & (truth <= hi)
        covered["bootstrap"] = inside
        times["bootstrap"] = time.perf_counter() - started
    return Coverage(free.labels, truth, values, stderr, ok, covered, times)
