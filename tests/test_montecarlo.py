"""Monte Carlo: draws, sensitivities, the ensemble's reduced outputs, the CLI, two processes.

Problem sizes are tiny (one mode, a few samples, 0.2 s): the compiles are the cost.
"""

import csv
import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest

import twfbip_jax as tj
from experiments import montecarlo as mc
from twfbip_jax.ensembles.distributions import LogNormal, Normal, Uniform, Vary, draw_from_fit, draw_params


def test_vary_parses_and_refuses():
    v = Vary.parse("zeta[0,1]~lognormal(0.02, 1.5)")
    assert (v.name, v.index, v.distribution) == ("zeta", (0, 1), LogNormal(0.02, 1.5))
    assert Vary.parse("K_t~normal(0.02,0.001)").distribution == Normal(0.02, 0.001)
    assert Vary.parse("m_b ~ uniform(0.1, 0.2)").distribution == Uniform(0.1, 0.2)
    for bad, words in [("K_t", "NAME~DIST"), ("K_t~gauss(1,2)", "unknown distribution"),
                       ("K_t~normal(1)", "two numbers"), ("K_t~uniform(2,1)", "lo < hi"),
                       ("K_t~lognormal(-1,2)", "median > 0")]:
        with pytest.raises(ValueError, match=words):
            Vary.parse(bad)


def test_draws_follow_their_distributions_and_the_seed():
    base = tj.Params.paper(1)
    varies = [Vary.parse("K_t~lognormal(0.02,1.2)"), Vary.parse("zeta~uniform(0.005,0.02)")]
    draws, drawn = draw_params(base, varies, 4000, seed=3)
    assert draws.zeta.shape == (4000, 2, 1) and set(drawn) == {"K_t", "zeta[0,0]", "zeta[1,0]"}
    np.testing.assert_allclose(np.median(np.asarray(draws.K_t)), 0.02, rtol=0.02)
    np.testing.assert_allclose(np.std(np.log(np.asarray(draws.K_t))), np.log(1.2), rtol=0.05)
    assert 0.005 <= np.min(draws.zeta) and np.max(draws.zeta) < 0.02
    assert np.all(np.asarray(draws.L) == float(base.L))
    again, _ = draw_params(base, varies, 4000, seed=3)
    np.testing.assert_array_equal(np.asarray(again.K_t), np.asarray(draws.K_t))
    with pytest.raises(tj.ParameterError, match="R_a"):
        draw_params(base, [Vary.parse("R_a~normal(0,1)")], 100)  # negative resistances


def test_draws_from_a_fit_have_its_covariance_on_the_log_scale():
    base = tj.Params.paper(1)
    labels, est, se = ["K_t", "K_B"], [0.02, 0.03], [0.002, 0.0015]
    corr = [[1.0, 0.6], [0.6, 1.0]]
    draws, drawn = draw_from_fit(base, labels, est, se, corr, 20000, seed=1)
    logs = np.log(np.stack([drawn["K_t"], drawn["K_B"]]))
    np.testing.assert_allclose(np.std(logs, axis=1), [0.1, 0.05], rtol=0.03)  # se / value
    np.testing.assert_allclose(np.corrcoef(logs)[0, 1], 0.6, atol=0.02)
    assert np.all(np.asarray(draws.K_t) > 0)
    with pytest.raises(ValueError, match="not identifiable"):
        draw_from_fit(base, labels, est, [0.002, np.nan], corr, 10)


def test_sensitivity_ranks_the_driving_parameter():
    rng = np.random.default_rng(0)
    a, b = rng.uniform(size=500), rng.uniform(size=500)
    out = mc.sensitivity({"a": a, "b": b}, {"y": np.exp(3 * a) + 0.1 * b, "flat": np.ones(500)})
    assert out["y"]["rank_correlation"]["a"] > 0.95 and abs(out["y"]["rank_correlation"]["b"]) < 0.3
    assert out["y"]["variance_share"]["a"] > 0.9 and out["y"]["r_squared"] > 0.95
    assert out["flat"]["r_squared"] is None


STUDY = dict(scenario="straight", t1=0.2, n_samples=5)


