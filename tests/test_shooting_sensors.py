"""Measurement terms in multiple shooting, on a clamped-rig log the fit did not make.

The truth is simulated at tight tolerance under a chirp (0.6 s at 400 Hz, one mode);
w1_tip is simulated at the sample times less a delay of 0.6 samples (the rig at rest
before t = 0) and gets an offset, the clean w2_tip a drift, both then Gaussian noise.
Multiple shooting in three segments fits the offset, the delay and the drift with the
physical parameters, each within 3 standard errors of the truth; at the fitted states
a delay of exactly k samples gives the output k samples later, across the segments'
boundaries too.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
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
FS = 400.0
OFFSET_W1, DRIFT_W2 = 3e-6, -4e-6  # m, m/s: a few percent of the tips' spread
DELAY_W1 = 0.6 / FS  # s: a fraction of a sample
FREE = "zeta,gamma,offset.w1_tip,delay.w1_tip,drift.w2_tip"


def clamped_log(offset=0.0, drift=0.0, delay=0.0):
    p0 = tj.Params.paper(1)
    truth = p0.replace(zeta=np.asarray(p0.zeta) * 1.4, gamma=np.asarray(p0.gamma) * 0.8)
    t = np.arange(241) / FS
    chirp = np.asarray(jnp.stack([tj.LinearChirp(1.0, 2.0, 30.0, 0.6)(jnp.asarray(tk)) for tk in t]))
    piezo = np.stack([chirp[:, 0], 0.8 * chirp[:, 1]], axis=1)
    signal = tj.LinearChirp([1.0, 0.8], 2.0, 30.0, 0.6)
    clean = {}
    # The delayed sensor sees the truth at t - delay (rest, the state at t = 0, before it).
    for name, times in (("w1_tip", np.maximum(t - delay, 0.0)), ("w2_tip", t)):
        sim = tj.simulate(truth, signal, model=MODEL, options=TIGHT, ts=times)
        clean[name] = np.asarray(tj.output_columns(sim, (name,)))[:, 0]
    clean = np.stack([clean["w1_tip"], clean["w2_tip"]], axis=1)
    noisy = clean + np.random.default_rng(5).normal(size=clean.shape) * 0.015 * clean.std(axis=0)
    noisy[:, 0] += offset
    noisy[:, 1] += drift * (t - t[0])
    log = Log("clamped.csv", t, piezo, None, {"w1_tip": noisy[:, 0], "w2_tip": noisy[:, 1]})
    return truth, log


@pytest.fixture(scope="module")
def sensor_fit():
    truth, log = clamped_log(OFFSET_W1, DRIFT_W2, DELAY_W1)
    exp = Experiment(log, model=MODEL, n_modes=1, steps="adaptive")
    result = sysid.fit([exp], FREE, sysid.FitSettings(shooting=sysid.ShootingSettings(0.2)))
    return truth, exp, result


def test_offset_delay_and_drift_fitted_by_multiple_shooting(sensor_fit):
    truth, _, result = sensor_fit
    assert result.converged and result.extra["shooting"]["segments"] == 3
    assert result.extra["shooting"]["lead_samples"] == int(np.ceil(shooting.DELAY_REACH_S * FS))
    want = {"zeta[0,0]": truth.zeta[0, 0], "zeta[1,0]": truth.zeta[1, 0], "gamma[0]": truth.gamma[0],
            "gamma[1]": truth.gamma[1], "offset.w1_tip": OFFSET_W1, "delay.w1_tip": DELAY_W1, "drift.w2_tip": DRIFT_W2}
    err = {k: (result.estimate(k) - float(v)) / result.standard_error(k) for k, v in want.items()}
    print("multiple shooting with offset.w1_tip, delay.w1_tip, drift.w2_tip: errors in stderr",
          {k: round(v, 2) for k, v in err.items()}, "delay", result.estimate("delay.w1_tip"),
          "+-", result.standard_error("delay.w1_tip"))
    assert all(abs(v) < 3 for v in err.values()), err
    data = result.to_json()
    assert {"offset.w1_tip", "delay.w1_tip", "drift.w2_tip"} <= set(data["estimates"]) & set(data["stderr"])


def test_a_delay_of_whole_samples_is_the_shifted_output(sensor_fit):
    """At the fitted segment states (continuous to the defect tolerance), w1_tip with a
    delay of 3 samples is the one with a delay of 1 sample, 2 samples later: within each
    segment to round-off, across its start (read from its lead) to the defects; up to the
    log's third sample the output is held at the first."""
    _, exp, result = sensor_fit
    free = build_free(FREE, [exp])
    problem = shooting.build([exp], free, 0.2)
    report = result.extra["shooting"]
    s = jnp.asarray(np.asarray(report["segment_states"]) / np.asarray(report["state_scale"]))
    scale = np.asarray(report["state_scale"])
    problem = eqx.tree_at(lambda p: p.state_scale, problem, jnp.asarray(scale))
    problem = dataclasses.replace(problem, options=shooting.segment_options(problem.options, scale))  # the fit's solve
    values = {label: result.estimate(label) for label in free.labels}
    i = free.labels.index("delay.w1_tip")

    def w1(samples):
        values["delay.w1_tip"] = samples / FS
        z = [(float(e.constraint.to_unconstrained(jnp.asarray(values[e.label]))) - float(u0)) / float(sc)
             for e, u0, sc in zip(free.elements, free.u0, free.scale)]
        out, _ = shooting._forward(problem, s, jnp.asarray(z))
        np.testing.assert_allclose(float(free.values(jnp.asarray(z))[i]), samples / FS, rtol=1e-12)
        return np.asarray(out), shooting.stitch(np.asarray(out), [exp], 0.2, problem.lead)[0][:, 0]

    (a, A), (b, B) = w1(1.0), w1(3.0)
    spread = float(np.std(exp.log.outputs["w1_tip"]))
    # Within each segment: row r with 3 samples' delay is row r - 2 with 1 sample's.
    np.testing.assert_allclose(b[:, 2:, 0], a[:, :-2, 0], rtol=0, atol=1e-12 * spread)
    # Across the log, segment boundaries included.
    np.testing.assert_allclose(B[2:], A[:-2], rtol=0, atol=1e-5 * spread)
    np.testing.assert_allclose(B[:3], B[0], rtol=0, atol=1e-15 * spread)


