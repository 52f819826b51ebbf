"""Profile likelihood: against the Wald interval where the model is linear, flat where the data
see only a combination, and through the command line on a clamped-rig fit.

The clamped rig's tip response is linear in the piezo gains `gamma` (the input enters as
`gamma * V` into linear beam dynamics, and the fixed-step solve is linear in its right-hand
side), and `gamma` is fitted on its own scale: the profile of a gain is exactly quadratic, so
its interval is the Wald one. The log is made by `tests/daq.py` (the truth at tight tolerance,
sampled, with noise), not by the fit's own path.
"""

from __future__ import annotations

import json
import math

import jax.numpy as jnp
import numpy as np
import pytest

import twfbip_jax as tj
from daq import daq_log
from sysid.solvers.lm import ForwardJacobian
from sysid.uncertainty.profile import CHI2_95, ProfileError, covariance_z, element_indices, profile_likelihood


def _linear(z, args):
    A, y = args
    return A @ z - y


def _product(z, x):
    a, b, c = jnp.exp(z)
    return (a * b * x + c - (2.0 * x + 0.3)) / 0.01


def test_linear_least_squares_profile_is_the_wald_interval():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(200, 3)) * np.array([1.0, 3.0, 0.2])
    y = A @ np.array([1.0, -2.0, 0.5]) + rng.normal(size=200)
    prof = profile_likelihood(ForwardJacobian(_linear), (jnp.asarray(A), jnp.asarray(y)), np.zeros(3), [0, 2],
                              labels=["a", "b", "c"], to_values=lambda z: z, n_samples=200)
    z_hat = np.linalg.lstsq(A, y, rcond=None)[0]
    se = np.sqrt(np.diag(np.linalg.inv(A.T @ A)))
    for k, i in enumerate((0, 2)):
        p = prof.profiles[k]
        half = math.sqrt(CHI2_95) * se[i]
        np.testing.assert_allclose(p.interval, [z_hat[i] - half, z_hat[i] + half], rtol=0, atol=1e-5 * half)
        np.testing.assert_allclose(p.wald, p.interval, rtol=0, atol=1e-5 * half)
        # The profile itself is the quadratic of the Wald approximation at every grid point.
        np.testing.assert_allclose(p.q, ((p.values - z_hat[i]) / se[i]) ** 2, rtol=1e-6, atol=1e-9)
        assert p.identifiable and p.verdict == "identifiable"
    assert prof.non_identifiable == []
    assert abs(prof.min_q) < 1e-8


def test_only_a_product_is_seen_the_profile_is_flat_and_says_so():
    x = jnp.linspace(0.0, 1.0, 50)
    prof = profile_likelihood(ForwardJacobian(_product), x, np.zeros(3), [0, 2], labels=["a", "b", "c"],
                              to_values=jnp.exp, n_samples=50)
    a, c = prof.profiles
    assert a.open == ("lower", "upper") and a.interval == (None, None)
    assert "non-identifiable" in a.verdict and "flat" in a.verdict
    assert np.max(np.abs(a.q)) < 1e-6  # b follows a: the cost does not move
    assert a.values.min() < 1e-4 * a.estimate and a.values.max() > 1e4 * a.estimate  # walked to the bounds
    assert math.isnan(a.wald[0])  # and the linearisation has no interval at all
    assert c.identifiable and c.interval[0] < 0.3 < c.interval[1]
    assert prof.non_identifiable == ["a"]
    text = prof.summary()
    assert "a" in text and "open" in text and "non-identifiable" in text
    data = prof.to_json()
    assert data["intervals"]["a"] == [None, None] and data["wald"]["a"] == [None, None]
    assert data["non_identifiable"] == ["a"]


def test_covariance_marks_unseen_values():
    x = np.linspace(0, 1, 20)
    J = np.stack([x, 2 * x, np.ones_like(x)], axis=1)  # the first two only together
    cov = covariance_z(J, 1.0)
    assert np.all(np.isnan(cov[:2, :2])) and np.isfinite(cov[2, 2])


def test_element_names():
    labels = ["zeta[0,0]", "zeta[1,0]", "gamma[0]", "gamma[1]", "y0.theta1[0]"]
    assert element_indices(labels, ["gamma"]) == [2, 3]
    assert element_indices(labels, ["zeta[1,0]", "zeta"]) == [1, 0]
    assert element_indices(labels, ["y0.theta1[0]"]) == [4]
    with pytest.raises(ProfileError, match="K_t.*free values are zeta"):
        element_indices(labels, ["K_t"])


