"""The LQR balancing controller holds the otherwise falling robot upright."""

import numpy as np

import twfbip_jax as tj
from conftest import TIGHT
from twfbip_jax.control.lqr import balancing_controller, lqr_gain


def test_lqr_gain_double_integrator():
    # x'' = u with Q = I, R = 1: K = [1, sqrt(3)] (classical closed form).
    K = lqr_gain([[0, 1], [0, 0]], [[0], [1]], np.eye(2), np.eye(1))
    np.testing.assert_allclose(K, [[1.0, np.sqrt(3.0)]], rtol=1e-10)


def test_balancing_controller_stabilises(paper2):
    controller = balancing_controller(paper2)
    A, B = tj.linearize(paper2, tj.Model())
    closed = np.asarray(A) - np.asarray(B)[:, 2:] @ np.asarray(controller.gain)
    eig = np.linalg.eigvals(closed)
    # All modes decay but the lateral position Y (a neutral integrator nothing can move).
    assert np.sum(eig.real > 1e-9) == 0 and np.sum(np.abs(eig) < 1e-9) == 1
    y0 = {"theta1": 0.05, "theta2": 0.03}
    s = tj.simulate(paper2, tj.Step(1.0), controller, t1=5.0, n_samples=11, y0=y0)
    assert not bool(s.fell)
    theta = np.asarray(s.q[:, 3:5])
    assert np.max(np.abs(theta[-1])) < 5e-3 and np.max(np.abs(theta)) <= 0.05
    # Open loop the same start falls within the horizon (static structure of the
    # conftest straight run, so no new compile).
    opened = tj.simulate(paper2, tj.Step(1.0), tj.PaperLaw(), t1=5.0, n_samples=101, y0=y0, options=TIGHT)
    assert bool(opened.fell)