def test_ensemble_metrics_equal_single_runs():
    base = tj.Params.paper(1)
    draws, drawn = draw_params(base, [Vary.parse("K_t~uniform(0.01,0.04)")], 5, seed=2)
    study = mc.Study(model=tj.Model(), options=tj.SolverOptions(), band_outputs=("theta1", "X"), **STUDY)
    result = mc.run_ensemble(study, draws, chunk_size=2, progress=False)
    assert result["bands"].shape == (5, 5, 2)
    sc = tj.get_scenario("straight")
    for i in (0, 4):
        p = base.replace(K_t=float(drawn["K_t"][i]))
        sim = tj.simulate(p, sc.piezo(0.2), sc.motor(), t1=0.2, n_samples=5)
        np.testing.assert_allclose(result["final_X_m"][i], sim.coordinate("X")[-1], rtol=1e-6)
        np.testing.assert_allclose(result["bands"][i, :, 0], sim.coordinate("theta1"), rtol=1e-6, atol=1e-14)
        # The robot's own first beam mode: the in-phase one, the planar rig's (not the clamped beam's).
        in_phase = tj.natural_frequencies(p, tj.Model(rig=tj.Planar()))["freq_hz"][0]
        np.testing.assert_allclose(result["first_beam_hz"][i], in_phase, rtol=1e-9)
        assert abs(in_phase - tj.natural_frequencies(p)["freq_hz"][0]) > 0.5


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_montecarlo_cli_two_processes_equal_one(tmp_path):
    args = ["montecarlo", "--scenario", "straight", "--t1", "0.2", "--samples", "5", "--draws", "5", "--chunk", "1",
            "--modes", "1", "--vary", "K_t~lognormal(0.02,1.3)", "--quiet"]
    from conftest import xla_flags

    env = dict(os.environ, XLA_FLAGS=xla_flags(1), TWFBIP_NO_CACHE="1")
    run = lambda *extra: subprocess.Popen([sys.executable, "-m", "twfbip_cli.main", *args, *extra], env=env,
                                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    port = _free_port()
    procs = [run("--out", str(tmp_path / f"p{k}"), "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
                 "--process-id", str(k)) for k in range(2)]
    single = run("--out", str(tmp_path / "one"))
    # Without XLA_FLAGS the command splits the CPU into one host device per core itself (and
    # checks in a child Python that XLA knows the faster-compiling flag: the user's own path).
    auto_env = {k: v for k, v in env.items() if k != "XLA_FLAGS"}
    auto = subprocess.Popen([sys.executable, "-m", "twfbip_cli.main", *args, "--out", str(tmp_path / "auto")],
                            env=auto_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for p in procs + [single, auto]:
        out, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-2000:]
    one = (tmp_path / "one" / "metrics.csv").read_text()
    assert (tmp_path / "p0" / "metrics.csv").read_text() == one
    assert json.loads((tmp_path / "one" / "summary.json").read_text())["devices"] == 1
    assert json.loads((tmp_path / "auto" / "summary.json").read_text())["devices"] == (os.cpu_count() or 1)
    # Several devices factor by the pure-XLA Cholesky instead of LAPACK's: equal to round-off.
    as_numbers = lambda text: np.array([[float(v) if v else np.nan for v in row.values()]
                                         for row in csv.DictReader(text.splitlines())])
    np.testing.assert_allclose(as_numbers((tmp_path / "auto" / "metrics.csv").read_text()), as_numbers(one),
                               rtol=1e-9, atol=1e-15)
    assert not (tmp_path / "p1").exists() or not list((tmp_path / "p1").iterdir())  # process 0 writes
    rows = list(csv.DictReader(one.splitlines()))
    assert len(rows) == 5 and "param_K_t" in rows[0] and "max_tilt_rad" in rows[0]
    summary = json.loads((tmp_path / "one" / "summary.json").read_text())
    assert summary["n_draws"] == 5 and summary["sensitivity"]["final_X_m"]["rank_correlation"]["K_t"] is not None
    assert (tmp_path / "one" / "bands.png").read_bytes()[:4] == b"\x89PNG"


def test_montecarlo_cli_bad_input_one_line(capsys, tmp_path):
    from twfbip_cli.main import main

    for argv, words in [
        (["--draws", "4"], ["nothing varies"]),
        (["--vary", "K_t~gauss(1,2)"], ["--vary", "unknown distribution"]),
        (["--vary", "mass~normal(1,0.1)"], ["unknown parameter 'mass'"]),
        (["--from-fit", str(tmp_path / "none.json")], ["--from-fit", "no such file"]),
        (["--vary", "K_t~normal(0.02,0.001)", "--band-outputs", "theta3"], ["--band-outputs", "theta3"]),
    ]:
        assert main(["montecarlo", "--scenario", "straight", "--out", str(tmp_path / "o"), *argv]) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and all(w in lines[0] for w in words), lines
    assert main(["sweep", "--scenario", "straight", "--grid", "K_t=1:2"]) == 2
    assert "lo:hi:count" in capsys.readouterr().err