# --- the command line on a clamped-rig fit ---------------------------------------------------

T, FS = 0.5, 200.0


@pytest.fixture(scope="module")
def clamped_fit(tmp_path_factory):
    from twfbip_cli.main import main as twfbip

    folder = tmp_path_factory.mktemp("profile")
    t = np.arange(int(T * FS) + 1) / FS
    p1 = tj.Params.paper(1)
    truth = p1.replace(gamma=np.asarray(p1.gamma) * np.array([0.8, 0.9]))
    log = str(folder / "clamped.csv")
    clean, _ = daq_log(log, t, truth, tj.LinearChirp(1.0, 2.0, 40.0, T), model=tj.Model(rig=tj.Clamped()),
                       outputs=("w1_tip", "w2_tip"), noise=0.02, seed=3)
    result = str(folder / "result.json")
    assert twfbip(["fit", log, "--rig", "clamped", "--modes", "1", "--free", "gamma", "--out", result, "--quiet"]) == 0
    return {"folder": folder, "log": log, "result": result, "truth": np.asarray(truth.gamma), "clean": clean}


def test_cli_profile_of_a_piezo_gain_is_the_wald_interval(clamped_fit, capsys):
    from twfbip_cli.main import main as twfbip

    folder = clamped_fit["folder"]
    out, png = folder / "profile.json", folder / "profile.png"
    rc = twfbip(["profile", clamped_fit["result"], clamped_fit["log"], "--param", "gamma", "--points", "3",
                 "--out", str(out), "--plot", str(png), "--quiet"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "gamma[0]" in captured.out and "identifiable" in captured.out
    data = json.loads(out.read_text())
    fit = json.loads(open(clamped_fit["result"]).read())
    for k, label in enumerate(("gamma[0]", "gamma[1]")):
        lo, hi = data["intervals"][label]
        w_lo, w_hi = fit["ci95"]["gamma"][k]
        half = (w_hi - w_lo) / 2
        assert data["wald"][label] == pytest.approx([w_lo, w_hi], abs=1e-3 * half)
        assert abs(lo - w_lo) < 1e-3 * half and abs(hi - w_hi) < 1e-3 * half, (label, lo, hi, w_lo, w_hi)
        assert lo < data["estimates"][label] < hi
    assert data["non_identifiable"] == []
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_profile_bad_input(clamped_fit, capsys):
    from twfbip_cli.main import main as twfbip

    rc = twfbip(["profile", clamped_fit["result"], clamped_fit["log"], "--param", "K_t", "--quiet"])
    assert rc == 2 and "K_t" in capsys.readouterr().err
    rc = twfbip(["profile", clamped_fit["result"], "--param", "gamma", "--quiet"])
    assert rc == 2


# --- the bootstrap, on the same fit -----------------------------------------------------------

def test_block_resampling_keeps_blocks_of_the_residuals():
    from types import SimpleNamespace

    from sysid.uncertainty.bootstrap import replicate_outputs

    K = 64
    rng = np.random.default_rng(0)
    measured = rng.normal(size=(K, 2))
    sim = np.zeros((K, 2))
    mask = np.ones((K, 2), bool)
    data = SimpleNamespace(mask=mask, measured=measured, scale=np.ones(2))
    (reps,) = replicate_outputs(SimpleNamespace(experiments=[data]), [sim], 5, "residual", seed=1, block=8)
    assert reps.shape == (5, K, 2)
    for rep in reps:
        for start in range(0, K, 8):  # each block is a circular run of the residuals, the same for both outputs
            i = int(np.flatnonzero(np.all(measured == rep[start], axis=1))[0])
            np.testing.assert_array_equal(rep[start:start + 8], measured[(i + np.arange(8)) % K])


# Replicates and chunks of one shape for the bootstrap and the coverage: one compiled batch.
REPLICATES, CHUNK = 40, 30


def test_vmapped_bootstrap_replicates_equal_separate_fits(clamped_fit):
    import equinox as eqx

    from sysid.solvers.lm import levenberg_marquardt
    from sysid.uncertainty.bootstrap import bootstrap, replicate_outputs
    from sysid.uncertainty.rebuild import rebuild

    fit = rebuild(clamped_fit["result"], [clamped_fit["log"]])
    problem, p = fit.problem, len(fit.labels)
    z0 = np.zeros(p)
    sims = [np.asarray(s) for s in problem.simulate_outputs(jnp.zeros(p))]
    boot = bootstrap(problem, z0, sims, REPLICATES, kind="parametric", seed=2, chunk=CHUNK, tol=1e-3)
    assert boot.converged.all()
    result = json.loads(open(clamped_fit["result"]).read())
    stderr = np.asarray(result["stderr"]["gamma"])
    # The first replicate, and the last (in the second chunk, padded with repeats), fitted on their own.
    measured = replicate_outputs(problem, sims, REPLICATES, "parametric", seed=2)
    for b in (0, REPLICATES - 1):
        single = eqx.tree_at(lambda q: q.experiments[0].measured, problem, jnp.asarray(measured[0][b]))
        out = levenberg_marquardt(single, z0[None], tol=1e-3)
        assert out.converged
        diff = boot.values[b] - np.asarray(single.free.values(jnp.asarray(out.z)))
        assert np.all(np.abs(diff) < 1e-3 * stderr), (b, diff, stderr)
    # The parametric bootstrap of a model linear in its values spreads as the Wald standard errors.
    ratio = boot.stderr / stderr
    assert np.all((ratio > 0.65) & (ratio < 1.45)), ratio
    data = boot.to_json(result["estimates"])
    assert data["replicates"] == REPLICATES and np.shape(data["ci95"]["gamma"]) == (2, 2)
    assert np.shape(data["stderr"]["gamma"]) == (2,)
    lo, hi = np.asarray(data["ci95"]["gamma"]).T
    assert np.all(lo < np.asarray(result["estimates"]["gamma"])) and np.all(np.asarray(result["estimates"]["gamma"]) < hi)


def test_coverage_of_the_wald_interval_of_a_linear_model(clamped_fit):
    from sysid.uncertainty.bootstrap import z_of_values
    from sysid.uncertainty.coverage import coverage
    from sysid.uncertainty.rebuild import rebuild

    fit = rebuild(clamped_fit["result"], [clamped_fit["log"]])
    z_true = z_of_values(fit.problem.free, clamped_fit["truth"])
    # From the fit's estimate (z = 0), in the bootstrap test's shapes: the same compiled solve; the
    # clean outputs from the tight adaptive solve the log was made by, not the fit's own path.
    cov = coverage(fit.problem, z_true, REPLICATES, clean=[clamped_fit["clean"]], profile=3, seed=7, chunk=CHUNK)
    assert cov.converged.all()
    # A model linear in its values: the profile interval is the Wald one, so each holds the truth alike.
    np.testing.assert_array_equal(cov.covered["profile"][:3], cov.covered["wald"][:3])
    assert np.all(np.isnan(cov.covered["profile"][3:])) and cov.counts() == {"wald": REPLICATES, "profile": 3}
    np.testing.assert_allclose(cov.truth, clamped_fit["truth"], rtol=1e-12)
    # 95 % nominal; 40 replicates: binomial standard error 3.4 %.
    assert np.all(np.abs(cov.fractions()["wald"] - 0.95) < 0.11), cov.fractions()
    z_std = cov.z_scores.std(axis=0, ddof=1)
    assert np.all((z_std > 0.7) & (z_std < 1.35)), z_std
    data = cov.to_json()
    assert set(data["coverage"]) == {"wald", "profile"} and data["replicates"] == REPLICATES
    assert "gamma[0]" in cov.table()


def test_cli_fit_with_bootstrap_and_priors(clamped_fit, capsys):
    from twfbip_cli.main import main as twfbip

    folder, log = clamped_fit["folder"], clamped_fit["log"]
    fit = json.loads(open(clamped_fit["result"]).read())
    out = folder / "boot.json"
    # The bootstrap's shapes of the tests above: the same compiled batch.
    rc = twfbip(["fit", log, "--rig", "clamped", "--modes", "1", "--free", "gamma", "--bootstrap", str(REPLICATES),
                 "--bootstrap-chunk", str(CHUNK), "--out", str(out), "--quiet"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "bootstrap 95 % interval" in captured.out
    boot = json.loads(out.read_text())["bootstrap"]
    assert boot["replicates"] == REPLICATES and boot["kind"] == "parametric" and boot["converged"] == REPLICATES
    ratio = np.asarray(boot["stderr"]["gamma"]) / np.asarray(fit["stderr"]["gamma"])
    assert np.all((ratio > 0.65) & (ratio < 1.45)), ratio
    # A prior that names no free value is bad input, said before the fit.
    rc = twfbip(["fit", log, "--rig", "clamped", "--modes", "1", "--free", "gamma", "--prior", "K_t~normal(0.02,0.01)",
                 "--quiet"])
    assert rc == 2 and "K_t is not a free value" in capsys.readouterr().err
    rc = twfbip(["fit", log, "--rig", "clamped", "--modes", "1", "--free", "gamma", "--prior", "gamma[0]~normal(1,0)",
                 "--quiet"])
    assert rc == 2 and "sd > 0" in capsys.readouterr().err


def test_cli_map_fit_follows_a_narrow_prior(clamped_fit, capsys):
    from twfbip_cli.main import main as twfbip

    folder, log = clamped_fit["folder"], clamped_fit["log"]
    fit = json.loads(open(clamped_fit["result"]).read())
    est, se = np.asarray(fit["estimates"]["gamma"]), np.asarray(fit["stderr"]["gamma"])
    target, sd = float(est[0] + 5 * se[0]), float(se[0] / 100)  # five standard errors away, 100 times narrower
    out = folder / "map.json"
    rc = twfbip(["fit", log, "--rig", "clamped", "--modes", "1", "--free", "gamma",
                 "--prior", f"gamma[0]~normal({target!r},{sd!r})", "--out", str(out), "--quiet"])
    assert rc == 0, capsys.readouterr().err
    data = json.loads(out.read_text())
    assert data["priors"] == [f"gamma[0]~normal({target!r},{sd!r})"]
    gamma = np.asarray(data["estimates"]["gamma"])
    # Gaussian data and prior: the MAP is the precision-weighted mean, 5 / (1 + 1e4) se from the prior's mean.
    assert abs(gamma[0] - target) < 0.01 * se[0]
    # The posterior standard error is the prior's (the data add 1e-4 of its precision).
    assert np.asarray(data["stderr"]["gamma"])[0] == pytest.approx(se[0] / 100, rel=0.01)


def test_cli_posterior_with_a_wide_prior_is_the_fit(clamped_fit, capsys):
    """The tip response is linear in `gamma`: with a prior far wider than the data's, the posterior
    is the Gaussian of the fit's estimate and Gauss-Newton covariance, which the draws must recover
    within their Monte Carlo error."""
    pytest.importorskip("blackjax")
    from twfbip_cli.main import main as twfbip
    from sysid.uncertainty.rebuild import wald

    folder, log = clamped_fit["folder"], clamped_fit["log"]
    fit = json.loads(open(clamped_fit["result"]).read())
    labels = ["gamma[0]", "gamma[1]"]
    est, se, corr = wald(fit, labels)
    priors = [f"{k}~normal({float(m)!r},{float(100 * s)!r})" for k, m, s in zip(labels, est, se)]
    out = folder / "post.npz"
    rc = twfbip(["posterior", clamped_fit["result"], log, *sum((["--prior", p] for p in priors), []),
                 "--draws", "300", "--warmup", "100", "--chains", "4", "--seed", "1", "--out", str(out), "--quiet"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    summary = json.loads(out.with_suffix(".json").read_text())
    assert summary["divergences"] == 0 and summary["converged"], summary
    with np.load(out) as data:
        v = np.asarray(data["samples"])
    assert v.shape == (4 * 300, 2)
    ess = np.asarray([summary["ess"][k] for k in labels])
    assert np.all(ess > 200), ess
    # Mean: Monte Carlo error sd / sqrt(ESS); (co)variance: sqrt((s_ii s_jj + s_ij^2) / ESS).
    assert np.all(np.abs(v.mean(axis=0) - est) < 4 * se / np.sqrt(ess)), (v.mean(axis=0), est, se)
    cov = corr * np.outer(se, se)
    se_cov = np.sqrt((np.outer(se**2, se**2) + cov**2) / ess.min())
    assert np.all(np.abs(np.cov(v.T) - cov) < 4 * se_cov), (np.cov(v.T), cov)
