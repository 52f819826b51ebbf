"""Measurement terms in multiple shooting, on a clamped-rig log the fit did not make.

The truth is simulated at tight tolerance under a chirp (0.6 s at 400 Hz, one mode);
its clean tip deflections get an offset (w1_tip) and a drift (w2_tip) added here, then
Gaussian noise. Multiple shooting in three segments fits the offset and the drift with
the physical parameters, each within 3 standard errors of the truth; a delay is refused
with the reason.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import sysid
import twfbip_jax as tj
from sysid.data.logs import Log
from sysid.problem.experiment import Experiment
from sysid.problem.free import build_free
from sysid.shooting import multiple as shooting

TIGHT = tj.SolverOptions.from_names("tsit5", rtol=1e-9, atol=1e-13)
MODEL = tj.Model(rig=tj.Clamped())
OFFSET_W1, DRIFT_W2 = 3e-6, -4e-6  # m, m/s: a few percent of the tips' spread


def clamped_log(offset=0.0, drift=0.0):
    p0 = tj.Params.paper(1)
    truth = p0.replace(zeta=np.asarray(p0.zeta) * 1.4, gamma=np.asarray(p0.gamma) * 0.8)
    t = np.arange(241) / 400.0
    chirp = np.asarray(jnp.stack([tj.LinearChirp(1.0, 2.0, 30.0, 0.6)(jnp.asarray(tk)) for tk in t]))
    piezo = np.stack([chirp[:, 0], 0.8 * chirp[:, 1]], axis=1)
    blank = Log("clamped.csv", t, piezo, None, {"w1_tip": t * 0, "w2_tip": t * 0})
    sim = Experiment(blank, model=MODEL, n_modes=1, options=TIGHT, steps="adaptive").simulate(truth)
    clean = np.asarray(tj.output_columns(sim, ("w1_tip", "w2_tip")))
    noisy = clean + np.random.default_rng(5).normal(size=clean.shape) * 0.015 * clean.std(axis=0)
    noisy[:, 0] += offset
    noisy[:, 1] += drift * (t - t[0])
    log = Log("clamped.csv", t, piezo, None, {"w1_tip": noisy[:, 0], "w2_tip": noisy[:, 1]})
    return truth, log


def test_offset_and_drift_fitted_by_multiple_shooting():
    truth, log = clamped_log(OFFSET_W1, DRIFT_W2)
    exp = Experiment(log, model=MODEL, n_modes=1, steps="adaptive")
    result = sysid.fit([exp], "zeta,gamma,offset.w1_tip,drift.w2_tip", sysid.FitSettings(shooting=sysid.ShootingSettings(0.2)))
    assert result.converged and result.extra["shooting"]["segments"] == 3
    want = {"zeta[0,0]": truth.zeta[0, 0], "zeta[1,0]": truth.zeta[1, 0], "gamma[0]": truth.gamma[0],
            "gamma[1]": truth.gamma[1], "offset.w1_tip": OFFSET_W1, "drift.w2_tip": DRIFT_W2}
    err = {k: (result.estimate(k) - float(v)) / result.standard_error(k) for k, v in want.items()}
    print("multiple shooting with offset.w1_tip, drift.w2_tip: errors in stderr", {k: round(v, 2) for k, v in err.items()})
    assert all(abs(v) < 3 for v in err.values()), err
    data = result.to_json()
    assert {"offset.w1_tip", "drift.w2_tip"} <= set(data["estimates"]) & set(data["stderr"])


def test_a_delay_is_refused_with_the_reason():
    _, log = clamped_log()
    free = build_free("zeta,delay.w1_tip", [Experiment(log, model=MODEL, n_modes=1)])
    with pytest.raises(shooting.ShootingError, match="delay.*previous segment") as info:
        shooting.build([Experiment(log, model=MODEL, n_modes=1)], free, 0.2)
    assert info.value.reason == "measurement"
    fixed = Experiment(log, model=MODEL, n_modes=1, measurement={"delay.w1_tip": 0.002})
    with pytest.raises(shooting.ShootingError, match="delay.w1_tip = 0.002 s"):
        shooting.build([fixed], build_free("zeta", [fixed]), 0.2)
