"""The check of the fit's initial state against the log's first samples (no simulation).

A balancing log starts tilted; fitted from rest it once "converged" to a meaningless
minimum. `twfbip fit` now refuses it before anything compiles (exit 2, one line naming
the log, the column, the logged start and the option that fixes it); a stated (`--y0`)
or estimated (`y0.NAME`) start is not second-guessed, and a log that starts at rest passes.
"""

from __future__ import annotations

import numpy as np
import pytest

import twfbip_jax as tj
from sysid.problem.experiment import Experiment
from sysid.data.logs import load_log, write_log
from sysid.problem.start_state import TOLERANCE_SIGMAS, logged_start, start_mismatches
from twfbip_cli.main import main as twfbip

T = np.arange(401) / 200.0
SIGMA = 2e-4


def balancing_log(path, theta1_start=0.03, seed=0):
    """A tilt that starts at `theta1_start` and decays, with noise, as a balancing log does."""
    rng = np.random.default_rng(seed)
    theta1 = theta1_start * np.exp(-3 * T) * np.cos(4 * T) + SIGMA * rng.normal(size=T.size)
    theta2 = 0.5 * theta1_start * np.exp(-3 * T) + SIGMA * rng.normal(size=T.size)
    X = 0.01 * T ** 2 + SIGMA * rng.normal(size=T.size)
    write_log(path, T, {"X": X, "theta1": theta1, "theta2": theta2}, piezo=np.zeros((T.size, 2)),
              motor=np.zeros((T.size, 2)))
    return str(path)


def experiment(path, **kw):
    return Experiment(load_log(path, ("X", "theta1", "theta2")), model=tj.Model(), n_modes=1, **kw)


def test_logged_start_is_the_quadratic_through_the_noise():
    rng = np.random.default_rng(1)
    y = 0.03 + 0.2 * T - 0.5 * T ** 2 + 1e-4 * rng.normal(size=T.size)
    assert logged_start(T, y) == pytest.approx(0.03, abs=3e-4)
    y[:2] = np.nan  # lost samples are skipped, not read as zero
    assert np.isfinite(logged_start(T, y))


def test_a_tilted_start_fitted_from_rest_is_named(tmp_path):
    path = balancing_log(tmp_path / "bal.csv")
    found = start_mismatches(experiment(path))
    assert [m.name for m in found] == ["theta1", "theta2"]
    assert found[0].logged == pytest.approx(0.03, abs=1e-3) and found[0].initial == 0.0
    assert abs(found[0].logged) > TOLERANCE_SIGMAS * found[0].sigma


def test_a_stated_or_freed_start_is_not_checked(tmp_path):
    path = balancing_log(tmp_path / "bal.csv")
    assert start_mismatches(experiment(path, y0={"theta1": 0.03, "theta2": 0.015})) == []
    exp = experiment(path, y0={"theta2": 0.015})
    freed = np.zeros(exp.initial_state().shape, bool)
    freed[tj.structure.coordinates.state_names(1).index("theta1")] = True
    assert start_mismatches(exp, freed) == []


def test_the_start_is_read_through_the_sensor_chain(tmp_path):
    """A level robot whose inclinometer reads 0.03 rad of mounting offset: a free offset
    makes the first sample uninformative (not checked), a fixed one is subtracted, and a
    fixed one that does not explain the log gives the state the log indicates through it."""
    path = balancing_log(tmp_path / "bal.csv")
    assert [m.name for m in start_mismatches(experiment(path), None, {"offset.theta1"})] == ["theta2"]
    assert [m.name for m in start_mismatches(experiment(path), None, {"offset.theta1", "offset.theta2"})] == []
    # A free gain scales a zero start to zero: the column is still checked.
    assert [m.name for m in start_mismatches(experiment(path), None, {"gain.theta1"})] == ["theta1", "theta2"]
    fixed = experiment(path, measurement={"offset.theta1": 0.03, "offset.theta2": 0.015})
    assert start_mismatches(fixed) == []
    wrong = start_mismatches(experiment(path, measurement={"gain.theta1": 2.0, "offset.theta1": -0.01,
                                                           "offset.theta2": 0.015}))
    assert [m.name for m in wrong] == ["theta1"]
    assert wrong[0].logged_state == pytest.approx((0.03 + 0.01) / 2.0, abs=1e-3)
    assert "fixed sensor terms (gain 2, offset -0.01) log as -0.01" in wrong[0].message()


def test_a_log_that_starts_at_rest_passes(tmp_path):
    path = balancing_log(tmp_path / "rest.csv", theta1_start=0.0)
    assert start_mismatches(experiment(path)) == []


def test_fit_refuses_the_tilted_log_from_rest_before_compiling(tmp_path, capsys):
    path = balancing_log(tmp_path / "bal.csv")
    out = tmp_path / "fit.json"
    rc = twfbip(["fit", path, "--rig", "robot", "--modes", "1", "--free", "K_t", "--outputs", "X,theta1,theta2",
                 "--quiet", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "bal.csv" in lines[0] and "starts at theta1 = 0.0299" in lines[0], err
    assert "--y0 theta1=" in lines[0] and "y0.theta1" in lines[0] and "theta2" in lines[0], err
    assert "offset.theta1" in lines[0], err
    assert not out.exists()


def test_a_freed_start_is_estimated_from_a_tilted_log(tmp_path, capsys):
    """What the refusal suggests: `--free ...,y0.theta1,y0.theta2` on a log that starts tilted
    (made another way: tight tolerance, sampled, 1 % noise) recovers the start and K_t.
    (Noise seeds 4, 5, 6, 7 gave K_t 2.72, -0.42, 0.96, -0.17 standard errors off, the
    starts within 1.6.)"""
    import json

    from daq import daq_log

    truth = tj.Params.paper(1).replace(K_t=0.024)
    start = {"theta1": 0.02, "theta2": 0.012}
    t = np.arange(101) / 250.0
    path = str(tmp_path / "tilted.csv")
    daq_log(path, t, truth, tj.Step(1.0), tj.PaperLaw(), model=tj.Model(), outputs=("X", "theta1", "theta2"),
            noise=0.01, seed=6, y0=start)
    out = tmp_path / "fit.json"
    rc = twfbip(["fit", path, "--rig", "robot", "--modes", "1", "--free", "K_t,y0.theta1,y0.theta2", "--quiet",
                 "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 0, err
    data = json.loads(out.read_text())
    truth_of = {"K_t": 0.024, "y0.theta1": start["theta1"], "y0.theta2": start["theta2"]}
    errors = {k: (float(np.ravel(data["estimates"][k])[0]) - v) / float(np.ravel(data["stderr"][k])[0])
              for k, v in truth_of.items()}
    print(f"initial-state estimation: {sum(data['iterations_per_round'])} iterations, errors in stderr {errors}")
    assert data["converged"] and all(abs(e) < 3 for e in errors.values()), errors
