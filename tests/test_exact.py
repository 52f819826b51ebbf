"""The exact solution of the linear rig (`twfbip_jax.integration.exact`) against a tight solver.

References no one can tune: superposition of the clamped rig's vector field (what makes
the rig linear) and the beams' matrices against that field, Dopri8 at rtol 1e-12 on the
same sampled inputs, scipy's matrix exponential, and central finite differences of the
exact solution in a damping ratio.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import twfbip_jax as tj
from twfbip_jax.eom.dynamics import System, vector_field
from twfbip_jax.inputs.signals import Sampled
from twfbip_jax.integration import exact
from twfbip_jax.physics.clamped import beam_equations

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
    # The beams' matrices (`physics.clamped`, what the exact solution integrates) are this field:
    # f(t, y) = A y + b V(t), beam by beam, in the field's layout y = (q_1, q_2, q_1', q_2').
    A, b = (np.asarray(x) for x in exact.beam_matrices(beam_equations(system.params, system.integrals,
                                                                      model.self_weight_stiffness)))
    n = 3
    rows = [np.r_[j * n:(j + 1) * n, 2 * n + j * n:2 * n + (j + 1) * n] for j in range(2)]
    A_full, b_full = np.zeros((R, R)), np.zeros((R, 2))
    for j in range(2):
        A_full[np.ix_(rows[j], rows[j])] = A[j]
        b_full[rows[j], j] = b[j]
    forcing = b_full @ np.asarray(system.piezo(0.123))
    assert np.max(np.abs(np.asarray(g0) - forcing)) <= 1e-12 * np.max(np.abs(forcing))
    for y in (y1, y2):
        want = np.asarray(f(y) - g0)
        assert np.max(np.abs(A_full @ np.asarray(y) - want)) <= 1e-12 * np.max(np.abs(want))


@pytest.mark.parametrize("scale", [1e-3, 0.7, 40.0, 3e5])
def test_matrix_exponential_against_scipy(scale):
    """Norms that need no squaring, a few and many (a stiff beam at a slow sample rate);
    and its derivative in reverse mode (the fit's Adam) equals forward mode."""
    rng = np.random.default_rng(1)
    X = rng.normal(size=(8, 8))
    X = X - 2.0 * np.eye(8)  # stable, as a damped beam: e^X stays of order one
    X = scale * X / np.linalg.norm(X, 1)
    ref = scipy.linalg.expm(X)
    got = np.asarray(exact.expm(jnp.asarray(X)))
    assert np.max(np.abs(got - ref)) <= 1e-12 * max(np.max(np.abs(ref)), 1e-300) + 1e-300
    E = jnp.asarray(rng.normal(size=(8, 8)))
    fwd = jax.jvp(exact.expm, (jnp.asarray(X),), (E,))[1]
    rev = jax.grad(lambda a: jnp.sum(exact.expm(a) * E))(jnp.asarray(X))
    frechet = scipy.linalg.expm_frechet(X, np.asarray(E), compute_expm=False)
    assert np.max(np.abs(np.asarray(fwd) - frechet)) <= 1e-10 * np.max(np.abs(frechet)) + 1e-300
    # <grad, E> = <d expm(X)[E], E> (the reverse-mode gradient against the forward derivative)
    assert abs(float(jnp.sum(rev * E)) - float(jnp.sum(fwd * E))) <= 1e-10 * float(jnp.sum(jnp.abs(fwd * E)))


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
