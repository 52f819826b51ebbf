"""Weights from a noise model, a cost smooth in the parameters and plain use of
`twfbip simulate`'s CSV, on logs the fitter did not make.

A symmetric robot run: the heading `phi` is numerical zero, carries no weight and
the fit converges. Non-uniform sample times with missing samples, noise-free: the
fit lands on the truth within 1e-4. The CSV of `twfbip simulate` fits as it stands.
"""

from __future__ import annotations

import json
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import twfbip_jax as tj
from daq import daq_log
from sysid.problem.noise import differenced_mad
from twfbip_cli.main import main

ROBOT, CLAMPED = tj.Model(), tj.Model(rig=tj.Clamped())


def fit(capsys, *argv):
    started = time.perf_counter()
    rc = main(["fit", *argv, "--quiet"])
    captured = capsys.readouterr()
    return rc, captured.err, time.perf_counter() - started


def in_stderr(data, truth, names):
    return {n: (np.ravel(np.asarray(data["estimates"][n], float)) - np.ravel(np.asarray(getattr(truth, n), float)))
            / np.ravel(np.asarray(data["stderr"][n], float)) for n in names}


def test_differenced_mad_sees_the_noise_not_the_signal():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 2001)
    y = np.sin(2 * np.pi * 2 * t) + 0.01 * rng.normal(size=t.size)
    assert differenced_mad(y) == pytest.approx(0.01, rel=0.1)


def test_symmetric_run_gives_phi_no_weight(tmp_path, capsys):
    truth = tj.Params.paper(1).replace(K_t=0.024, K_B=0.023)
    t = np.arange(201) / 200.0
    path = str(tmp_path / "straight.csv")
    daq_log(path, t, truth, tj.Step(1.0), tj.PaperLaw(), model=ROBOT, outputs=("X", "phi", "theta1", "theta2"),
            noise=0.01, seed=5, noiseless=("phi",))
    out = tmp_path / "fit.json"
    rc, err, wall = fit(capsys, path, "--rig", "robot", "--modes", "1", "--free", "K_t,K_B", "--out", str(out))
    assert rc == 0, err
    data = json.loads(out.read_text())
    phi = data["noise"][0]["phi"]
    assert phi["at_floor"] and phi["cost_share"] < 1e-6, phi
    errors = in_stderr(data, truth, ("K_t", "K_B"))
    print(f"symmetric robot: {sum(data['iterations_per_round'])} iterations, {wall:.1f} s, errors in stderr {errors}, phi {phi}")
    assert data["converged"] and all(np.all(np.abs(e) < 3) for e in errors.values()), errors


@pytest.mark.parametrize("kind, clock_seed, noise_seed", [("zoh", 7, 8), ("pchip", 11, 12)])
def test_noise_free_nonuniform_log_with_gaps_fits_the_truth(kind, clock_seed, noise_seed, tmp_path, capsys):
    """A DAQ on a jittery clock (sample intervals 2.5-4.2 ms) that loses 5 % of the output
    cells, whose output stage holds each sample (`zoh`) or interpolates them smoothly
    (`pchip`, anchored to scipy's interpolant in test_intersample.py): read as it was made,
    the noise-free log fits to the truth within 1e-4."""
    p = tj.Params.paper(1)
    truth = p.replace(zeta=np.asarray(p.zeta) * 1.3, gamma=np.asarray(p.gamma) * 0.85)
    rng = np.random.default_rng(clock_seed)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(2.5e-3, 4.2e-3, 299))])
    chirp = np.asarray(jax.vmap(tj.LinearChirp([1.0, 0.8], 2.0, 40.0, t[-1]))(jnp.asarray(t)))
    path = str(tmp_path / "chirp.csv")
    daq_log(path, t, truth, tj.Sampled(t, chirp, kind), model=CLAMPED, outputs=("w1_tip", "w2_tip"), missing=0.05,
            log_piezo=chirp, seed=noise_seed)
    out = tmp_path / "fit.json"
    rc, err, wall = fit(capsys, path, "--rig", "clamped", "--modes", "1", "--free", "zeta,gamma",
                        "--intersample", f"V1={kind}", "--intersample", f"V2={kind}", "--out", str(out))
    assert rc == 0, err
    data = json.loads(out.read_text())
    rel = {n: np.ravel(np.asarray(data["estimates"][n])) / np.ravel(np.asarray(getattr(truth, n))) - 1 for n in ("zeta", "gamma")}
    print(f"noise-free non-uniform ({kind}): {sum(data['iterations_per_round'])} iterations, {wall:.1f} s, "
          f"relative errors {rel}, steps {data.get('steps')}, {data['message']}")
    assert data["converged"]
    assert all(np.all(np.abs(r) < 1e-4) for r in rel.values()), rel


def test_simulate_csv_fits_as_it_stands(tmp_path, capsys):
    csv = tmp_path / "sim.csv"
    assert main(["simulate", "--scenario", "straight", "--rig", "clamped", "--modes", "1", "--t1", "0.5",
                 "--samples", "101", "--out", str(csv)]) == 0
    rc, err, _ = fit(capsys, str(csv), "--rig", "clamped", "--modes", "1", "--free", "gamma", "--outputs",
                     "w1_tip,w2_tip", "--intersample", "V1=zoh", "--intersample", "V2=zoh", "--out", str(tmp_path / "f.json"))
    assert rc == 0, err
    notes = [line for line in err.splitlines() if "note" in line]
    assert len(notes) == 1 and "ignored" in notes[0] and "X, Y" in notes[0] and "more" in notes[0], err
    data = json.loads((tmp_path / "f.json").read_text())
    np.testing.assert_allclose(data["estimates"]["gamma"], tj.Params.paper(1).gamma, rtol=1e-4)