def test_segments_shorter_than_a_delays_lead_are_refused():
    _, log = clamped_log()
    fixed = Experiment(log, model=MODEL, n_modes=1, measurement={"delay.w1_tip": 0.002})
    free = build_free("zeta", [fixed])
    assert shooting.build([fixed], free, 0.2).lead == int(np.ceil(shooting.DELAY_REACH_S * FS))
    with pytest.raises(shooting.ShootingError, match="delay.w1_tip = 0.002 s.*longer than the 0.02 s") as info:
        shooting.build([fixed], free, 0.02)
    assert info.value.reason == "segment"
    assert shooting.build([Experiment(log, model=MODEL, n_modes=1)], free, 0.02).lead == 0  # no delay: no lead


def test_a_delay_past_the_segments_first_reach_is_searched():
    """A 25 ms latency (10 samples) past the 20 ms the segments reach back by default, under a
    chirp to 30 Hz whose period the latency is most of: the delay's start is searched on the
    open-loop replay, the segments reach back 1.5 times it, and every value is within 3
    standard errors."""
    delay = 10 / FS
    truth, log = clamped_log(OFFSET_W1, DRIFT_W2, delay)
    exp = Experiment(log, model=MODEL, n_modes=1, steps="adaptive")
    result = sysid.fit([exp], FREE, sysid.FitSettings(shooting=sysid.ShootingSettings(0.2)))
    lead = result.extra["shooting"]["lead_samples"]
    assert result.extra["sensor_starts"]["delay.w1_tip"]["adopted"]
    assert lead > int(np.ceil(shooting.DELAY_REACH_S * FS)) and (lead - 1) / FS > delay, lead
    want = {"zeta[0,0]": truth.zeta[0, 0], "gamma[0]": truth.gamma[0], "offset.w1_tip": OFFSET_W1,
            "delay.w1_tip": delay, "drift.w2_tip": DRIFT_W2}
    err = {k: (result.estimate(k) - float(v)) / result.standard_error(k) for k, v in want.items()}
    print(f"lead {lead} samples; errors in stderr", {k: round(v, 2) for k, v in err.items()})
    assert result.converged and all(abs(v) < 3 for v in err.values()), err


def test_a_delay_beyond_the_reach_is_found_and_rebased_past_it():
    """What `fit` does when a free delay ends beyond the segments' reach: `delays_beyond` names
    it, and the problem built from the values there (`rebased`) reaches back 1.5 times it."""
    _, log = clamped_log()
    exp = Experiment(log, model=MODEL, n_modes=1)
    free = build_free(FREE, [exp])
    problem = shooting.build([exp], free, 0.2)
    i = free.labels.index("delay.w1_tip")
    z = np.zeros(len(free))
    z[i] = (np.log(0.025) - float(free.u0[i])) / float(free.scale[i])
    assert [label for label, _ in shooting.delays_beyond(problem, z)] == ["delay.w1_tip"]
    assert shooting.delays_beyond(problem, np.zeros(len(free))) == []
    again = shooting.rebased(free, z)
    np.testing.assert_allclose(np.asarray(again.values(jnp.zeros(len(free)))), np.asarray(free.values(jnp.asarray(z))),
                               rtol=1e-12)
    grown = shooting.build([exp], again, 0.2)
    assert grown.lead == int(np.ceil(shooting.REACH_MARGIN * 0.025 * FS - 1e-9)) + 2
    assert shooting.delays_beyond(grown, np.zeros(len(free))) == []
