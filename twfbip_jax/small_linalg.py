"""Cholesky factorisation and solves for small SPD matrices, unrolled in pure `jnp`.

The vector field solves one `(2n + 5)`-square SPD system per evaluation. LAPACK's
batched Cholesky (`lapack_dpotrf_ffi`, what `jax.scipy.linalg.cho_factor` lowers to on
CPU) deadlocks under `shard_map` over forced host devices at batch sizes >= 8 (its
`ParallelBatchMap` waits on intra-op threads the other device holds), and for such
small matrices a custom call per evaluation costs more than the arithmetic. Here the
loops over rows and columns are Python loops, unrolled at trace time: the result is
plain elementwise XLA, which fuses, batches under `vmap` along the batch axis, and
differentiates in any mode. The cost grows as N^3 in ops; meant for N up to ~30.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float


def cholesky(A: Float[Array, "N N"]) -> Float[Array, "N N"]:
    """Lower `L` with `L L^T = A` (only the lower triangle of `A` is read)."""
    N = A.shape[-1]
    # Columns of L as length-N vectors, zero above the diagonal (left-looking).
    cols = []
    for k in range(N):
        below = A[k:, k]
        for j in range(k):
            below = below - cols[j][k:] * cols[j][k]
        d = jnp.sqrt(below[0])
        col = jnp.concatenate([jnp.zeros(k, A.dtype), d[None], below[1:] / d])
        cols.append(col)
    return jnp.stack(cols, axis=1)


def solve_lower(L: Float[Array, "N N"], B: Float[Array, "N m"]) -> Float[Array, "N m"]:
    """`L^-1 B` by forward substitution."""
    rows = []
    for i in range(L.shape[0]):
        r = B[i]
        for j in range(i):
            r = r - L[i, j] * rows[j]
        rows.append(r / L[i, i])
    return jnp.stack(rows)


def solve_upper_transposed(L: Float[Array, "N N"], B: Float[Array, "N m"]) -> Float[Array, "N m"]:
    """`L^-T B` by back substitution (L lower, so `L^T` is upper)."""
    N = L.shape[0]
    rows = [None] * N
    for i in reversed(range(N)):
        r = B[i]
        for j in range(i + 1, N):
            r = r - L[j, i] * rows[j]
        rows[i] = r / L[i, i]
    return jnp.stack(rows)


def cho_solve(L: Float[Array, "N N"], B: Float[Array, "N m"]) -> Float[Array, "N m"]:
    """`A^-1 B` from the factor `L = cholesky(A)`."""
    return solve_upper_transposed(L, solve_lower(L, B))
