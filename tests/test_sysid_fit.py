"""System identification on synthetic logs made by the project's own simulator.

Known parameters away from the paper defaults, 1.5 % noise, fits started from the
defaults: the clamped rig recovers all damping ratios and piezo gains, the robot
the identifiable motor combination, with `K_t, R_a` flagged as not separable; the
reported standard errors agree with the scatter over repeated noise draws; the CLI
writes its JSON and plot. Compiled functions are shared through module fixtures
(one Levenberg-Marquardt compile per rig).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import twfbip_jax as tj
from sysid.problem.experiment import Experiment
from sysid.problem.free import build_free
from sysid.results.identifiability import analyse
from sysid.solvers.lm import ForwardJacobian, Status, levenberg_marquardt, solve
from sysid.data.logs import Log, LogError, write_log
from sysid.solvers.multistart import best_index
from sysid.solvers.progress import Progress
from sysid.problem.noise import fit_noise
from sysid.problem.residuals import Problem
from sysid.results.result import fit_percent, summarize
from sysid.solvers.registry import run_solver

NOISE = 0.015  # of each output's standard deviation
# The "real" system: far tighter than the fit's tolerances.
TIGHT = tj.SolverOptions.from_names("tsit5", rtol=1e-9, atol=1e-13, max_steps=100_000)
RIGS = {"clamped": tj.Model(rig=tj.Clamped()), "robot": tj.Model(), "planar": tj.Model(rig=tj.Planar())}


def main(argv):
    """`twfbip fit ARGV`."""
    from twfbip_cli.main import main as twfbip

    return twfbip(["fit", *argv])


def synthetic(path, t, piezo, motor, outputs, rig, truth, seed, missing=0.0):
    """Simulate `truth` through the same input interpolation the fit uses; add noise."""
    blank = Log(path, t, piezo, motor, {name: np.zeros_like(t) for name in outputs})
    sim = Experiment(blank, model=RIGS[rig], options=TIGHT).simulate(truth, check=True, fields=tj.fields_for(outputs))
    from twfbip_jax.structure.outputs import output_columns

    clean = np.asarray(output_columns(sim, tuple(outputs)))
    rng = np.random.default_rng(seed)
    sigma = NOISE * clean.std(axis=0)
    measured = clean + rng.normal(size=clean.shape) * sigma
    if missing:
        measured[rng.random(clean.shape) < missing] = np.nan
    log = Log(path, t, piezo, motor, {name: measured[:, j] for j, name in enumerate(outputs)})
    return log, clean, sigma


def within(result, label, true_value, n_se=3.0, rel=0.10):
    est, se = result.estimate(label), result.standard_error(label)
    assert np.isfinite(se) and se > 0, (label, se)
    assert abs(est - true_value) < n_se * se, f"{label}: {est} vs truth {true_value}, stderr {se}"
    assert abs(est / true_value - 1) < rel, f"{label}: {est} vs truth {true_value}"


# --- clamped rig: zeta (all four) and gamma (both) ------------------------------------------

CLAMPED_T, CLAMPED_FS = 1.0, 300.0


@pytest.fixture(scope="module")
def clamped():
    p0 = tj.Params.paper(2)
    truth = p0.replace(
        zeta=np.asarray(p0.zeta) * np.array([[1.4, 1.3], [1.5, 1.35]]),
        gamma=np.asarray(p0.gamma) * np.array([0.8, 0.85]),
    )
    t = np.arange(int(CLAMPED_T * CLAMPED_FS) + 1) / CLAMPED_FS
    # A 2-60 Hz chirp passes both clamped modes (7.0 and 42.9 Hz at the defaults).
    chirp = np.asarray(jax.vmap(tj.LinearChirp(1.0, 2.0, 60.0, CLAMPED_T))(jnp.asarray(t)))
    piezo = np.stack([chirp[:, 0], 0.8 * chirp[:, 1]], axis=1)
    log, clean, sigma = synthetic("clamped.csv", t, piezo, None, ("w1_tip", "w2_tip"), "clamped", truth, 1, missing=0.03)
    exp = Experiment(log, model=RIGS["clamped"])
    free = build_free("zeta,gamma", [exp])
    # Weighted by the noise model, as `twfbip fit` does (sigmas re-estimated until settled).
    problem, out, _ = fit_noise(Problem.build([exp], free), [exp], np.zeros((1, len(free))), levenberg_marquardt)
    result = summarize(problem, [exp], out, noise_model=True)
    true_values = np.concatenate([np.asarray(truth.zeta).ravel(), np.asarray(truth.gamma)])
    return dict(truth=true_values, result=result, problem=problem, out=out, clean=clean, sigma=sigma, log=log)


def test_clamped_recovers_damping_and_piezo_gain(clamped):
    result = clamped["result"]
    assert result.converged, result.message
    assert result.labels == ["zeta[0,0]", "zeta[0,1]", "zeta[1,0]", "zeta[1,1]", "gamma[0]", "gamma[1]"]
    assert result.identifiability.status == "ok"
    for label, true_value in zip(result.labels, clamped["truth"]):
        within(result, label, true_value)
    # The defaults are 30-50 % off for zeta, 15-20 % for gamma: the fit moved them.
    defaults = tj.Params.paper(2)
    start = np.concatenate([np.asarray(defaults.zeta).ravel(), np.asarray(defaults.gamma)])
    assert np.all(np.abs(result.values - clamped["truth"]) < 0.2 * np.abs(start - clamped["truth"]))
    assert all(v > 95 for v in result.fit_percent.values()), result.fit_percent
    # Residuals in units of each output's noise sigma (the noise model's ML estimate):
    # their variance is m / (m - p), about 1 (it was NOISE^2 when outputs were scaled by their spread).
    assert result.residual_variance == pytest.approx(1.0, rel=0.05)
    assert result.iterations <= 20


def test_clamped_stderr_agrees_with_monte_carlo(clamped):
    """New noise on the same true response, refitted with the same compiled solver."""
    problem, result = clamped["problem"], clamped["result"]
    data = problem.experiments[0]
    mask = np.asarray(data.mask)
    rng = np.random.default_rng(12345)
    estimates = []
    for _ in range(12):
        noisy = clamped["clean"] + rng.normal(size=clamped["clean"].shape) * clamped["sigma"]
        measured = jnp.asarray(np.where(mask, noisy, 0.0))
        draw = eqx.tree_at(lambda p: p.experiments[0].measured, problem, measured)
        out = levenberg_marquardt(draw, clamped["out"].z[None])
        assert out.converged, out.message
        estimates.append(np.asarray(draw.free.values(jnp.asarray(out.z))))
    estimates = np.array(estimates)
    spread = estimates.std(axis=0, ddof=1)
    ratio = spread / result.stderr
    assert np.all((ratio > 0.5) & (ratio < 2.0)), dict(zip(result.labels, ratio))
    # No bias beyond the Monte Carlo's own uncertainty.
    bias = (estimates.mean(axis=0) - clamped["truth"]) / (result.stderr / np.sqrt(len(estimates)))
    assert np.all(np.abs(bias) < 4.0), dict(zip(result.labels, bias))


@pytest.fixture(scope="module")
def clamped_cli(clamped, tmp_path_factory):
    """`twfbip fit` on the clamped log written as CSV: its exit status, stdout and files."""
    log = clamped["log"]
    folder = tmp_path_factory.mktemp("clamped_cli")
    path = str(folder / "clamped.csv")
    write_log(path, log.t, log.outputs, piezo=log.piezo)
    out_json, out_png = folder / "result.json", folder / "fit.png"
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        rc = main([path, "--rig", "clamped", "--free", "zeta,gamma", "--out", str(out_json), "--plot", str(out_png),
                   "--quiet"])
    return dict(rc=rc, out=stdout.getvalue(), err=stderr.getvalue(), json=out_json, png=out_png, folder=folder)


def test_cli_round_trip_writes_result_and_plot(clamped, clamped_cli):
    assert clamped_cli["rc"] == 0, clamped_cli["err"]
    assert "zeta[1,1]" in clamped_cli["out"]
    out_json, out_png = clamped_cli["json"], clamped_cli["png"]
    data = json.loads(out_json.read_text())
    for key in ("estimates", "stderr", "ci95", "fit_percent", "cost", "iterations", "converged", "message"):
        assert key in data
    assert data["converged"] is True and data["status"] == "converged"
    assert np.shape(data["estimates"]["zeta"]) == (2, 2) and np.shape(data["estimates"]["gamma"]) == (2,)
    assert np.shape(data["stderr"]["zeta"]) == (2, 2) and np.shape(data["ci95"]["zeta"]) == (2, 2, 2)
    assert data["free_mask"]["zeta"] == [[True, True], [True, True]]
    assert set(data["fit_percent"]) == {"w1_tip", "w2_tip"}
    # Same data, same compiled solver: the API's numbers.
    np.testing.assert_allclose(np.ravel(data["estimates"]["zeta"]), clamped["result"].values[:4], rtol=1e-9)
    np.testing.assert_allclose(np.ravel(data["stderr"]["gamma"]), clamped["result"].stderr[4:], rtol=1e-6)
    lo, hi = np.asarray(data["ci95"]["gamma"]).T
    assert np.all(lo < data["estimates"]["gamma"]) and np.all(np.asarray(data["estimates"]["gamma"]) < hi)
    assert data["params"]["K_t"] == pytest.approx(0.02)  # fixed parameters are reported as used
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(clamped_cli["folder"].glob("*.tmp*"))


def test_library_fit_on_arrays_equals_the_cli(clamped, clamped_cli):
    """`sysid.fit` on the log held as arrays gives what `twfbip fit` wrote for it as CSV."""
    import sysid

    log = clamped["log"]
    arrays = Log.from_arrays(t=log.t, inputs={"V1": log.piezo[:, 0], "V2": log.piezo[:, 1]}, outputs=log.outputs)
    result = sysid.fit([arrays], "zeta,gamma", sysid.FitSettings(model=RIGS["clamped"]))
    data = json.loads(clamped_cli["json"].read_text())
    np.testing.assert_allclose(np.ravel(data["estimates"]["zeta"]), result.values[:4], rtol=1e-10, atol=0)
    np.testing.assert_allclose(data["estimates"]["gamma"], result.values[4:], rtol=1e-10, atol=0)
    np.testing.assert_allclose(np.ravel(data["stderr"]["zeta"]), result.stderr[:4], rtol=1e-8)
    mine = result.to_json()
    assert mine["status"] == data["status"] == "converged"
    # Every noise-model round is reported, and the iterations are their total.
    rounds = data["rounds"]
    assert len(rounds) == len(data["iterations_per_round"]) >= 2
    assert [r["iterations"] for r in rounds] == data["iterations_per_round"] == [r["iterations"] for r in mine["rounds"]]
    assert data["iterations"] == data["iterations_total"] == sum(r["iterations"] for r in rounds)
    assert rounds[-1]["cost"] == pytest.approx(data["cost"], rel=1e-12)
    assert all(r["status"] == "converged" for r in rounds)
    assert data["steps"][0]["kind"] == "exact" and mine["steps"] == data["steps"]


def test_log_from_arrays_is_checked_as_a_file_is():
    t = np.arange(20) / 100.0
    with pytest.raises(LogError, match=r"sample 5, column 't'.*strictly increasing"):
        Log.from_arrays(t=np.r_[t[:5], t[4], t[6:]], outputs={"w1_tip": np.zeros(20)})
    with pytest.raises(LogError, match=r"column 'w1_tip'.*physical range"):
        Log.from_arrays(t=t, outputs={"w1_tip": np.full(20, 40.0)})  # millimetres
    with pytest.raises(LogError, match=r"unknown output column 'w1'"):
        Log.from_arrays(t=t, outputs={"w1": np.zeros(20)})
    with pytest.raises(LogError, match=r"column 'V1' has 19 samples"):
        Log.from_arrays(t=t, inputs={"V1": np.zeros(19)}, outputs={"w1_tip": np.zeros(20)})
    with pytest.raises(LogError, match=r"sample 3, column 'V2'.*finite"):
        Log.from_arrays(t=t, inputs={"V2": np.where(np.arange(20) == 3, np.nan, 0.0)}, outputs={"w1_tip": np.zeros(20)})
    ms = np.arange(200) * 1.0  # t in milliseconds
    with pytest.raises(LogError, match=r"column 't'.*milliseconds"):
        Log.from_arrays(t=ms, outputs={"w1_tip": np.zeros(200)})
    assert len(Log.from_arrays(t=ms, outputs={"w1_tip": np.zeros(200)}, allow_slow_sampling=True)) == 200
    with pytest.raises(LogError, match=r"raw: sample 1, column 't'.*strictly increasing"):
        Log("raw", t[::-1], np.zeros((20, 2)), None, {"w1_tip": np.zeros(20)})  # the constructor checks too


def test_log_from_dataframe_reads_a_frame_like_a_file(tmp_path):
    class Frame:  # what `from_dataframe` needs of a pandas DataFrame
        def __init__(self, columns):
            self._c = columns
            self.columns = list(columns)

        def __getitem__(self, name):
            return type("Series", (), {"to_numpy": lambda _, dtype=None: np.asarray(self._c[name], dtype)})()

    t = np.arange(20) / 100.0
    w = 1e-5 * np.sin(t)
    w[4] = np.nan
    path = str(tmp_path / "log.csv")
    write_log(path, t, {"w1_tip": w, "theta1": 0 * t}, piezo=np.stack([t, 0 * t], axis=1))
    from sysid.data.logs import load_log

    from_file = load_log(path, ("w1_tip",))
    frame = Log.from_dataframe(Frame({"t": t, "V1": t, "V2": 0 * t, "w1_tip": w, "theta1": 0 * t}), fitted=("w1_tip",))
    np.testing.assert_array_equal(frame.t, from_file.t)
    np.testing.assert_array_equal(frame.piezo, from_file.piezo)
    np.testing.assert_array_equal(frame.outputs["w1_tip"], from_file.outputs["w1_tip"])
    assert frame.output_names == from_file.output_names and frame.ignored == ("theta1",)
    with pytest.raises(LogError, match="unknown column 'w9'"):
        Log.from_dataframe(Frame({"t": t, "w9": t}))
    # The lab's own columns beside the log's, as a file's, once the fitted outputs are named.
    extra = Log.from_dataframe(Frame({"t": t, "V1": t, "w1_tip": w, "sample": np.arange(20)}), fitted=("w1_tip",))
    assert extra.ignored == ("sample",)
    np.testing.assert_array_equal(extra.outputs["w1_tip"], from_file.outputs["w1_tip"])


def test_cli_failed_fit_writes_nothing(clamped, tmp_path, capsys):
    log = clamped["log"]
    path = str(tmp_path / "clamped.csv")
    write_log(path, log.t, log.outputs, piezo=log.piezo)
    out_json = tmp_path / "result.json"
    rc = main([path, "--rig", "clamped", "--free", "zeta,gamma", "--max-iterations", "1", "--out", str(out_json), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "did not converge" in err and "max_steps = 1" in err
    assert not out_json.exists()


# --- robot: motor constants -----------------------------------------------------------------

ROBOT_T, ROBOT_FS = 1.0, 200.0
ROBOT_TRUTH = dict(K_t=0.026, R_a=4.0, K_B=0.024)  # defaults 0.02, 5, 0.02


@pytest.fixture(scope="module")
def robot():
    truth = tj.Params.paper(2).replace(**ROBOT_TRUTH)
    t = np.arange(int(ROBOT_T * ROBOT_FS) + 1) / ROBOT_FS
    motor = np.stack([1.5 * (t >= 0.1) + 0.5 * np.sin(2 * np.pi * 3 * t), 1.0 * (t >= 0.1) - 0.5 * np.sin(2 * np.pi * 2 * t)], axis=1)
    piezo = np.stack([np.where(t >= 0.05, 1.0, 0.0), np.where(t >= 0.05, 0.8, 0.0)], axis=1)
    log, _, _ = synthetic("robot.csv", t, piezo, motor, ("X", "phi", "theta1", "theta2"), "robot", truth, 2)
    exp = Experiment(log, model=RIGS["robot"])
    free = build_free("K_t,K_B,R_a", [exp])
    problem, out, _ = fit_noise(Problem.build([exp], free), [exp], np.zeros((1, len(free))), levenberg_marquardt)
    return summarize(problem, [exp], out, noise_model=True)


def test_robot_rank_deficiency_of_K_t_with_R_a(robot):
    """Without a current output, the motion sees K_t/R_a and K_t K_B/R_a only."""
    assert robot.converged, robot.message
    ident = robot.identifiability
    assert ident.status == "rank_deficient"
    assert ident.rank == 2
    assert sorted(ident.unidentifiable) == ["K_t", "R_a"]
    assert "K_t" in ident.note and "R_a" in ident.note and "K_t/R_a" in ident.note
    assert np.isnan(robot.standard_error("K_t")) and np.isnan(robot.standard_error("R_a"))
    data = robot.to_json()
    assert data["stderr"]["K_t"] is None and data["ci95"]["R_a"] is None
    assert data["identifiability"]["combinations"][0]["expression"] == "K_t/R_a"


def test_robot_recovers_identifiable_motor_combinations(robot):
    (combo,) = robot.identifiability.combinations
    assert combo.exponents == {"K_t": 1.0, "R_a": -1.0}
    true_ratio = ROBOT_TRUTH["K_t"] / ROBOT_TRUTH["R_a"]
    assert abs(combo.estimate - true_ratio) < 3 * combo.stderr, (combo.estimate, combo.stderr)
    assert abs(combo.estimate / true_ratio - 1) < 0.10
    # K_B is separate from the null direction: with K_t/R_a it gives K_t K_B/R_a.
    within(robot, "K_B", ROBOT_TRUTH["K_B"])
    assert all(v > 95 for v in robot.fit_percent.values()), robot.fit_percent


# --- the statistics, without a simulation -----------------------------------------------------

def test_analyse_matches_gauss_newton_covariance():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(200, 3))
    r = rng.normal(size=200) * 0.1
    values = np.array([2.0, -0.5, 3.0])
    dz = np.array([1.0, 1.0, 2.0])  # d value / d z
    stderr, corr, ident, variance = analyse(J, r, 200, values, dz, ["a", "b", "c"])
    J_theta = J / dz
    cov = np.sum(r**2) / (200 - 3) * np.linalg.inv(J_theta.T @ J_theta)
    np.testing.assert_allclose(stderr, np.sqrt(np.diag(cov)), rtol=1e-10)
    np.testing.assert_allclose(corr, cov / np.outer(np.sqrt(np.diag(cov)), np.sqrt(np.diag(cov))), atol=1e-12)
    assert ident.status == "ok" and ident.rank == 3


def test_analyse_with_noise_sigmas_is_not_rescaled():
    # Residuals already divided by the noise model's sigmas: the covariance is (J^T J)^-1
    # whatever their size; the residual variance is still reported.
    rng = np.random.default_rng(2)
    J = rng.normal(size=(200, 2))
    r = rng.normal(size=200) * 3.0
    values, dz = np.array([1.0, 2.0]), np.array([1.0, 0.5])
    stderr, _, _, variance = analyse(J, r, 200, values, dz, ["a", "b"], scale_by_residuals=False)
    J_theta = J / dz
    np.testing.assert_allclose(stderr, np.sqrt(np.diag(np.linalg.inv(J_theta.T @ J_theta))), rtol=1e-10)
    assert variance == pytest.approx(np.sum(r**2) / 198)
    scaled, _, _, _ = analyse(J, r, 200, values, dz, ["a", "b"])
    np.testing.assert_allclose(scaled, stderr * np.sqrt(variance), rtol=1e-10)


def test_adequacy_flags_residuals_larger_than_a_given_sigma():
    from types import SimpleNamespace

    from sysid.results.adequacy import residuals_exceed_given_noise

    def result(ratio, source, samples=600):
        noise = {"w1_tip": {"sigma": 1e-6, "unit": "m", "source": source, "rms_ratio": ratio, "samples": samples}}
        return SimpleNamespace(extra={"noise": [noise]})

    # 1 + 4 sqrt(2/600) = 1.23 in r^2: an RMS ratio of 1.1 (1.21) passes, 1.12 (1.25) fails.
    assert residuals_exceed_given_noise(result(1.1, "given")) == []
    (reason,) = residuals_exceed_given_noise(result(1.12, "given"))
    assert "w1_tip" in reason and "1.12 times its given noise sigma" in reason
    assert residuals_exceed_given_noise(result(5.0, "estimated")) == []


def test_analyse_names_the_parameters_of_a_null_direction():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(2, 300))
    # Log-parametrised K_t, R_a (d value/dz = value) entering only as K_t/R_a; K_B apart.
    values = np.array([0.02, 5.0, 0.03])
    J = np.stack([a, -a, b], axis=1)
    stderr, corr, ident, _ = analyse(J, rng.normal(size=300) * 0.01, 300, values, values, ["K_t", "R_a", "K_B"])
    assert ident.status == "rank_deficient" and ident.rank == 2
    assert ident.unidentifiable == ["K_t", "R_a"]
    assert np.isnan(stderr[:2]).all() and np.isfinite(stderr[2])
    (combo,) = ident.combinations
    assert combo.expression == "K_t/R_a" and combo.estimate == pytest.approx(0.004)


def test_fit_percent_is_matlab_compare():
    y = np.array([1.0, 2.0, 3.0, np.nan, 5.0])
    assert fit_percent(y, y) == pytest.approx(100.0)
    assert fit_percent(y, np.full(5, np.nanmean(y))) == pytest.approx(0.0)
    y_hat = y + np.array([0.1, -0.1, 0.1, 0.0, -0.1])
    expected = 100 * (1 - np.sqrt(4 * 0.01) / np.linalg.norm(y[[0, 1, 2, 4]] - np.nanmean(y)))
    assert fit_percent(y, y_hat) == pytest.approx(expected)


def test_analyse_gives_sums_for_values_not_in_log_space():
    """Two piezo gains driven by one voltage (planar rig): only their sum is seen."""
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(2, 300))
    values = np.array([6e-5, 5e-5, 0.01])
    scale = np.array([6e-5, 5e-5, 0.01])  # Real constraint: z in units of the start value
    # d r / d theta_j equal for both gains: d r / d z_j = a * scale_j.
    J = np.stack([a * scale[0], a * scale[1], b], axis=1)
    _, _, ident, _ = analyse(J, rng.normal(size=300) * 0.01, 300, values, scale, ["gamma[0]", "gamma[1]", "k_theta"],
                             log_space=[False, False, True])
    (combo,) = ident.combinations
    assert combo.kind == "sum" and combo.expression == "gamma[0] + gamma[1]"
    assert combo.estimate == pytest.approx(1.1e-4)


# --- the solvers: status, progress, multi-start, Adam -------------------------------------------

class Recorder(Progress):
    """A progress display that keeps what it was shown."""

    def __init__(self):
        super().__init__()
        self.shown = []

    def show(self, step, text):
        self.shown.append((step, text))


def test_status_is_an_int_enum_with_its_messages():
    assert [int(s) for s in Status] == [0, 1, 2, 3, 4]
    assert [s.name for s in Status] == ["RUNNING", "CONVERGED", "MAX_STEPS", "STALLED", "FAILED"]
    assert Status(2) is Status.MAX_STEPS and Status.CONVERGED == 1
    assert Status.MAX_STEPS.message(tol=0.1, max_steps=7, distance=3.21) == (
        "max_steps = 7 reached before converging (Gauss-Newton step 3.21 standard errors)")
    assert Status.CONVERGED.message(tol=0.1, max_steps=7, distance=0.012) == (
        "converged: the Gauss-Newton step from the estimate is below 0.1 standard errors (0.012)")
    assert Status.STALLED.message(tol=0.5, max_steps=7, distance=2.0).startswith("stalled: no step lowers the cost")
    assert "above 0.5 standard errors (Gauss-Newton step 2 standard errors)" in Status.STALLED.message(
        tol=0.5, max_steps=7, distance=2.0)
    assert Status.FAILED.message(tol=0.1, max_steps=7, distance=np.nan).startswith("the simulation fails")


def _decay(z, data):
    """A two-parameter exponential decay, log-parametrised: residuals against `data`."""
    t, y = data
    return jnp.exp(z[0]) * jnp.exp(-jnp.exp(z[1]) * t) - y


def test_generic_solve_statuses_and_progress_without_recompiling():
    rng = np.random.default_rng(3)
    t = jnp.linspace(0.0, 3.0, 200)
    y = 2.0 * jnp.exp(-1.5 * t) + 0.01 * jnp.asarray(rng.normal(size=200))
    traces = []

    def residuals(z, data):
        traces.append(1)  # Python runs only while jax traces
        return _decay(z, data)

    linearise = ForwardJacobian(residuals)
    kw = dict(n_samples=200)
    sol = solve(linearise, jnp.zeros((1, 2)), (t, y), **kw)
    assert sol.statuses() == [Status.CONVERGED]
    np.testing.assert_allclose(np.exp(sol.z[0]), [2.0, 1.5], rtol=0.03)
    n_traced = len(traces)
    # Progress on, another step limit, another progress object: the same compiled loop.
    recorder = Recorder()
    again = solve(ForwardJacobian(residuals), jnp.zeros((1, 2)), (t, y), progress=recorder, max_steps=1, **kw)
    assert len(traces) == n_traced
    assert again.statuses() == [Status.MAX_STEPS] and int(again.steps[0]) == 1
    assert [s for s, _ in recorder.shown] == [1] and "Gauss-Newton step" in recorder.shown[0][1]
    assert not recorder.running  # closed again
    # Non-finite residuals at the start: FAILED, with no step taken.
    failed = solve(ForwardJacobian(lambda z, d: _decay(z, d) / 0.0 * 0.0), jnp.zeros((1, 2)), (t, y), **kw)
    assert failed.statuses() == [Status.FAILED] and int(failed.steps[0]) == 0


def test_best_index_prefers_converged_then_lowest_cost():
    cost = np.array([1.0, 2.0, 0.5, np.nan])
    assert best_index(cost, np.array([False, True, False, False])) == 1
    assert best_index(cost, np.array([True, True, False, False])) == 0
    assert best_index(cost, np.zeros(4, bool)) == 2


def test_lm_progress_reuses_the_compiled_solver(clamped):
    """A second fit, progress on, another max_steps: nothing large compiles."""
    compiles = []

    def listen(event, seconds, **_):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(seconds)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        recorder = Recorder()
        out = levenberg_marquardt(clamped["problem"], np.zeros((1, 6)), progress=recorder, max_steps=1)
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert max(compiles, default=0.0) < 5.0, compiles  # compiling the solver takes tens of seconds
    assert not out.converged and out.message.startswith("max_steps = 1 reached before converging")
    assert out.iterations == 1 and recorder.shown and recorder.shown[-1][0] == 1


def test_adam_multistart_keeps_the_converged_start(clamped):
    """Two Adam starts as one batch: far off, and at the optimum; the second is kept."""
    best = clamped["out"]
    z0 = np.stack([best.z + 1.0, best.z])
    # A rate so small that the start at the optimum settles within two short chunks.
    out = run_solver(clamped["problem"], z0, "adam", learning_rate=1e-6, max_steps=10, chunk=5)
    assert out.solver == "adam" and out.best_start == 1, out.message
    assert out.converged, out.message
    assert len(out.start_costs) == 2 and out.start_costs[1] < out.start_costs[0]
    assert out.cost == pytest.approx(best.cost, rel=1e-3)
    assert out.iterations == 10


def test_library_errors_name_the_data_not_the_options():
    """`sysid.fit` refuses bad input before anything compiles, in the data's words (no CLI flags)."""
    import sysid
    from sysid.problem.free import FreeParameterError
    from sysid.shooting.multiple import ShootingError

    t = np.arange(200) / 200.0
    log = Log.from_arrays(t=t, inputs={"Va1": 0 * t, "Va2": 0 * t}, outputs={"theta1": 0.05 + 0 * t, "X": 0 * t})
    robot = sysid.FitSettings(model=RIGS["robot"], n_modes=1)
    with pytest.raises(sysid.StartStateError) as err:
        sysid.fit([log], "K_t", robot)
    assert [m.name for m in err.value.mismatches] == ["theta1"] and err.value.mismatches[0].logged == pytest.approx(0.05)
    assert "y0.theta1" in str(err.value) and "--" not in str(err.value)
    with pytest.raises(FreeParameterError) as err:
        sysid.fit([log], "K_t", dataclasses.replace(robot, init={"K_B": 0.1}))
    assert err.value.init == "K_B" and str(err.value).startswith("initial guess K_B: K_B is not free")
    assert "--" not in str(err.value)
    with pytest.raises(ShootingError) as err:
        sysid.fit([log], "K_t", dataclasses.replace(robot, shooting=sysid.ShootingSettings(0.004)))
    assert err.value.reason == "segment" and "--" not in str(err.value)
    with pytest.raises(sysid.ExperimentError, match="noise of 'w1_tip'"):
        sysid.fit([log], "K_t", dataclasses.replace(robot, noise={"w1_tip": 1e-6}))
