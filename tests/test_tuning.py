"""Gradient tuning through the nonlinear simulation: gradient vs finite differences, held-out gain
from the LQR and from the naive gain."""

import jax.numpy as jnp
import numpy as np
import pytest

import diffrax
import twfbip_jax as tj
from twfbip_jax.control.lqr import lqr_controller
from twfbip_jax.ensembles.distributions import LogNormal, Vary
from twfbip_jax.control.tuning import SCALE_FLOOR, BatchCost, cost_value, cost_value_and_grad, make_batch, naive_gain, naive_policy, tune

# Tight tolerances (the finite differences need them), no fall event and a short horizon:
# one compile of the cost and one of its gradient serve both tests.
OPTIONS = tj.SolverOptions(solver=diffrax.Tsit5(), rtol=1e-10, atol=1e-12, tilt_limit=None, max_steps=8192)
VARY = [Vary("K_t", None, LogNormal(0.02, 1.1))]


@pytest.fixture(scope="module")
def setup():
    p = tj.Params.paper(1)
    cost = BatchCost(lqr_controller(p, smooth=True), t1=1.0, n_samples=11, options=OPTIONS)
    return cost, make_batch(p, [0.05, 0.1], 0, VARY), make_batch(p, [0.07, 0.12], 1, VARY)


def test_gradient_matches_central_differences(setup):
    cost, train, _ = setup
    theta = jnp.zeros_like(cost.start.gain)
    _, g = cost_value_and_grad(cost, theta, train)
    direction = jnp.asarray(np.random.default_rng(0).standard_normal(theta.shape)) * (cost.scale > 0)
    h = 1e-4
    fd = (cost_value(cost, theta + h * direction, train) - cost_value(cost, theta - h * direction, train)) / (2 * h)
    np.testing.assert_allclose(float(jnp.sum(g * direction)), float(fd), rtol=1e-4)


def test_tuned_gain_beats_the_lqr_on_held_out_runs(setup):
    cost, train, held = setup
    result = tune(cost, train, steps=4, learning_rate=0.05, held_out=held)
    assert min(result.costs) < result.costs[0]
    assert result.held_out[1] < result.held_out[0]


def test_naive_gain_is_a_pd_on_each_motors_own_tilt():
    K = naive_gain(1)
    names = tj.state_names(1)
    nonzero = {(j, names[k]) for j, k in zip(*np.nonzero(K))}
    assert nonzero == {(0, "theta1"), (0, "theta1_dot"), (1, "theta2"), (1, "theta2_dot")}
    assert K[0, names.index("theta1")] < 0  # u = -K y: the wheel runs under the lean


def test_tuned_gain_beats_the_naive_start_on_held_out_runs(setup):
    cost, train, held = setup
    # The same horizon, samples, options and gain shape as the LQR's BatchCost: the compiled gradient is shared.
    naive = BatchCost(naive_policy(1), t1=cost.t1, n_samples=cost.n_samples, options=cost.options,
                      scale_floor=SCALE_FLOOR["naive"])
    result = tune(naive, train, steps=3, learning_rate=0.05, held_out=held)
    assert np.all(np.isfinite(result.costs)) and len(result.held_out_costs) == 3
    assert result.held_out[0] == result.held_out_costs[0]
    assert result.held_out[1] < result.held_out[0]
