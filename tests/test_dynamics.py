"""Conservation, constraint, symmetry and rig consistency of the simulated robot."""

import math

import numpy as np
import pytest

import twfbip_jax as tj


def _conservative(n):
    """Undamped, unforced, motors off (no torque, so no back-EMF braking either)."""
    return tj.Params.paper(n).replace(zeta=np.zeros((2, n)), K_t=0.0)


@pytest.mark.parametrize("n", [2, 4])
def test_energy_conserved_undamped_unforced(n):
    p = _conservative(n)
    y0 = {"theta1": 0.05, "theta2": -0.03, "q1_1": 2e-3, "q2_2": -1e-4, "phi_dot": 0.5, "X_dot": 0.1,
          "theta1_dot": 0.2}
    # No tilt limit: the beams fall through the full nonlinear range and must still conserve energy.
    s = tj.simulate(p, None, tj.NoMotor(), t1=2.0, n_samples=81, y0=y0,
                    options=tj.SolverOptions(rtol=1e-11, atol=1e-13, tilt_limit=None))
    E = np.asarray(s.energy)
    assert np.all(np.isfinite(E))
    assert np.ptp(np.asarray(s.q[:, 3])) > 0.5, "the test should exercise large tilts"
    rel = np.max(np.abs(E - E[0])) / abs(E[0])
    assert rel < 1e-7, rel
    # The no-slip constraint holds all along, even with yaw and falling.
    assert np.max(np.abs(np.asarray(s.constraint))) < 1e-9
    assert np.ptp(np.asarray(s.q[:, 2])) > 0.1  # heading changes


def test_damping_dissipates():
    p = tj.Params.paper(2).replace(K_t=0.0, g=0.0)
    s = tj.simulate(p, None, tj.NoMotor(), t1=1.0, n_samples=21, y0={"q1_1": 2e-3},
                    options=tj.SolverOptions(rtol=1e-10, atol=1e-12))
    E = np.asarray(s.energy)
    assert np.all(np.diff(E) <= 1e-15) and E[-1] < E[0] * 0.9


def test_constraint_along_scenarios(straight_run, turn_run):
    for s in (straight_run, turn_run):
        assert np.max(np.abs(np.asarray(s.constraint))) < 1e-9


def test_equal_inputs_keep_symmetry(straight_run):
    s = straight_run
    assert not bool(s.fell)
    assert np.max(np.abs(np.asarray(s.coordinate("phi")))) < 1e-10
    assert np.max(np.abs(np.asarray(s.coordinate("Y")))) < 1e-10
    np.testing.assert_allclose(s.q[:, 3], s.q[:, 4], rtol=0, atol=1e-14)
    # Something happened: the beams bend by micrometres and the base tilts.
    assert np.max(np.abs(np.asarray(s.tip_deflection))) > 1e-5
    assert np.max(np.asarray(s.q[:, 3])) > 1e-3


def test_turn_direction(turn_run):
    """V1 > V2: beam 1 (right side) bends forward more; its base first tilts back in
    reaction, then gravity tips it forward faster. The right side's wheels recoil harder
    and the robot yaws clockwise seen from above (phi < 0, toward beam 1's side)."""
    s = turn_run
    th1, th2, phi = (np.asarray(s.coordinate(c)) for c in ("theta1", "theta2", "phi"))
    assert np.all(th1[50:] > th2[50:])  # t >= 1 s
    assert phi[-1] < -1e-6
    assert np.all(phi[1:] < 0)


def test_planar_equals_robot_with_equal_inputs(paper2, straight_run):
    planar = tj.simulate(paper2, tj.Step(1.0), tj.PaperLaw(), model=tj.Model(rig=tj.Planar()), t1=2.0,
                         n_samples=101, options=tj.SolverOptions(rtol=1e-10, atol=1e-12))
    robot = straight_run
    for field in ("q", "tip_deflection"):
        a, b = np.asarray(getattr(planar, field)), np.asarray(getattr(robot, field))
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6 * np.max(np.abs(b)))
    np.testing.assert_allclose(planar.coordinate("X"), robot.coordinate("X"), rtol=1e-6, atol=1e-12)


def test_clamped_rig_locks_base(paper2):
    s = tj.simulate(paper2, tj.Step([1.0, 0.5]), None, model=tj.Model(rig=tj.Clamped()), t1=0.5, n_samples=11)
    q = np.asarray(s.q)
    assert np.all(q[:, :5] == 0)
    # Static gain check: the two beams respond in proportion to their voltages.
    np.testing.assert_allclose(s.tip_deflection[:, 1], 0.5 * s.tip_deflection[:, 0], rtol=1e-9, atol=1e-15)


