"""Cholesky factorisation and solves for small SPD matrices in pure `jnp`.

The vector field solves one `(2n + 5)`-square SPD system per evaluation. LAPACK's
batched Cholesky (`lapack_dpotrf_ffi`, what `jax.scipy.linalg.cho_factor` lowers to on
CPU) deadlocks under `shard_map` over forced host devices at batch sizes >= 8 (its
`ParallelBatchMap` waits on intra-op threads the other device holds). The versions
here are plain XLA, which fuses, batches under `vmap` and differentiates in any mode:

- `cholesky_entries`, `cho_solve_entries`: on nested lists of scalars, unrolled at
  trace time, for the block elimination of the robot's KKT system
  (`constrained_solve`), whose blocks are small;
- `cholesky`, `cho_solve`: on arrays, one `lax.fori_loop` over columns (rows for the
  solves): the same small graph for every N, so the compile does not grow with N;
  the fast path's factor of `M` on the rigs the elimination does not cover.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from typing import Sequence
from jaxtyping import Array, Float


def cholesky_entries(A: Sequence[Sequence]) -> list[list]:
    """Lower factor as nested lists of scalars (`L[i][j]`, `j <= i`) of `A` given by rows
    (an array or nested lists of scalars; only the lower triangle is read)."""
    N = len(A)
    L = [[None] * N for _ in range(N)]
    for j in range(N):
        s = A[j][j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        L[j][j] = jnp.sqrt(s)
        inv = 1.0 / L[j][j]
        for i in range(j + 1, N):
            s = A[i][j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s * inv
    return L


def cho_solve_entries(L: Sequence[Sequence], b: Sequence) -> list:
    """`A^-1 b` for one right-hand side of scalars, from `L = cholesky_entries(A)`."""
    N = len(L)
    y = [None] * N
    for i in range(N):
        r = b[i]
        for k in range(i):
            r = r - L[i][k] * y[k]
        y[i] = r / L[i][i]
    x = [None] * N
    for i in reversed(range(N)):
        r = y[i]
        for k in range(i + 1, N):
            r = r - L[k][i] * x[k]
        x[i] = r / L[i][i]
    return x


def cholesky(A: Float[Array, "N N"]) -> Float[Array, "N N"]:
    """Left-looking Cholesky as one `fori_loop` over columns: the same small graph for every N.

    Column `k` is `A[:, k] - L L[k]^T` with the columns `>= k` of `L` still zero, so
    the product sums over the finished columns only; the rows above `k` are masked.
    """
    N = A.shape[-1]
    rows = jnp.arange(N)

    def column(k, L):
        below = A[:, k] - L @ L[k]
        d = jnp.sqrt(below[k])
        return L.at[:, k].set(jnp.where(rows > k, below / d, jnp.where(rows == k, d, 0.0)))

    return jax.lax.fori_loop(0, N, column, jnp.zeros_like(A))


def cho_solve(L: Float[Array, "N N"], B: Float[Array, "N m"]) -> Float[Array, "N m"]:
    """`A^-1 B` by two `fori_loop` substitutions; entries not yet solved are zero, so
    each row's product with `X` sums over the solved ones only."""
    N = L.shape[0]

    def forward(i, X):
        return X.at[i].set((B[i] - L[i] @ X) / L[i, i])

    def backward(j, X):
        i = N - 1 - j
        return X.at[i].set((Y[i] - L[:, i] @ X) / L[i, i])

    Y = jax.lax.fori_loop(0, N, forward, jnp.zeros_like(B))
    return jax.lax.fori_loop(0, N, backward, jnp.zeros_like(B))
