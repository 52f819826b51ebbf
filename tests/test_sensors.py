"""The rig's sensors (`twfbip_jax.physics.sensors`, docs/model.md Sensors) against independent references.

Accelerometers against central differences of the tip deflection and the resting
specific force; strain against the curvature of the mode shapes; encoders against the
integrated wheel rate; gyros against the rates. Two compiled solves: a clamped run
(gravity off and on share it) and a robot run that drives and turns.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import cumulative_simpson

import twfbip_jax as tj
from sysid.problem.experiment import Experiment
from sysid.data.logs import LogError, load_log, write_log
from twfbip_jax.structure.coordinates import SIDES
from twfbip_jax.physics.sensors import tip_specific_force

SENSORS = ("phi_dot", "theta1_dot", "theta2_dot", "enc1", "enc2", "strain1", "strain2", "acc1_tip", "acc2_tip")
# Dense output of Dopri8 at this tolerance is smooth enough for second differences.
FINE = tj.SolverOptions(rtol=1e-11, atol=1e-15)
H = 1e-4  # sample spacing of the finely sampled runs [s]


@pytest.fixture(scope="module")
def clamped_runs():
    """The clamped rig under a 2-60 Hz chirp, gravity off and on (gravity does not move it)."""
    model = tj.Model(rig=tj.Clamped())
    p = tj.Params.paper(2)
    chirp = tj.LinearChirp(jnp.array([1.0, -0.7]), 2.0, 60.0, 1.0)
    runs = {}
    for g in (0.0, 9.81):
        runs[g] = tj.simulate(p.replace(g=g), chirp, tj.NoMotor(), model=model, options=FINE, t1=0.2,
                              n_samples=2001)
    return p, model, runs


@pytest.fixture(scope="module")
def robot_run():
    """The robot driven by unequal constant motor voltages: it rolls, turns and tilts."""
    p = tj.Params.paper(1)
    N = 2 * 1 + 5
    motor = tj.LinearFeedback(np.zeros((2, 2 * N)), offset=[1.5, 0.5])
    sim = tj.simulate(p, tj.Step([1.0, 0.5]), motor, options=FINE, t1=0.4, n_samples=4001,
                      y0={"theta1": 0.02, "theta2": 0.02, "phi": 0.3})
    return p, sim


def test_sensors_are_measured_outputs_with_units():
    table = tj.output_table(2)
    units = {"phi_dot": "rad/s", "theta1_dot": "rad/s", "enc1": "rad", "strain1": "-", "acc2_tip": "m/s^2"}
    for name in SENSORS:
        assert table[name].role == "output" and name in tj.MEASURED_OUTPUTS
    for name, unit in units.items():
        assert table[name].unit == unit
    # The other rates stay derived, each column once.
    assert table["X_dot"].role == "derived" and table["q1_1_dot"].role == "derived"
    assert len(table) == len(set(table))


def test_accelerometer_is_second_derivative_of_tip_deflection(clamped_runs):
    """Gravity off: the tip moves along the bending direction only, so the reading is w_tip''."""
    _, _, runs = clamped_runs
    sim = runs[0.0]
    w = np.asarray(sim.tip_deflection)
    acc = np.asarray(sim.tip_specific_force)
    fd = (w[2:] - 2 * w[1:-1] + w[:-2]) / H**2
    scale = np.max(np.abs(acc), axis=0)
    err = np.max(np.abs(acc[1:-1] - fd), axis=0) / scale
    print(f"accelerometer vs central differences of w_tip: max error / max |acc| = {err}")
    assert np.all(err < 5e-5), err
    assert np.all(scale > 0.05)  # a real signal, not two zeros agreeing


def test_accelerometer_sees_gravity_through_the_tip_slope(clamped_runs):
    """Gravity on: the sensitive axis turns by w'(L), so the reading gains -g w'(L)/sqrt(1 + w'^2)."""
    p, model, runs = clamped_runs
    sim = runs[9.81]
    np.testing.assert_allclose(sim.q, runs[0.0].q, rtol=0, atol=1e-18)
    _, dW_L, _ = model.basis.shapes(p, 2, p.L)
    n = 2
    slope = np.stack([np.asarray(sim.q)[:, 5 + j * n: 5 + (j + 1) * n] @ np.asarray(dW_L) for j in range(2)], axis=1)
    expected = (np.asarray(runs[0.0].tip_specific_force) * np.sqrt(1 + slope**2) - 9.81 * slope) / np.sqrt(1 + slope**2)
    err = np.max(np.abs(np.asarray(sim.tip_specific_force) - expected))
    print(f"accelerometer gravity term: max error {err:.3g} m/s^2, max |g w'(L)| {np.max(np.abs(9.81 * slope)):.3g} m/s^2")
    assert err < 1e-12


def test_accelerometer_at_rest_reads_gravity_component():
    """Held still, tilted by theta and undeformed: the reading is -g sin(theta) (axis forward-down)."""
    p = tj.Params.paper(2)
    I = tj.modal_integrals(p, tj.UniformBasis())
    q = np.zeros(9)
    q[[0, 1, 2, 3, 4]] = [0.3, -0.2, 0.7, 0.25, -0.1]
    zero = jnp.zeros(9)
    reading = np.asarray(tip_specific_force(jnp.asarray(q), zero, zero, p, I))
    expected = -9.81 * np.sin(q[3:5])
    print(f"resting accelerometer: {reading} vs -g sin(theta) {expected}")
    np.testing.assert_allclose(reading, expected, rtol=1e-14)


def test_strain_is_curvature_of_the_mode_shapes(clamped_runs):
    """Against second differences in x of the deflection w(x) = W(x) q at the gauge."""
    p, model, runs = clamped_runs
    sim = runs[0.0]
    x, h = float(p.x_gauge), 1e-4
    W = [np.asarray(model.basis.shapes(p, 2, jnp.asarray(xi))[0]) for xi in (x - h, x, x + h)]
    curvature_W = (W[2] - 2 * W[1] + W[0]) / h**2
    q = np.asarray(sim.q)
    expected = np.stack([0.5 * float(p.t_b) * q[:, 5 + 2 * j: 7 + 2 * j] @ curvature_W for j in range(2)], axis=1)
    strain = np.asarray(sim.strain)
    err = np.max(np.abs(strain - expected)) / np.max(np.abs(strain))
    print(f"strain vs (t_b/2) w'' by differences in x: max error / max |strain| = {err:.3g}")
    assert err < 1e-5
    # Bending forward (tip deflection and root curvature of one sign) stretches the rear face.
    first = np.argmax(np.abs(np.asarray(sim.tip_deflection)[:, 0]) > 1e-6)
    assert np.sign(strain[first, 0]) == np.sign(np.asarray(sim.tip_deflection)[first, 0])
    np.testing.assert_array_equal(sim.output("strain2"), sim.strain[:, 1])


def test_encoder_is_integrated_wheel_rate(robot_run):
    p, sim = robot_run
    q, qd = np.asarray(sim.q), np.asarray(sim.q_dot)
    t = np.asarray(sim.t)
    assert np.abs(q[-1, 2] - q[0, 2]) > 1e-3 and np.abs(q[-1, 0]) > 1e-3, "the run must roll and turn"
    forward = qd[:, 0] * np.cos(q[:, 2]) + qd[:, 1] * np.sin(q[:, 2])
    for j in range(2):
        rate = (forward + 2 * SIDES[j] * float(p.a) * qd[:, 2]) / float(p.r_w) - qd[:, 3 + j]
        integrated = cumulative_simpson(rate, x=t, initial=0.0)
        enc = np.asarray(sim.output(f"enc{j + 1}"))
        err = np.max(np.abs(enc - integrated)) / np.max(np.abs(enc))
        print(f"enc{j + 1} vs Simpson integral of alpha_dot - theta_dot: max error / max |enc| = {err:.3g}")
        assert err < 1e-7
    assert enc[0] == 0.0


def test_gyros_are_the_rate_columns(robot_run):
    _, sim = robot_run
    for name, k in (("phi_dot", 2), ("theta1_dot", 3), ("theta2_dot", 4)):
        gyro = np.asarray(sim.output(name))
        np.testing.assert_array_equal(gyro, np.asarray(sim.q_dot)[:, k])
        angle = np.asarray(sim.q)[:, k]
        fd = (angle[2:] - angle[:-2]) / (2 * H)
        err = np.max(np.abs(gyro[1:-1] - fd)) / np.max(np.abs(gyro))
        assert err < 1e-5, (name, err)


def test_logs_hold_sensor_columns_and_rigs_refuse_meaningless_ones(tmp_path):
    t = np.linspace(0, 0.1, 11)
    path = tmp_path / "sensors.csv"
    write_log(path, t, {name: np.zeros_like(t) + 1e-3 for name in SENSORS}, piezo=np.zeros((11, 2)))
    log = load_log(path)
    assert set(log.output_names) == set(SENSORS)
    Experiment(log, model=tj.Model())  # the robot measures all of them
    wheels = tmp_path / "wheels.csv"
    write_log(wheels, t, {"strain1": np.zeros_like(t), "enc1": np.zeros_like(t)}, piezo=np.zeros((11, 2)))
    with pytest.raises(LogError, match="enc1.*always zero on the 'clamped' rig"):
        Experiment(load_log(wheels), model=tj.Model(rig=tj.Clamped()))
    bad = tmp_path / "microstrain.csv"
    write_log(bad, t, {"strain1": np.full_like(t, 150.0)}, piezo=np.zeros((11, 2)))
    with pytest.raises(LogError, match="strain1.*physical range"):
        load_log(bad)


@pytest.mark.parametrize("x_gauge, words", [(0.01, "bare beam"), (0.3, "bare beam"), (-1.0, "> 0")])
def test_gauge_position_is_checked(x_gauge, words):
    with pytest.raises(tj.ParameterError, match=f"x_gauge.*{words}"):
        tj.Params.paper(2).replace(x_gauge=x_gauge)
    assert bool(tj.Params.paper(2).admissible())