def test_fall_event_is_reported(paper2):
    s = tj.simulate(paper2, None, tj.NoMotor(), t1=3.0, n_samples=31, y0={"theta1": 0.2, "theta2": 0.2},
                    options=tj.SolverOptions(tilt_limit=0.6))
    assert bool(s.fell)
    t_fall = float(s.t_fall)
    assert 0 < t_fall < 3.0
    valid = np.asarray(s.valid)
    assert valid[0] and not valid[-1]
    np.testing.assert_array_equal(valid, np.asarray(s.t) < t_fall)
    assert np.all(np.isnan(np.asarray(s.q)[~valid]))
    assert np.max(np.abs(np.asarray(s.q)[valid, 3])) < 0.6


def test_solver_failure_raises(paper2):
    with pytest.raises(tj.SimulationError, match="max_steps"):
        tj.simulate(paper2, tj.Step(1.0), tj.PaperLaw(), t1=2.0, n_samples=11, options=tj.SolverOptions(max_steps=16))


def test_inconsistent_initial_state_rejected(paper2):
    with pytest.raises(ValueError, match="no-slip"):
        tj.simulate(paper2, y0={"Y_dot": 0.1}, t1=0.1, n_samples=3)
    with pytest.raises(ValueError, match="clamped"):
        tj.simulate(paper2, model=tj.Model(rig=tj.Clamped()), y0={"theta1": 0.1}, t1=0.1, n_samples=3)
    with pytest.raises(ValueError, match="unknown initial coordinate"):
        tj.initial_state(2, {"theta3": 0.1})


def test_linearisation_matches_modes(paper2):
    """The unstable eigenvalue of A equals the growth rate from the modal pencil."""
    A, B = tj.linearize(paper2.replace(zeta=np.zeros((2, 2)), K_t=0.0))
    eig = np.linalg.eigvals(np.asarray(A))
    growth = tj.natural_frequencies(paper2, tj.Model())["growth_rate_per_s"]
    np.testing.assert_allclose(np.sort(eig.real)[-2:], np.sort(growth), rtol=1e-8)
    # Piezo inputs enter only the modal accelerations.
    assert B.shape == (A.shape[0], 4)
    A_c, _ = tj.linearize(paper2.replace(zeta=np.zeros((2, 2))), tj.Model(rig=tj.Clamped()))
    f = np.sort(np.abs(np.linalg.eigvals(np.asarray(A_c)).imag))[::2] / (2 * math.pi)
    np.testing.assert_allclose(f, tj.natural_frequencies(paper2, tj.Model(rig=tj.Clamped()))["freq_hz"], rtol=1e-9)


def test_fields_asked_for_equal_the_full_run_and_the_rest_is_absent(paper2, straight_run):
    """A run asked for some outputs computes them as a full run does; the others are None,
    and a column that needs one of them is refused by name.

    The two are different XLA programs, so their fusions may round differently: under XLA:CPU's
    fusion emitters they agreed to the bit, under the elemental ones (tests/conftest.py) to
    2.5e-10 of a column's largest value (the tip acceleration; the robot falls, which grows the
    last bits over 2 s). A field computed any other way differs by orders of magnitude more."""
    from conftest import TIGHT

    names = ("w1_tip", "acc2_tip", "i1")
    fields = tj.fields_for(names)
    assert fields == ("tip_deflection", "tip_specific_force", "motor_current")
    part = tj.simulate(paper2, tj.Step(1.0), tj.PaperLaw(), t1=2.0, n_samples=101, options=TIGHT,
                       fields=("motor_current", "tip_specific_force", "tip_deflection"))
    def agree(a, b):  # column by column, each to its own scale; Y and phi are zero to rounding (< 1e-18)
        a, b = np.asarray(a), np.asarray(b)
        for j in range(b.shape[1]):
            np.testing.assert_allclose(a[:, j], b[:, j], rtol=0, atol=1e-9 * np.max(np.abs(b[:, j])) + 1e-15,
                                       err_msg=f"column {j}")

    agree(tj.output_columns(part, names), tj.output_columns(straight_run, names))
    agree(part.q, straight_run.q)
    assert part.energy is None and part.lateral_force is None and part.strain is None
    with pytest.raises(ValueError, match="Fs need the Simulation field.*lateral_force"):
        tj.output_columns(part, ("w1_tip", "Fs"))
    with pytest.raises(ValueError, match="unknown Simulation field.*'tip'"):
        tj.simulate(paper2, t1=0.1, fields=("tip",))
