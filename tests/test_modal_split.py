"""The beams' modal stiffness taken implicitly (`modal_split`) and the automatic choice (`solver_choice`).

The split solve (KenCarp5 on `f = (f - A y) + A y`) is compared with the explicit
default (Dopri8) on every rig at n = 2, from a tilted, moving start under piezo steps
and the paper's motor law, and on the robot with the independent SymPy + scipy peer
(`benchmarks/sympy_peer.py`), over a short horizon. Each case is one compiled function
that runs both solves on the states alone (no outputs), to keep the compiles few. The
comparison at n = 1..8 is `benchmarks/solvers.py --split-check` (one case at n = 8
costs minutes of compiling: too slow for the suite).
"""

import os
import sys

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import twfbip_jax as tj
from twfbip_jax.eom.dynamics import System, vector_field
from twfbip_jax.integration import modal_split, solver_choice
from twfbip_jax.integration.simulate import integrate
from twfbip_jax.structure.state import reduce_state

T1, SAMPLES = 0.02, 5
RTOL, ATOL = 1e-10, 1e-12
# The split's error at these tolerances, relative to each coordinate's range: KenCarp5
# is less accurate than Dopri8 at the same tolerance (BENCHMARKS.md, "Solver choice").
AGREE = 1e-4  # measured: 1.9e-5 (clamped, n = 2)
PIEZO = (1.0, 0.9)  # the turn: both sides differ, so Y and phi move


def _start(model, n):
    """A tilted, moving start that keeps the wheels' no-slip constraint (phi = 0, Y_dot = 0)."""
    values = {"theta1": 0.05, "theta2": 0.02, "X_dot": 0.1, "theta1_dot": 0.3}
    if model.rig.name == "clamped":
        values = {}
    elif model.rig.name == "planar":
        values = {"theta1": 0.05, "X_dot": 0.1, "theta1_dot": 0.3}
    return reduce_state(model.rig, n, tj.initial_state(n, values, model=model))


@eqx.filter_jit
def _both(model, params, y0):
    motor = None if model.rig.name == "clamped" else tj.PaperLaw()
    system = System.build(model, params, tj.Step(jnp.array(PIEZO)), motor)
    ts = jnp.linspace(0.0, T1, SAMPLES)
    out = []
    for solver in (diffrax.Dopri8(), modal_split.split_solver()):
        options = tj.SolverOptions(solver=solver, rtol=RTOL, atol=ATOL, tilt_limit=None)
        traj = integrate(system, options, y0, ts, jnp.asarray(T1))
        out.append((traj.ys, traj.status, traj.n_steps))
    return out


def _agreement(ys, reference) -> float:
    """The worst difference over the samples, relative to each coordinate's range."""
    scale = np.max(np.abs(np.asarray(reference)), axis=0)
    assert np.all(scale > 0), "every coordinate must move, or the comparison would miss a term"
    return float(np.max(np.max(np.abs(np.asarray(ys) - np.asarray(reference)), axis=0) / scale))


@pytest.fixture(scope="module")
def robot_n2():
    model = tj.Model()
    return _both(model, tj.Params.paper(2), _start(model, 2))


@pytest.mark.parametrize("rig", ["planar", "clamped"])
def test_split_agrees_with_explicit(rig):
    n = 2
    model = tj.Model.from_names(rig)
    (ys_e, st_e, _), (ys_s, st_s, _) = _both(model, tj.Params.paper(n), _start(model, n))
    assert int(st_e) == 0 and int(st_s) == 0
    assert _agreement(ys_s, ys_e) < AGREE


def test_split_agrees_with_explicit_on_the_robot(robot_n2):
    (ys_e, st_e, _), (ys_s, st_s, _) = robot_n2
    assert int(st_e) == 0 and int(st_s) == 0
    assert _agreement(ys_s, ys_e) < AGREE


def test_remainder_is_not_stiff():
    # The split leaves the explicit part with the bases' slow dynamics and the
    # constraint's Baumgarte rate only: its fastest eigenvalue at rest is two orders
    # below the field's (the highest beam mode).
    n = 3
    system = System.build(tj.Model(), tj.Params.paper(n), tj.Step(1.0), tj.PaperLaw())
    y = jnp.asarray(_start(tj.Model(), n))
    J, A = jax.jit(lambda y: (jax.jacfwd(lambda z: vector_field(0.0, z, system))(y), modal_split.stiff_part(system)))(y)
    full = np.max(np.abs(np.linalg.eigvals(np.asarray(J))))
    rest = np.max(np.abs(np.linalg.eigvals(np.asarray(J - A))))
    omega = solver_choice.highest_frequency(tj.Model(), n)
    assert abs(full - omega) < 1e-2 * omega
    assert rest < 1e-1 * omega, (full, rest)


def test_automatic_choice():
    auto = tj.Automatic()
    robot = tj.Model()
    # Measured: Dopri8 is the cheaper at equal accuracy through n = 8 (BENCHMARKS.md).
    assert isinstance(auto.choose(robot, 2, 1e-8), diffrax.Dopri8)
    assert isinstance(auto.choose(robot, 8, 1e-8), diffrax.Dopri8)
    # The rule itself: above the crossover (a loose tolerance lowers it) the split.
    split = auto.choose(robot, 8, 1e-3)
    assert isinstance(split, diffrax.KenCarp5) and isinstance(split.root_finder, modal_split.AffineChord)
    assert solver_choice.crossover_frequency(1e-10) > solver_choice.crossover_frequency(1e-8)
    # The choice is made while the solve is traced, where no value is concrete.
    picked = []
    jax.eval_shape(lambda x: picked.append(auto.choose(tj.Model.from_names("clamped"), 7, 1e-8)) or x, 0.0)
    assert isinstance(picked[0], diffrax.Dopri8)
    assert tj.SolverOptions(solver=split).solver_name == "split"
    assert tj.SolverOptions.from_names("auto").solver_name == "auto"
    # KenCarp4 by name is the split at order 4, with the same affine stage solve.
    kencarp4 = tj.SolverOptions.from_names("kencarp4")
    assert isinstance(kencarp4.solver, diffrax.KenCarp4) and isinstance(kencarp4.solver.root_finder, modal_split.AffineChord)
    assert kencarp4.solver_name == "kencarp4"


def test_split_agrees_with_peer(robot_n2):
    pytest.importorskip("sympy")
    pytest.importorskip("scipy")
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
    import sympy_peer

    n = 2
    y0 = np.asarray(tj.initial_state(n, {"theta1": 0.05, "theta2": 0.02, "X_dot": 0.1, "theta1_dot": 0.3}))
    peer = sympy_peer.peer_solve(sympy_peer.derive(n), sympy_peer.params_values(tj.Params.paper(n)), t1=T1,
                                 n_samples=SAMPLES, rtol=1e-11, atol=1e-15, piezo=(1.0, 0.9), y0=y0)
    assert peer.success, peer.message
    _, (ys_s, _, _) = robot_n2
    assert _agreement(ys_s, peer.y.T) < AGREE
