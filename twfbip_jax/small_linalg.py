"""Cholesky factorisation and solves for small SPD matrices, unrolled in pure `jnp`.

The vector field solves one `(2n + 5)`-square SPD system per evaluation. LAPACK's
batched Cholesky (`lapack_dpotrf_ffi`, what `jax.scipy.linalg.cho_factor` lowers to on
CPU) deadlocks under `shard_map` over forced host devices at batch sizes >= 8 (its
`ParallelBatchMap` waits on intra-op threads the other device holds). Here the loops
are Python loops, unrolled at trace time into plain XLA, which fuses, batches under
`vmap` and differentiates in any mode. Two unrollings, measured (BENCHMARKS.md):

- up to `SCALAR_MAX` rows, entry by entry: every operation is on one entry per batch
  element, so under `vmap` it is one fused elementwise kernel; faster than LAPACK at
  N = 9, but the graph grows as N^3 and so does the compile (38 s at N = 21);
- above, column by column (row by row for the solves): O(N) whole-slice ops, a
  compile of seconds at N = 21, at some cost in run time.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

SCALAR_MAX = 11  # N = 2n + 5 for n <= 3; the compile grows fast above (12 s at N = 13)


def _cholesky_entries(A) -> list[list]:
    """Lower factor as nested lists of scalars (`L[i][j]`, `j <= i`)."""
    N = A.shape[-1]
    L = [[None] * N for _ in range(N)]
    for j in range(N):
        s = A[j, j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        L[j][j] = jnp.sqrt(s)
        inv = 1.0 / L[j][j]
        for i in range(j + 1, N):
            s = A[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s * inv
    return L


def _cholesky_columns(A):
    """Left-looking, one column per step: `L[k:, k] = (A[k:, k] - L[k:, :k] L[k, :k]) / L[k, k]`."""
    N = A.shape[-1]
    L = jnp.zeros_like(A)
    for k in range(N):
        # Products summed rather than `dot`s: they fuse with the slices.
        below = A[k:, k] - jnp.sum(L[k:, :k] * L[k, :k], axis=1)
        d = jnp.sqrt(below[0])
        L = L.at[k:, k].set(jnp.concatenate([d[None], below[1:] / d]))
    return L


def cholesky(A: Float[Array, "N N"]) -> Float[Array, "N N"]:
    """Lower `L` with `L L^T = A` (only the lower triangle of `A` is read)."""
    N = A.shape[-1]
    if N > SCALAR_MAX:
        return _cholesky_columns(A)
    L = _cholesky_entries(A)
    zero = jnp.zeros((), A.dtype)
    return jnp.stack([jnp.stack([L[i][j] if j <= i else zero for j in range(N)]) for i in range(N)])


def _substitute(L, B, lower: bool):
    """`L^-1 B` (lower) or `L^-T B` (L lower, `L^T` upper), one row per step."""
    N = L.shape[0]
    order = range(N) if lower else reversed(range(N))
    X = jnp.zeros_like(B)
    for i in order:
        if N > SCALAR_MAX:
            done = L[i, :i, None] * X[:i] if lower else L[i + 1 :, i, None] * X[i + 1 :]
            r = B[i] - jnp.sum(done, axis=0)
        else:
            r = B[i]
            for k in range(i) if lower else range(i + 1, N):
                r = r - (L[i, k] if lower else L[k, i]) * X[k]
        X = X.at[i].set(r / L[i, i])
    return X


def cho_solve(L: Float[Array, "N N"], B: Float[Array, "N m"]) -> Float[Array, "N m"]:
    """`A^-1 B` from the factor `L = cholesky(A)`."""
    return _substitute(L, _substitute(L, B, lower=True), lower=False)
