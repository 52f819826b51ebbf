"""Speed and yaw-rate tracking, active beam damping by the patches, controllability (n = 1, short runs)."""

import numpy as np
import pytest

import twfbip_jax as tj
from twfbip_jax.control.lqr import closed_loop_matrix, designed_states, linear_model, lqr_controller
from twfbip_jax.control.controllability import controllability_report
from twfbip_jax.inputs.policies import INPUTS, LinearFeedback
from twfbip_jax.inputs.scenarios import SCENARIOS, DriveCommand

OPTIONS = tj.SolverOptions(rtol=1e-7, atol=1e-9)


@pytest.fixture(scope="module")
def linear1(paper1):
    return linear_model(paper1, INPUTS)


def _first_beam_rate(eig):
    """Decay rate [1/s] of the slowest-decaying oscillatory eigenvalue above 5 Hz (the first beam mode)."""
    beam = eig[np.abs(eig.imag) > 2 * np.pi * 5]
    return float(np.min(-beam.real))


@pytest.mark.parametrize("with_piezo", [False, True])
def test_lqr_closed_loop_eigenvalues(paper1, linear1, with_piezo):
    eig = np.linalg.eigvals(closed_loop_matrix(*linear1, lqr_controller(paper1, with_piezo=with_piezo, linear=linear1)))
    # All in the left half plane but the lateral position Y (a neutral integrator).
    assert np.sum(np.abs(eig) < 1e-9) == 1 and np.all(eig.real[np.abs(eig) >= 1e-9] < -1e-3)


def test_controllability(linear1):
    A, B = linear1
    report = controllability_report(A, B, 1, designed_states(1))
    # Without Y every state is reachable from the wheels; the patches alone move neither the
    # travel nor the heading (they only bend the beams and, through them, tilt the bases).
    assert report["rank"]["wheels"] == report["rank"]["all"] == report["n_states"] - 1  # the -40 1/s constraint drift mode
    assert report["rank"]["patches"] < report["rank"]["wheels"]
    beam = [m for m in report["modes"] if m["freq_hz"] > 5]
    assert beam and all(m["gain"]["V1"] > 0 and m["gain"]["Va1"] > 0 for m in beam)


def test_balancing_from_a_tenth_of_a_radian(paper1, linear1):
    policy = lqr_controller(paper1, linear=linear1)  # motors saturate at 12 V
    s = tj.simulate(paper1, None, policy, t1=10.0, n_samples=21, y0={"theta1": 0.1, "theta2": 0.1}, options=OPTIONS)
    assert not bool(s.fell)
    assert np.max(np.abs(np.asarray(s.motor_voltage))) <= 12.0 + 1e-9
    assert np.max(np.abs(np.asarray(s.q[-1, 3:5]))) < 1e-3  # settled


def test_drive_reaches_speed_and_heading(paper1):
    command = DriveCommand(speed=0.3, yaw_rate=0.5, turn_at=3.0)
    t1 = 7.0
    policy = SCENARIOS["drive"].motor(paper1, t1, command)
    s = tj.simulate(paper1, None, policy, t1=t1, n_samples=71, options=OPTIONS)
    assert not bool(s.fell)
    forward = np.cos(s.q[:, 2]) * s.q_dot[:, 0] + np.sin(s.q[:, 2]) * s.q_dot[:, 1]
    t = np.asarray(s.t)
    before_turn = (t > 2.5) & (t <= 3.0)
    assert np.all(np.abs(forward[before_turn] / command.speed - 1) < 0.05)
    assert abs(float(s.q[-1, 2]) / command.heading(t1) - 1) < 0.05
    assert np.all(np.abs(forward[t > 6.0] / command.speed - 1) < 0.05)  # the speed holds through the turn


def _tip_decay_rate(s, t_a=0.2, t_b=1.8, width=0.4):
    """Decay rate [1/s] of the RMS tip deflection of beam 1 between two windows."""
    t, w = np.asarray(s.t), np.asarray(s.tip_deflection[:, 0])
    rms = lambda t0: np.sqrt(np.mean(w[(t >= t0) & (t < t0 + width)] ** 2))
    return np.log(rms(t_a) / rms(t_b)) / (t_b - t_a)


def test_piezo_loop_damps_the_first_beam_mode(paper1, linear1):
    with_piezo = lqr_controller(paper1, with_piezo=True, linear=linear1)
    motors = lqr_controller(paper1, linear=linear1)
    # The motor-only law as a four-input law with zero piezo rows: the same structure, one compile.
    without = LinearFeedback(np.vstack([np.zeros((2, motors.gain.shape[1])), motors.gain]), inputs=INPUTS,
                             limits=with_piezo.limits)
    rates = {}
    for name, policy in (("off", without), ("on", with_piezo)):
        eig_rate = _first_beam_rate(np.linalg.eigvals(closed_loop_matrix(*linear1, policy)))
        s = tj.simulate(paper1, None, policy, t1=2.2, n_samples=441, y0={"q1_1": 1e-5}, options=OPTIONS)
        rates[name] = (eig_rate, _tip_decay_rate(s))
    assert rates["on"][0] >= 3 * rates["off"][0]
    assert rates["on"][1] >= 3 * rates["off"][1]
    # The simulated decay agrees with the eigenvalues (the tip transient is the first mode's).
    np.testing.assert_allclose(rates["off"][1], rates["off"][0], rtol=0.3)
