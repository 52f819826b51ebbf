"""The unrolled Cholesky and solves against numpy, plain, batched and differentiated."""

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


PURE = ("unrolled", "loop")  # the `small_linalg.METHODS` written in jnp


@pytest.mark.parametrize("method", PURE)
@pytest.mark.parametrize("N", [1, 2, 5, 9, 21])
def test_factor_and_solve_match_numpy(N, method):
    factor, cho_solve = small_linalg.METHODS[method]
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
    factor, cho_solve = small_linalg.METHODS[method]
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
