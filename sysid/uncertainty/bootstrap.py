"""The bootstrap of a fit as one batch: replicate logs made from the fit, all refitted at once.

Parametric: each replicate is the fit's simulated response plus fresh Gaussian noise of the
noise model's sigmas (per log and output). Residual: the fit's response plus its own residuals
(measured minus simulated) resampled in circular blocks (Kunsch's moving-block bootstrap), the
same blocks for every output of a log, so the residuals' autocorrelation within a block and
their correlation across outputs are kept; the block length is `K^(1/3)` samples by default (the
rate that balances the variance and bias of block-bootstrap variance estimates). A replicate
keeps the log's missing samples where they were (a missing source residual enters as 0).

Every replicate is refitted from the estimate by Levenberg-Marquardt with the fit's sigmas held
(the noise model's re-estimation moves them by a few percent at most, a second-order effect on
the spread). The refits are one `vmap`ped solve (`sysid.solvers.lm.solve`): the replicates'
measured outputs are stacked in the solver's arguments and each row's replicate number travels
in its state (`Replicate`, as `profile.Pinned` does with a held value), so there is one compile
for all replicates; `chunk` replicates run at a time to bound memory (the last chunk is padded
with repeats, keeping one shape). The percentile intervals and the spread of the replicates'
estimates go beside the Wald ones.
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
from jaxtyping import Array, Float

from sysid.solvers.lm import Status, solve

KINDS = ("parametric", "residual")


class BootstrapError(ValueError):
    """A bootstrap setting is not acceptable."""


class Replicate(eqx.Module):
    """`linearise` for `lm.solve` on the state `w = [z, b]`: the fit's problem with replicate `b`'s
    measured outputs (from the stack in the solver's arguments). `b` has a zero Jacobian column."""

    linearise: Callable

    def __call__(self, w: Float[Array, " p1"], args):
        problem, measured = args
        b = jnp.round(w[-1]).astype(jnp.int32)  # its step is zero; rounding guards against any drift
        data = eqx.tree_at(lambda p: [d.measured for d in p.experiments], problem, [m[b] for m in measured])
        r, J, _ = self.linearise(w[:-1], data)
        return r, jnp.concatenate([J, jnp.zeros((J.shape[0], 1), J.dtype)], axis=1), None


def replicate_outputs(problem, simulated: Sequence[np.ndarray], B: int, kind: str = "parametric", seed: int = 0,
                      block: int | None = None) -> list[np.ndarray]:
    """Per log, the `(B, K, m)` measured outputs of `B` replicates (missing samples 0, as `Problem` holds them)."""
    if kind not in KINDS:
        raise BootstrapError(f"bootstrap kind must be one of {', '.join(KINDS)}, got {kind!r}")
    if B < 1:
        raise BootstrapError(f"number of bootstrap replicates must be >= 1, got {B}")
    rng = np.random.default_rng(seed)
    out = []
    for d, sim in zip(problem.experiments, simulated):
        sim = np.asarray(sim, dtype=float)
        mask = np.asarray(d.mask)
        K, m = sim.shape
        if kind == "parametric":
            noise = rng.standard_normal((B, K, m)) * np.asarray(d.scale)
        else:
            resid = np.where(mask, np.asarray(d.measured) - sim, 0.0)
            L = max(1, int(round(K ** (1 / 3)))) if block is None else int(block)
            if not 1 <= L <= K:
                raise BootstrapError(f"bootstrap block length must be in 1..{K} samples, got {L}")
            n_blocks = math.ceil(K / L)
            starts = rng.integers(0, K, size=(B, n_blocks))
            index = (starts[:, :, None] + np.arange(L)[None, None, :]).reshape(B, -1)[:, :K] % K
            noise = resid[index]
        out.append(np.where(mask[None], sim[None] + noise, 0.0))
    return out


@dataclass(frozen=True)
class Bootstrap:
    """`values` `(B, p)`: each replicate's refitted physical values; `converged` per replicate;
    `ci95` `(p, 2)` percentile intervals and `stderr` over the converged ones; `seconds` of the refits."""

    labels: list[str]
    kind: str
    values: np.ndarray
    converged: np.ndarray
    seconds: float
    chunk: int
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def replicates(self) -> int:
        return len(self.values)

    @property
    def ci95(self) -> np.ndarray:
        v = self.values[self.converged]
        return np.quantile(v, [0.025, 0.975], axis=0).T if len(v) else np.full((self.values.shape[1], 2), np.nan)

    @property
    def stderr(self) -> np.ndarray:
        v = self.values[self.converged]
        return v.std(axis=0, ddof=1) if len(v) > 1 else np.full(self.values.shape[1], np.nan)

    def to_json(self, estimates: dict[str, Any] | None = None) -> dict[str, Any]:
        """The result file's `bootstrap` entry: `ci95` and `stderr` in the shapes of `estimates`
        (the result's, by label) when given, else by label."""
        ci, se = self.ci95, self.stderr
        if estimates is None:
            ci95 = {k: [float(a), float(b)] for k, (a, b) in zip(self.labels, ci)}
            stderr = dict(zip(self.labels, se.tolist()))
        else:
            ci95, stderr = _shaped(estimates, self.labels, ci, se)
        return {"replicates": self.replicates, "kind": self.kind, "converged": int(self.converged.sum()),
                "ci95": ci95, "stderr": stderr, "seconds": self.seconds, "chunk": self.chunk, **self.extra}


def _shaped(estimates, labels, ci, se):
    """`ci95` and `stderr` laid out as the result's `estimates` (NaN, later null, where not free)."""
    ci95, stderr = {}, {}
    for k, label in enumerate(labels):
        name, _, rest = label.partition("[")
        idx = tuple(int(i) for i in rest.rstrip("]").split(",")) if rest else ()
        if name.startswith("y0."):
            n = len(estimates[name])
            ci95.setdefault(name, [None] * n)[idx[0]] = [float(ci[k, 0]), float(ci[k, 1])]
            stderr.setdefault(name, [None] * n)[idx[0]] = float(se[k])
            continue
        shape = np.shape(estimates[name])
        if name not in stderr:
            stderr[name] = np.full(shape, np.nan)
            ci95[name] = np.full(shape + (2,), np.nan)
        stderr[name][idx] = se[k]
        ci95[name][idx] = ci[k]
    return ({k: v if isinstance(v, list) else _pairs(v) for k, v in ci95.items()},
            {k: v if isinstance(v, list) else v for k, v in stderr.items()})


def _pairs(a: np.ndarray):
    if a.ndim == 1:
        return [float(a[0]), float(a[1])] if np.all(np.isfinite(a)) else None
    return [_pairs(x) for x in a]


def refit_replicates(problem, z_hat: Float[np.ndarray, " p"], measured: Sequence[np.ndarray], *, chunk: int = 32,
                     max_steps: int = 100, tol: float = 0.1, say: Callable[[str], None] | None = None,
                     jacobians: bool = False):
    """Refit every replicate (`measured`: per log `(B, K, m)`) from `z_hat` (one start, or one per
    replicate `(B, p)`) in batches of `chunk`; returns the replicates' `z` `(B, p)`, whether each
    converged, and the wall time (and, with `jacobians`, each refit's Jacobian `(B, M, p)` at its end)."""
    from sysid.problem.residuals import residuals_and_jacobian

    say = say or (lambda msg: None)
    B = measured[0].shape[0]
    chunk = max(1, min(chunk, B))
    solver = Replicate(residuals_and_jacobian)
    stack = [jnp.asarray(m) for m in measured]
    starts = np.broadcast_to(np.asarray(z_hat, dtype=float), (B, np.shape(z_hat)[-1]))
    p = starts.shape[1]
    Z, ok = np.empty((B, p)), np.empty(B, bool)
    Js = [] if jacobians else None
    started = time.perf_counter()
    for first in range(0, B, chunk):
        rows = np.arange(first, first + chunk) % B  # the last chunk padded with repeats: one shape, one compile
        W = np.concatenate([starts[rows], rows[:, None].astype(float)], axis=1)
        sol = solve(solver, W, (problem, stack), n_samples=problem.n_samples, max_steps=max_steps, tol=tol)
        n = min(chunk, B - first)
        Z[first:first + n] = np.asarray(sol.z)[:n, :-1]
        ok[first:first + n] = np.asarray(sol.status)[:n] == Status.CONVERGED
        if jacobians:
            Js.append(np.asarray(sol.J)[:n, :, :-1])
        say(f"refitted {first + n} of {B} replicates")
    seconds = time.perf_counter() - started
    return (Z, ok, seconds, np.concatenate(Js)) if jacobians else (Z, ok, seconds)


def bootstrap(problem, z_hat: Float[np.ndarray, " p"], simulated: Sequence[np.ndarray], B: int, *,
              kind: str = "parametric", seed: int = 0, block: int | None = None, chunk: int = 32,
              max_steps: int = 100, tol: float = 0.1, say: Callable[[str], None] | None = None) -> Bootstrap:
    """The bootstrap of a fit of `problem` (its estimate `z_hat` and simulated outputs there,
    one `(K, m)` per log): `B` replicates of `kind`, refitted in batches of `chunk`."""
    measured = replicate_outputs(problem, simulated, B, kind, seed, block)
    Z, ok, seconds = refit_replicates(problem, z_hat, measured, chunk=chunk, max_steps=max_steps, tol=tol, say=say)
    values = np.asarray(jax.vmap(problem.free.values)(jnp.asarray(Z)))
    return Bootstrap(problem.free.labels, kind, values, ok, seconds, min(chunk, B))


def z_of_values(free, values: Float[np.ndarray, " p"]) -> np.ndarray:
    """The optimiser's coordinates of physical `values` (the inverse of `FreeParameters.values`)."""
    u = np.array([float(e.constraint.to_unconstrained(jnp.asarray(v))) for e, v in zip(free.elements, values)])
    return (u - np.asarray(free.u0)) / np.asarray(free.scale)
