"""The fast path of the equations of motion against the autodiff-of-L reference, on random
states of every rig: the heading-frame mass matrix and velocity terms (`body_frame`), and the
solve (block elimination on the robot, the pure-XLA Cholesky elsewhere) against LAPACK's
Cholesky of the reference's full system."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import twfbip_jax as tj
from twfbip_jax.physics import body_frame, kinematics
from twfbip_jax.eom import dynamics
from twfbip_jax.eom.dynamics import Model, System, accelerations

RTOL = 1e-12  # relative to the largest entry: both paths are the same equations in float64


def _rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


def _random_states(k, n_states, seed):
    """Generic states: angles of O(1) rad, modal amplitudes of O(1 mm), rates of O(1)/s.

    They need not satisfy the no-slip constraint: both paths hold for any state."""
    rng = np.random.default_rng(seed)
    return jnp.asarray(rng.normal(size=(n_states, k)) * 0.7), jnp.asarray(rng.normal(size=(n_states, k)) * 2.0)


@eqx.filter_jit
def _both(system, q, qd):
    def one(q, qd):
        fast = accelerations(0.37, q, qd, system)[:2]
        ref = accelerations(0.37, q, qd, system, reference=True)[:2]
        terms = [f(q, qd, system) for f in (dynamics._terms_body_frame, dynamics._terms_autodiff)]
        T = [f(system.embedding @ q, system.embedding @ qd, system.params, system.integrals)
             for f in (body_frame.kinetic_energy, kinematics.kinetic_energy)]
        return fast, ref, terms, T

    return jax.vmap(one)(q, qd)


# Every rig with one mode and the options off, and with three modes and both options on;
# the robot at the paper's n = 2 with each combination. The options touch only the forces
# and U, which both paths share, and neither path branches on n (only its arrays' sizes
# change): each case is one compile, and compiles are this file's cost.
CASES = [(rig, n, opt, opt) for rig in ("robot", "clamped", "planar") for n, opt in ((1, False), (3, True))]
CASES += [("robot", 2, a, b) for a in (False, True) for b in (False, True)]


@pytest.mark.parametrize("rig, n, motor_reaction, self_weight", CASES)
def test_fast_path_equals_autodiff_reference(rig, n, motor_reaction, self_weight):
    p = tj.Params.paper(n)
    model = Model(rig=tj.RIGS[rig](), motor_reaction=motor_reaction, self_weight_stiffness=self_weight)
    system = System.build(model, p, tj.Step([1.0, -0.6]), tj.PaperLaw())
    q, qd = _random_states(system.embedding.shape[1], 6, seed=n + 10 * motor_reaction + 100 * self_weight)
    (acc, lam), (acc_ref, lam_ref), ((M, c), (M_ref, c_ref)), (T, T_ref) = _both(system, q, qd)
    assert _rel(T, T_ref) < RTOL
    assert _rel(M, M_ref) < RTOL
    assert _rel(c, c_ref) < RTOL
    assert np.max(np.abs(np.asarray(c_ref))) > 1e-3  # velocity and gravity terms are exercised
    for i in range(q.shape[0]):
        assert _rel(acc[i], acc_ref[i]) < RTOL, (i, _rel(acc[i], acc_ref[i]))
    if rig == "robot":
        assert np.all(np.abs(np.asarray(lam_ref)) > 1e-6)
        np.testing.assert_allclose(np.asarray(lam), np.asarray(lam_ref), rtol=RTOL, atol=0)
    else:
        assert np.all(np.asarray(lam) == 0)


def test_elimination_derivatives_equal_the_reference():
    """Forward and reverse derivatives through the elimination's `custom_linear_solve`
    (in the state and in parameters that enter `M`, the forces and the constraint) equal
    those of the autodiff-of-L terms with LAPACK's Cholesky on the full KKT system."""
    p = tj.Params.paper(2)
    q, qd = _random_states(9, 1, seed=7)

    def f(x, reference):
        q, qd, m_b, a, gamma = x
        params = eqx.tree_at(lambda r: (r.m_b, r.a, r.gamma), p, (m_b, a, gamma))
        system = System.build(Model(), params, tj.Step([1.0, -0.6]), tj.PaperLaw())
        acc, lam, _ = accelerations(0.37, q, qd, system, reference=reference)
        return jnp.concatenate([acc, lam[None]])

    x = (q[0], qd[0], p.m_b, p.a, p.gamma)
    ref = jax.jit(jax.jacfwd(lambda x: f(x, True)))(x)
    for jac in (jax.jacfwd, jax.jacrev):
        got = jax.jit(jac(lambda x: f(x, False)))(x)
        for g, r in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(ref)):
            assert np.max(np.abs(np.asarray(r))) > 0
            assert _rel(g, r) < 1e-10, (jac.__name__, _rel(g, r))
