"""The pure-XLA Cholesky and solves against numpy, plain, batched and differentiated: on arrays
(`cholesky`, `cho_solve`) and on lists of scalars (`cholesky_entries`, `cho_solve_entries`, what the
block elimination uses)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from twfbip_jax.eom import small_linalg


def _spd(N, seed, cond=1e6):
    """A random SPD matrix with eigenvalues spread over `cond`, like a mass matrix."""
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.normal(size=(N, N)))
    return (Q * np.geomspace(1.0, 1.0 / cond, N)) @ Q.T


def _entries(A):
    """`cholesky_entries` as an array (zeros above the diagonal)."""
    N = A.shape[-1]
    L = small_linalg.cholesky_entries(A)
    return jnp.stack([jnp.stack([L[i][j] if j <= i else jnp.zeros((), A.dtype) for j in range(N)]) for i in range(N)])


def _entries_solve(L, B):
    """`cho_solve_entries` column by column, from the array form of the factor."""
    N = L.shape[0]
    rows = [[L[i, j] for j in range(i + 1)] for i in range(N)]
    return jnp.stack([jnp.stack(small_linalg.cho_solve_entries(rows, [B[i, c] for i in range(N)]))
                      for c in range(B.shape[1])], axis=1)


PURE = {"arrays": (small_linalg.cholesky, small_linalg.cho_solve), "entries": (_entries, _entries_solve)}


@pytest.mark.parametrize("method, N", [(m, N) for m in PURE for N in (1, 2, 5, 9, 21) if m == "arrays" or N <= 9])
def test_factor_and_solve_match_numpy(N, method):
    factor, cho_solve = PURE[method]
    A = _spd(N, N)
    B = np.random.default_rng(0).normal(size=(N, 3))
    L = np.asarray(jax.jit(factor)(jnp.asarray(A)))
    np.testing.assert_allclose(L, np.linalg.cholesky(A), rtol=0, atol=1e-12 * np.max(np.abs(L)))
    assert np.all(np.triu(L, 1) == 0)
    X = np.asarray(cho_solve(jnp.asarray(L), jnp.asarray(B)))
    X_np = np.linalg.solve(A, B)
    # Backward-stable solve: error bounded by cond(A) eps relative to the solution.
    assert np.max(np.abs(X - X_np)) / np.max(np.abs(X_np)) < 1e6 * 1e-14
    # Small residual relative to |A| |X| (what a backward-stable solve guarantees).
    assert np.max(np.abs(A @ X - B)) < 1e-14 * N * np.max(np.abs(A)) * np.max(np.abs(X))


@pytest.mark.parametrize("method", PURE)
def test_batched_and_gradient(method):
    factor, cho_solve = PURE[method]
    As = jnp.asarray(np.stack([_spd(6, s, cond=1e3) for s in range(4)]))
    b = jnp.asarray(np.random.default_rng(1).normal(size=(6, 1)))
    solve = lambda A, b: cho_solve(factor(A), b)
    X = jax.vmap(solve, in_axes=(0, None))(As, b)
    for i in range(4):
        np.testing.assert_allclose(np.asarray(X[i]), np.linalg.solve(np.asarray(As[i]), np.asarray(b)), rtol=1e-10)
    # d/dA of c . A^-1 b = -(A^-T c)(A^-1 b)^T, only through the lower triangle read.
    c = jnp.ones(6)
    g = jax.grad(lambda A: c @ solve(A, b)[:, 0])(As[0])
    A = np.asarray(As[0])
    x, y = np.linalg.solve(A, np.asarray(b)[:, 0]), np.linalg.solve(A.T, np.ones(6))
    full = -np.outer(y, x)
    expected = np.tril(full + full.T, -1) + np.diag(np.diag(full))  # the symmetric input read from its lower half
    np.testing.assert_allclose(np.asarray(g), expected, rtol=1e-8, atol=1e-12)
