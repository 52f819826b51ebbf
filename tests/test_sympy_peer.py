"""The project against an independent implementation of the model (docs/model.md, `benchmarks/sympy_peer.py`).

The peer derives the equations of motion with SymPy from the model's energies and
virtual works, keeps the no-slip constraint with a Lagrange multiplier (KKT solve)
and integrates with scipy's DOP853; it shares no dynamics code with `twfbip_jax`.
Run on the turn's inputs (V_1 = 1 V, V_2 = 0.9 V, paper's motor law) from a moving,
tilted start (rolling forward and yawing: the constraint holds at t = 0), so that Y,
phi, the constraint force and the velocity terms all matter within the short horizon
(n = 1, 0.2 s). Both are integrated far tighter than they are compared.
"""

import os
import sys

import numpy as np
import pytest

sp = pytest.importorskip("sympy")
pytest.importorskip("mpmath")
pytest.importorskip("scipy")

import twfbip_jax as tj  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
import sympy_peer  # noqa: E402

T1, SAMPLES, PIEZO = 0.2, 11, (1.0, 0.9)
# (X, Y, phi, theta1, theta2, q11, q21) and their rates; the beams start undeformed, so
# the start does not depend on the modes' normalisation. Y_dot = 0 at phi = 0: no slip.
Y0 = np.array([0.0, 0.0, 0.0, 0.05, 0.02, 0.0, 0.0,
               0.1, 0.0, 0.5, 0.1, -0.2, 0.0, 0.0])


def test_peer_agrees_with_project_on_the_turn():
    n = 1
    params = tj.Params.paper(n)
    derivation = sympy_peer.derive(n)
    peer = sympy_peer.peer_solve(derivation, sympy_peer.params_values(params), t1=T1, n_samples=SAMPLES,
                                 rtol=1e-11, atol=1e-15, piezo=PIEZO, y0=Y0)
    assert peer.success, peer.message
    sim = tj.simulate(params, tj.Step(np.array(PIEZO)), tj.PaperLaw(), t1=T1, n_samples=SAMPLES,
                      y0=Y0, options=tj.SolverOptions(rtol=1e-11, atol=1e-15))
    project = np.concatenate([np.asarray(sim.q), np.asarray(sim.q_dot)], axis=1)
    names = list(tj.coordinate_names(n))
    names += [name + "_dot" for name in names]
    _, worst_path, lines = sympy_peer.agreement(peer.y.T, project, names)
    report = "\n".join(lines)
    # Every coordinate must move, or the comparison would miss a term.
    assert np.all(np.max(np.abs(project), axis=0) > 1e6 * sympy_peer.ROUND_OFF), report
    print(report)
    assert worst_path < 1e-7, report
