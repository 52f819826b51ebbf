"""The exponential integrator of the beams' split (`integration.exponential`).

Its phi-functions against their series and the augmented matrix exponential (scipy);
its solve against the exact solution on the clamped rig, against Dopri8 at a tight
tolerance on the robot and the planar rig, and against the independent SymPy + scipy
peer (`benchmarks/sympy_peer.py`) on the robot at n = 2; its gradient against finite
differences. Each solve case is one compiled function of the states alone (no outputs)
with the tolerance a runtime value, so that the reference and the solve under test share
it. The comparison at n = 1..8 on every rig is `benchmarks/solvers.py --exponential-check`.
"""

import math
import os
import sys

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import twfbip_jax as tj
from twfbip_jax.eom.dynamics import System
from twfbip_jax.integration import exponential
from twfbip_jax.integration.exact import solve_linear
from twfbip_jax.integration.simulate import integrate
from twfbip_jax.structure.state import reduce_state

T1, SAMPLES = 0.05, 11
RTOL = 1e-8
TIGHT = 1e-12
PIEZO = (1.0, 0.9)  # both sides differ, so Y and phi move
# The worst error over the samples relative to each coordinate's range, at RTOL, against a
# reference at TIGHT: what the step-size controller's local tolerance gives after 0.05 s.
AGREE = 1e-5  # measured against Dopri8: 5.4e-8 (robot), 1.8e-9 (planar) at n = 2; at n = 7, 8.5e-6 and 2.3e-5 (BENCHMARKS.md)


def _start(model, n):
    """A tilted, moving start that keeps the wheels' no-slip constraint (phi = 0, Y_dot = 0)."""
    values = {"theta1": 0.05, "theta2": 0.02, "X_dot": 0.1, "theta1_dot": 0.3}
    if model.rig.name == "clamped":
        values = {}  # from rest: the piezo steps move every beam coordinate
    elif model.rig.name == "planar":
        values = {"theta1": 0.05, "X_dot": 0.1, "theta1_dot": 0.3}
    return reduce_state(model.rig, n, tj.initial_state(n, values, model=model))


def _system(model, params):
    motor = None if model.rig.name == "clamped" else tj.PaperLaw()
    return System.build(model, params, tj.Step(jnp.array(PIEZO)), motor)


@eqx.filter_jit
def _solve(model, params, y0, solver, rtol):
    ts = jnp.linspace(0.0, T1, SAMPLES)
    options = tj.SolverOptions(solver=solver, rtol=rtol, atol=rtol * 1e-2, tilt_limit=None)
    traj = integrate(_system(model, params), options, y0, ts, jnp.asarray(T1), tolerances=(rtol, rtol * 1e-2, None))
    return traj.ys, traj.status, traj.n_steps


def _agreement(ys, reference) -> float:
    """The worst difference over the samples, relative to each coordinate's range."""
    scale = np.max(np.abs(np.asarray(reference)), axis=0)
    assert np.all(scale > 0), "every coordinate must move, or the comparison would miss a term"
    return float(np.max(np.max(np.abs(np.asarray(ys) - np.asarray(reference)), axis=0) / scale))


# --- the phi-functions ---------------------------------------------------------------


def _phi_series(z: complex, k: int) -> complex:
    """`phi_k(z) = sum_j z^j / (j + k)!` summed in 60-digit arithmetic far past convergence
    (at |z| = 200 the terms reach 1e85 before they fall: float64 could not cancel them)."""
    mpmath = pytest.importorskip("mpmath")
    with mpmath.workdps(120):
        z = mpmath.mpc(z)
        term, total = mpmath.mpf(1) / math.factorial(k), mpmath.mpc(0)
        for j in range(1200):
            total += term
            term *= z / (j + k + 1)
        return complex(total)


@pytest.mark.parametrize("z", [0.0, 1e-9, -0.3 + 0.2j, 0.999j, -1.001, -4.0 + 30.0j, -0.05 + 200.0j, -40.0])
def test_phi_functions_against_series(z):
    got = [complex(v) for v in exponential.phi_functions(jnp.asarray(z, dtype=complex))]
    for k, v in enumerate(got):
        want = _phi_series(complex(z), k)
        assert abs(v - want) <= 1e-13 * max(abs(want), 1e-300), (z, k, v, want)


@pytest.mark.parametrize("norm", [0.1, 3.0, 50.0])
def test_phi_matrices_against_augmented_expm(norm):
    # phi_k(hA) for k = 1..3 is the top-right block row of e^[[hA, I, 0, 0], [0, 0, I, 0], ...]
    # (scipy's Pade expm), for a damped oscillator pair with coupling, at h ||A|| = norm.
    rng = np.random.default_rng(1)
    M = 6
    K = np.diag([1.0, 9.0, 40.0])
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [-K, -0.02 * np.diag([1.0, 3.0, 6.3])]])
    A += 0.05 * rng.normal(size=(M, M))
    h = norm / np.linalg.norm(A, 1)
    big = np.zeros((4 * M, 4 * M))
    big[:M, :M] = h * A
    for j in range(3):
        big[j * M:(j + 1) * M, (j + 1) * M:(j + 2) * M] = np.eye(M)
    E = scipy.linalg.expm(big)
    want = [E[:M, :M]] + [E[:M, (k) * M:(k + 1) * M] for k in range(1, 4)]
    got = exponential.phi_matrices(jnp.asarray(A), h)
    for k in range(4):
        err = np.max(np.abs(np.asarray(got[k]) - want[k])) / np.max(np.abs(want[k]))
        assert err < 1e-12, (norm, k, err)
        assert np.max(np.abs(np.asarray(got[k]).imag)) < 1e-12


