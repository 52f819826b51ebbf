"""Diagnoses (`sysid.results.diagnosis`) and the noise floor's part in the residual analysis, on
residuals made here: each sensor defect alone is named with its `--free` term, a white
residual gives none, and a numerically zero channel is neither tested nor diagnosed."""

from __future__ import annotations

import numpy as np
import pytest

from sysid.data.logs import Log
from sysid.problem.noise import quantum
from sysid.results.diagnosis import diagnose_output
from sysid.results.residual_analysis import analyse_logs

T = np.arange(1000) / 500.0
SIM = 1e-5 * np.sin(2 * np.pi * (2 + 10 * T) * T)  # a chirp-like simulated tip deflection
SIGMA = 1e-7


def logged(defect, seed=0):
    rng = np.random.default_rng(seed)
    y = SIM.copy()
    if defect == "offset":
        y = y + 5 * SIGMA
    elif defect == "gain":
        y = 1.05 * y
    elif defect == "delay":
        y = 1e-5 * np.sin(2 * np.pi * (2 + 10 * (T - 0.003)) * (T - 0.003))
    elif defect == "drift":
        y = y + 4 * SIGMA * T
    y = y + SIGMA * rng.normal(size=T.size)
    if defect == "spikes":
        idx = rng.choice(T.size, 5, replace=False)
        y[idx] += 20 * SIGMA
    return y


@pytest.mark.parametrize("defect", ["offset", "gain", "delay", "drift", "spikes"])
def test_each_defect_alone_is_named(defect):
    found = diagnose_output("log.csv", "w1_tip", T, logged(defect), SIM)
    assert [d.term for d in found] == [defect], [d.message for d in found]
    d = found[0]
    assert d.fix == ("--loss huber" if defect == "spikes" else f"--free {defect}.w1_tip") and d.fix in d.message
    want = {"offset": 5 * SIGMA, "gain": 1.05, "delay": 0.003, "drift": 4 * SIGMA, "spikes": 5}[defect]
    assert d.estimate == pytest.approx(want, rel=0.15), d.message
    print(d.message)


def test_white_residual_and_free_terms_give_no_diagnosis():
    for seed in range(5):
        assert diagnose_output("log.csv", "w1_tip", T, logged(None, seed), SIM) == []
    assert diagnose_output("log.csv", "w1_tip", T, logged("offset"), SIM, free=("offset.w1_tip",)) == []


def test_numerically_zero_channel_is_not_tested():
    """A symmetric run's heading, read as 1e-18 with a residual of the same size: below its
    floor, so neither the whiteness test nor a diagnosis sees it."""
    rng = np.random.default_rng(3)
    phi = 1e-18 * np.cumsum(rng.normal(size=T.size))  # strongly coloured, but numerically zero
    w = logged(None)
    log = Log(path="sym.csv", t=T, piezo=np.stack([np.sin(9 * T), np.cos(9 * T)], axis=1), motor=None,
              outputs={"phi": phi, "w1_tip": w})
    sim = np.stack([np.zeros_like(T), SIM], axis=1)
    flagged = analyse_logs([log], [sim])
    assert not flagged.adequate and "phi" in flagged.reason  # without floors: the false alarm
    ra = analyse_logs([log], [sim], floors=[{"phi": 1e-12, "w1_tip": 1e-15}])
    assert ra.adequate, ra.summary
    assert ra.below_floor == [("sym.csv", "phi")] and [o.output for o in ra.outputs] == ["w1_tip"]


def test_quantum_is_detected_from_the_value_grid():
    rng = np.random.default_rng(4)
    y = 1e-6 * np.sin(7 * T) + 2e-8 * rng.normal(size=T.size)
    q = 3e-8
    assert quantum(np.round(y / q) * q) == pytest.approx(q, rel=1e-9)
    assert quantum(np.round(y / q) * q + 1.234e-7) == pytest.approx(q, rel=1e-9)  # a grid with an offset
    assert quantum(y) == 0.0  # continuous values lie on no grid
    assert quantum(np.full(T.size, 0.25)) == 0.0


def test_quantisation_floors_the_noise_sigma():
    """A gauge read through a coarse ADC: most consecutive samples repeat, so the differenced
    MAD sees no noise; the floor is the rounding's q / sqrt(12), detected or from the sidecar."""
    import twfbip_jax as tj
    from sysid.problem.experiment import Experiment
    from sysid.problem.noise import first_guess

    q = 1e-7
    strain = np.round(3e-7 * np.sin(2 * np.pi * 0.5 * T) / q) * q
    log = Log(path="adc.csv", t=T, piezo=np.zeros((T.size, 2)), motor=None, outputs={"strain1": strain})
    clamped = tj.Model(rig=tj.Clamped())
    assert first_guess(Experiment(log, model=clamped, n_modes=1))["strain1"] == pytest.approx(q / np.sqrt(12))
    stated = Experiment(log, model=clamped, n_modes=1, quantum={"strain1": 4 * q})
    assert first_guess(stated)["strain1"] == pytest.approx(4 * q / np.sqrt(12))
