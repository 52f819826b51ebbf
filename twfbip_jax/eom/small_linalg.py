"""Cholesky factorisation and solves for small SPD matrices in pure `jnp`.

The vector field solves one `(2n + 5)`-square SPD system per evaluation. LAPACK's
batched Cholesky (`lapack_dpotrf_ffi`, what `jax.scipy.linalg.cho_factor` lowers to on
CPU) deadlocks under `shard_map` over forced host devices at batch sizes >= 8 (its
`ParallelBatchMap` waits on intra-op threads the other device holds). The versions
here are plain XLA, which fuses, batches under `vmap` and differentiates in any mode.
`METHODS` names them for `Model.linear_solve`; measured in whole solves
(BENCHMARKS.md, `benchmarks/compile_variants.py`):

- "loop": one `lax.fori_loop` over columns (rows for the solves): the same small
  graph for every N, so the compile does not grow with N; the one `simulate_ensemble`
  uses on several devices (fastest pure-XLA variant to compile and to run);
- "unrolled": Python loops unrolled at trace time, entry by entry up to `SCALAR_MAX`
  rows (one fused elementwise kernel under `vmap`, fast in isolation, 0.55 us vs
  LAPACK's 0.88 us at N = 9, but the graph grows as N^3: 38 s compile at N = 21),
  column by column above. Inside Dopri8's 13 stages it compiles slower than "loop".
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jax.scipy.linalg
from typing import Sequence
from jaxtyping import Array, Float

SCALAR_MAX = 11  # N = 2n + 5 for n <= 3; the compile grows fast above (12 s at N = 13)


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
    L = cholesky_entries(A)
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


def _cholesky_loop(A):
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


def _cho_solve_loop(L, B):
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


#: `Model.linear_solve` names: (factor, solve) pairs, `solve(factor(A), B) = A^-1 B`.
#: "lapack": `jax.scipy.linalg.cho_factor` (a LAPACK custom call on CPU); "unrolled":
#: `cholesky`/`cho_solve` above; "loop": the `fori_loop` versions.
METHODS = {
    "lapack": (jax.scipy.linalg.cho_factor, jax.scipy.linalg.cho_solve),
    "unrolled": (cholesky, cho_solve),
    "loop": (_cholesky_loop, _cho_solve_loop),
}