# --- the solve -----------------------------------------------------------------------


def test_named_and_split():
    options = tj.SolverOptions.from_names("exponential")
    assert isinstance(options.solver, exponential.ExponentialRK) and options.solver_name == "exponential"
    # `simulate` hands it the split, as it does an IMEX solver; `Automatic` never picks it (measured).
    from twfbip_jax.integration import modal_split
    assert modal_split.wants_split(options.solver)
    assert not isinstance(tj.Automatic().choose(tj.Model(), 8, 1e-8), exponential.ExponentialRK)


@pytest.mark.parametrize("n", [1, 3])
def test_exact_on_the_clamped_rig(n):
    # The clamped rig is linear with a held input: ETDRK4 integrates it exactly but for
    # round-off, in a few steps, whatever the tolerance; its reference is the exact solution.
    model = tj.Model.from_names("clamped")
    params = tj.Params.paper(n)
    y0 = _start(model, n)
    ys, status, steps = _solve(model, params, y0, exponential.ExponentialRK(), RTOL)
    exact = solve_linear(_system(model, params), y0, jnp.linspace(0.0, T1, SAMPLES))
    assert int(status) == 0
    err = _agreement(ys, exact)
    assert err < 1e-9, err
    assert int(steps) < 10, int(steps)


@pytest.fixture(scope="module")
def robot_n2():
    model = tj.Model()
    y0 = _start(model, 2)
    params = tj.Params.paper(2)
    return (_solve(model, params, y0, exponential.ExponentialRK(), RTOL),
            _solve(model, params, y0, diffrax.Dopri8(), TIGHT))


# n = 1 on these rigs, and n = 3..8, are `benchmarks/solvers.py --exponential-check` (each
# case compiles two solves: the suite's time).
@pytest.mark.parametrize("rig,n", [("planar", 2)])
def test_agrees_with_tight_dopri8(rig, n):
    model = tj.Model.from_names(rig)
    params = tj.Params.paper(n)
    y0 = _start(model, n)
    ys, status, _ = _solve(model, params, y0, exponential.ExponentialRK(), RTOL)
    ref, status_ref, _ = _solve(model, params, y0, diffrax.Dopri8(), TIGHT)
    assert int(status) == 0 and int(status_ref) == 0
    err = _agreement(ys, ref)
    assert err < AGREE, err


def test_agrees_with_tight_dopri8_on_the_robot(robot_n2):
    (ys, status, _), (ref, status_ref, _) = robot_n2
    assert int(status) == 0 and int(status_ref) == 0
    err = _agreement(ys, ref)
    assert err < AGREE, err


def test_agrees_with_peer(robot_n2):
    pytest.importorskip("sympy")
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
    import sympy_peer

    n = 2
    y0 = np.asarray(tj.initial_state(n, {"theta1": 0.05, "theta2": 0.02, "X_dot": 0.1, "theta1_dot": 0.3}))
    peer = sympy_peer.peer_solve(sympy_peer.derive(n), sympy_peer.params_values(tj.Params.paper(n)), t1=T1,
                                 n_samples=SAMPLES, rtol=1e-11, atol=1e-15, piezo=PIEZO, y0=y0)
    assert peer.success, peer.message
    (ys, _, _), _ = robot_n2
    err = _agreement(ys, peer.y.T)
    assert err < AGREE, err


def test_gradient_against_finite_differences():
    # On fixed steps the solve is a smooth function of the parameters, so central
    # differences see its derivative, not the step-size controller's decisions. Forward
    # mode, and one compiled program for the derivative and the differences alike.
    model = tj.Model.from_names("clamped")
    n = 1
    y0 = _start(model, n)
    ts = jnp.linspace(0.0, T1, SAMPLES)
    options = tj.SolverOptions(solver=exponential.ExponentialRK(), step_ts=jnp.linspace(0.0, T1, 2 * (SAMPLES - 1) + 1),
                               tilt_limit=None, adjoint=diffrax.ForwardMode())

    def tip(log_gamma):
        params = tj.Params.paper(n)
        params = eqx.tree_at(lambda p: p.gamma, params, jnp.exp(log_gamma) * params.gamma)
        traj = integrate(_system(model, params), options, y0, ts, jnp.asarray(T1))
        return jnp.sum(traj.ys[:, 0] * jnp.linspace(1.0, 2.0, SAMPLES))

    derivative = jax.jit(lambda x: jax.jvp(tip, (x,), (jnp.ones_like(x),)))
    _, g = derivative(jnp.asarray(0.0))
    eps = 1e-4
    fd = (derivative(jnp.asarray(eps))[0] - derivative(jnp.asarray(-eps))[0]) / (2 * eps)
    assert abs(float(fd)) > 0
    assert abs(float(g) - float(fd)) < 1e-6 * abs(float(fd)), (float(g), float(fd))
