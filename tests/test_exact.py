"""The exact solution of the linear rig (`twfbip_jax.integration.exact`) against a tight solver.

References no one can tune: superposition of the clamped rig's vector field (what makes
the rig linear), Dopri8 at rtol 1e-12 on the same sampled inputs, and central finite
differences of the exact solution in a damping ratio.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import twfbip_jax as tj
from twfbip_jax.eom.dynamics import System, vector_field
from twfbip_jax.inputs.signals import Sampled

CLAMPED = tj.Model(rig=tj.Clamped())
RATE, DURATION = 1000.0, 0.25
TIGHT = tj.SolverOptions.from_names("dopri8", rtol=1e-12, atol=1e-16, max_steps=100_000)
EXACT = tj.SolverOptions(exact=True)


def _times():
    return np.arange(int(round(DURATION * RATE)) + 1) / RATE


def _voltages(t):
    """A logged chirp pair with a step: every intersample kind has something to hold."""
    v1 = 40 * np.sin(2 * np.pi * (5 * t + 60 * t**2)) + 20 * (t > 0.1)
    v2 = 30 * np.cos(2 * np.pi * 17 * t) - 10 * (t > 0.05)
    return np.stack([v1, v2], axis=1)


def _params(n=2):
    p = tj.Params.paper(n)
    return p.replace(zeta=np.asarray(p.zeta) * 1.3, gamma=np.asarray(p.gamma) * 0.9)


@pytest.mark.parametrize("model", [CLAMPED, tj.Model.from_names(rig="clamped", basis="stepped"),
                                   tj.Model(rig=tj.Clamped(), self_weight_stiffness=True)],
                         ids=["uniform", "stepped", "self-weight"])
def test_clamped_field_is_affine_in_the_state(model):
    """f(t, a y1 + b y2) - f(t, 0) = a (f(t, y1) - f(t, 0)) + b (f(t, y2) - f(t, 0)) to round-off,
    at states as large as the beams reach, with a voltage on the patches."""
    assert tj.Clamped.linear and not tj.Robot.linear and not tj.Planar.linear
    t = _times()
    system = System.build(model, _params(3), Sampled(t, _voltages(t), "foh"), None)
    rng = np.random.default_rng(0)
    R = 2 * 2 * 3
    y1, y2 = (jnp.asarray(rng.normal(size=R)) * 5e-3 for _ in range(2))
    f = jax.jit(lambda y: vector_field(0.123, y, system))
    g0 = f(jnp.zeros(R))
    lhs = f(0.7 * y1 - 1.9 * y2) - g0
    rhs = 0.7 * (f(y1) - g0) - 1.9 * (f(y2) - g0)
    assert float(jnp.max(jnp.abs(lhs - rhs))) <= 1e-12 * float(jnp.max(jnp.abs(lhs)))


@pytest.fixture(scope="module")
def exact_outputs():
    return jax.jit(lambda p, piezo, ts: tj.simulate(p, piezo, None, model=CLAMPED, options=EXACT, ts=ts,
                                                      check=False, fields=("tip_deflection",)).tip_deflection)


def test_exact_solution_equals_a_tight_solve(exact_outputs):
    """A held and a pchip channel together (a linear one: the derivative test's)."""
    t = _times()
    piezo = Sampled(t, _voltages(t), ("zoh", "pchip"))
    p = _params()
    ref = tj.simulate(p, piezo, None, model=CLAMPED, options=TIGHT, ts=t)
    sim = tj.simulate(p, piezo, None, model=CLAMPED, options=EXACT, ts=t)
    assert sim.n_steps == len(t) - 1 and bool(jnp.all(sim.valid))
    for name in ("tip_deflection", "strain", "tip_specific_force", "q_dot"):
        a, b = np.asarray(getattr(ref, name)), np.asarray(getattr(sim, name))
        assert np.max(np.abs(a - b)) <= 1e-9 * np.max(np.abs(a)), name
    np.testing.assert_allclose(exact_outputs(p, piezo, jnp.asarray(t)), sim.tip_deflection, rtol=0, atol=1e-18)


def test_exact_solution_derivative_against_finite_differences(exact_outputs):
    t = _times()
    piezo = Sampled(t, _voltages(t), "foh")
    p = _params()

    def tip(scale):
        q = dataclasses.replace(p, zeta=p.zeta * scale)
        return exact_outputs(q, piezo, jnp.asarray(t))

    J = jax.jacfwd(tip)(1.0)
    h = 1e-5
    fd = (tip(1.0 + h) - tip(1.0 - h)) / (2 * h)
    assert float(jnp.max(jnp.abs(J - fd))) <= 1e-6 * float(jnp.max(jnp.abs(J)))


def test_exact_solution_refuses_what_it_cannot_solve():
    t = _times()
    piezo = Sampled(t, _voltages(t), "foh")
    with pytest.raises(ValueError, match="'robot' rig is not linear"):
        tj.simulate(tj.Params.paper(2), piezo, None, model=tj.Model(), options=EXACT, ts=t)
    jittered = t + np.concatenate([[0.0], 1e-5 * np.sin(np.arange(1, t.size))])
    with pytest.raises(ValueError, match="evenly spaced from 0 to t1"):
        tj.simulate(tj.Params.paper(2), piezo, None, model=CLAMPED, options=EXACT, ts=jittered)
    with pytest.raises(ValueError, match="evenly spaced from 0 to t1"):
        tj.simulate(tj.Params.paper(2), piezo, None, model=CLAMPED, options=EXACT, ts=t, t1=1.0)
