"""Priors and the posterior: the MAP fit against the closed form of a linear model with a
Gaussian prior, the uniform prior's walls, and NUTS against a Gaussian target of known
covariance (mean and covariance within their Monte Carlo error, R-hat and ESS)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import twfbip_jax  # noqa: F401  (float64)
from sysid.solvers.lm import ForwardJacobian, solve
from sysid.uncertainty.priors import WALL, PriorError, Priors, WithPrior, log_jacobian


def _linear(z, args):
    A, y = args
    return A @ z - y


@pytest.fixture(scope="module")
def linear():
    rng = np.random.default_rng(4)
    A = rng.normal(size=(40, 3))
    y = A @ np.array([1.0, 2.0, -0.5]) + rng.normal(size=40)
    return jnp.asarray(A), jnp.asarray(y)


def test_map_of_a_linear_model_with_gaussian_priors_is_the_closed_form(linear):
    A, y = linear
    priors = Priors.build(["a~normal(0.2, 0.3)", "c~lognormal(1.5, 2.0)"], ["a", "b", "c"])
    # c lives on log scale in the fit (z_c = log c), so its lognormal prior is Gaussian in z too.
    to_values = lambda z, args: jnp.array([z[0], z[1], jnp.exp(z[2])])
    model = lambda z, args: _linear(jnp.array([z[0], z[1], z[2]]), args)
    sol = solve(WithPrior(ForwardJacobian(model), to_values, priors), np.zeros((1, 3)), (A, y), n_samples=40, tol=1e-4)
    # Closed form in z: data rows A, prior rows e_a / 0.3 and e_c / log 2.
    P = np.diag([1 / 0.3**2, 0.0, 1 / np.log(2.0) ** 2])
    m = np.array([0.2 / 0.3**2, 0.0, np.log(1.5) / np.log(2.0) ** 2])
    expected = np.linalg.solve(np.asarray(A.T @ A) + P, np.asarray(A.T @ y) + m)
    # Within the stop's tolerance (1e-4 standard errors of the posterior), not to rounding.
    se = np.sqrt(np.diag(np.linalg.inv(np.asarray(A.T @ A) + P)))
    assert np.all(np.abs(np.asarray(sol.z[0]) - expected) < 1e-3 * se)
    # Its J carries the prior rows: J^T J is the posterior precision.
    np.testing.assert_allclose(np.asarray(sol.J[0].T @ sol.J[0]), np.asarray(A.T @ A) + P, rtol=1e-8)


def test_uniform_prior_is_a_bound(linear):
    A, y = linear
    priors = Priors.build(["b~uniform(0.0, 1.0)"], ["a", "b", "c"])
    sol = solve(WithPrior(ForwardJacobian(_linear), lambda z, args: z, priors), np.zeros((1, 3)), (A, y),
                n_samples=40, tol=1e-4)
    b = float(sol.z[0, 1])  # unconstrained, b is about 2
    assert 1.0 < b < 1.0 + 50 * WALL
    inside = Priors.build(["b~uniform(0.0, 5.0)"], ["a", "b", "c"])
    assert float(inside.residuals(jnp.array([0.0, 2.0, 0.0]))[0]) == 0.0


def test_prior_errors():
    with pytest.raises(PriorError, match="K_t is not a free value"):
        Priors.build(["K_t~normal(0.02, 0.01)"], ["gamma[0]", "gamma[1]"])
    with pytest.raises(PriorError, match="cannot read"):
        Priors.build(["gamma[0]=normal(1, 2)"], ["gamma[0]"])
    with pytest.raises(PriorError, match="sd > 0"):
        Priors.build(["gamma[0]~normal(1, 0)"], ["gamma[0]"])
    whole = Priors.build(["gamma~normal(1e-4, 1e-5)"], ["zeta[0,0]", "gamma[0]", "gamma[1]"])
    assert whole.index == (1, 2) and whole.labels == ("gamma[0]", "gamma[1]")
    with pytest.raises(PriorError, match="has a prior already"):
        Priors.build(["gamma~normal(1e-4, 1e-5)", "gamma[1]~normal(1e-4, 1e-5)"], ["gamma[0]", "gamma[1]"])


def test_log_density_of_a_lognormal_prior_in_z_is_normal():
    """In z = log c, lognormal(m, f) with the Jacobian is exactly normal(log m, log f)."""
    priors = Priors.build(["c~lognormal(1.5, 2.0)"], ["c"])
    f = lambda z: priors.log_density(jnp.exp(z)) + log_jacobian(jnp.exp, z)
    z = jnp.linspace(-2.0, 3.0, 7)
    got = jax.vmap(lambda zz: f(zz[None]))(z)
    want = -0.5 * ((z - np.log(1.5)) / np.log(2.0)) ** 2
    np.testing.assert_allclose(np.asarray(got - got[0]), np.asarray(want - want[0]), rtol=1e-12, atol=1e-12)


def test_forward_gradient_is_the_gradient():
    from sysid.uncertainty.posterior import forward_gradient

    g = lambda z: jnp.sum(jnp.sin(z) * z**2) - z[0] * z[1]
    f = forward_gradient(g)
    z = jnp.array([0.3, -1.2, 2.0])
    v, d = jax.value_and_grad(f)(z)
    np.testing.assert_allclose(float(v), float(g(z)), rtol=1e-14)
    np.testing.assert_allclose(np.asarray(d), np.asarray(jax.grad(g)(z)), rtol=1e-12)


def test_nuts_recovers_a_gaussian_of_known_covariance():
    pytest.importorskip("blackjax")
    from sysid.uncertainty.posterior import nuts

    cov = np.array([[2.0, 1.2, 0.0], [1.2, 1.0, -0.3], [0.0, -0.3, 0.5]])
    mu = np.array([1.0, -2.0, 0.3])
    P = jnp.asarray(np.linalg.inv(cov))
    logp = lambda z: -0.5 * (z - mu) @ P @ (z - mu)
    # A metric off the target's (diagonal, 1.5x): the sampler must still find the correlations.
    chains = nuts(logp, np.tile(mu, (4, 1)), 1.5 * np.diag(np.diag(cov)), draws=600, warmup=200, seed=1)
    v = chains.flat()
    assert chains.divergent.sum() == 0
    assert np.all(chains.rhat < 1.02), chains.rhat
    assert np.all(chains.ess > 400), chains.ess
    se_mean = np.sqrt(np.diag(cov) / chains.ess)
    assert np.all(np.abs(v.mean(axis=0) - mu) < 4 * se_mean), (v.mean(axis=0), mu, se_mean)
    # Covariance entries: Monte Carlo error of a (co)variance ~ sqrt((s_ii s_jj + s_ij^2) / ESS).
    ess = np.min(chains.ess)
    se_cov = np.sqrt((np.outer(np.diag(cov), np.diag(cov)) + cov**2) / ess)
    assert np.all(np.abs(np.cov(v.T) - cov) < 4 * se_cov), (np.cov(v.T), cov)
    summary = chains.summary_json()
    assert summary["divergences"] == 0 and summary["converged"] and summary["draws_per_second"] > 0
