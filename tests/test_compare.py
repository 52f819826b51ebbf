"""`twfbip compare` and the residual analysis of `fit`, on logs made by another path than the fitter.

The logs are simulated with analytic inputs (`tj.LinearChirp`, `tj.Step`) at tight
tolerance on the clamped rig with the stepped basis at n = 2, sampled at 1 kHz (the
fitter reads the chirp's samples as a spline and the steps' as pchip: `auto`), with 1.5 % noise, and written with `sysid.data.logs.write_log`. One log is
fitted; `compare` runs the result on the other, made with steps instead of a chirp.
A fit with n = 1 misses the second mode (43 Hz), which the chirp drives: its
residuals are not white.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import twfbip_jax as tj
from sysid.data.logs import write_log
from twfbip_cli.main import main as twfbip

NOISE = 0.015
FS, T = 1000.0, 0.6
OUTPUTS = ("w1_tip", "acc2_tip")  # a deflection and one of the new sensors
TIGHT = tj.SolverOptions.from_names("tsit5", rtol=1e-9, atol=1e-13, max_steps=100_000)
MODEL = tj.Model(rig=tj.Clamped(), basis=tj.SteppedBasis())


def _truth():
    p0 = tj.Params.paper(2)
    return p0.replace(zeta=np.asarray(p0.zeta) * np.array([[1.4, 1.3], [1.5, 1.35]]),
                      gamma=np.asarray(p0.gamma) * np.array([0.8, 0.85]))


SIGMAS = {}  # the noise sigma of each output of each log written, by file name


def _make_log(path, signal, seed):
    t = np.arange(int(T * FS) + 1) / FS
    sim = tj.simulate(_truth(), signal, tj.NoMotor(), model=MODEL, options=TIGHT, ts=t)
    clean = np.asarray(tj.output_columns(sim, OUTPUTS))
    rng = np.random.default_rng(seed)
    sigma = NOISE * clean.std(axis=0)
    noisy = clean + rng.normal(size=clean.shape) * sigma
    SIGMAS[path.name] = dict(zip(OUTPUTS, sigma))
    piezo = np.asarray(jax.vmap(signal)(jnp.asarray(t)))
    write_log(path, t, {name: noisy[:, j] for j, name in enumerate(OUTPUTS)}, piezo=piezo)
    return str(path)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("compare")
    chirp = _make_log(folder / "chirp.csv", tj.LinearChirp(jnp.array([1.0, 0.8]), 2.0, 60.0, T), seed=3)
    # Held out: steps of other sizes at other times (between samples), not a sweep.
    steps = _make_log(folder / "steps.csv", tj.Step(jnp.array([1.5, -1.0]), 0.1005), seed=4)
    return folder, chirp, steps


def _fit(folder, log, modes, name, capsys, *extra):
    out, resid = folder / f"{name}.json", folder / f"{name}_resid.png"
    rc = twfbip(["fit", log, "--rig", "clamped", "--basis", "stepped", "--modes", str(modes), "--free", "zeta,gamma",
                 "--policy", "none", "--out", str(out), "--resid", str(resid), "--quiet", *extra])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    return json.loads(out.read_text()), resid, cap


def test_fit_right_model_residuals_are_white_and_compare_generalises(logs, capsys):
    folder, chirp, steps = logs
    data, resid_png, cap = _fit(folder, chirp, 2, "n2", capsys)
    ra = data["residual_analysis"]
    stats = [(o["output"], o["autocorrelation"]["statistic"], o["autocorrelation"]["threshold"],
              {k: (c["statistic"], c["threshold"]) for k, c in o["cross_correlation"].items()}) for o in ra["outputs"]]
    with capsys.disabled():
        print("\nright model (n = 2):", data["fit_percent"], stats)
    assert data["adequate"] is True and data["adequacy"]["reasons"] == [], data["adequacy"]
    assert ra["white"] and ra["independent"]
    assert "white and independent of the inputs" in cap.out and "warning" not in cap.err
    assert data["model"] == {"rig": "clamped", "basis": "stepped", "n_modes": 2, "motor_reaction": False,
                             "self_weight_stiffness": False}
    assert data["options"]["solver"] == "tsit5" and data["intersample"] == {"V1": "auto", "V2": "auto", "Va1": "auto", "Va2": "auto"} and data["motor_policy"] == "none"
    assert data["intersample_read"] == {"V1": "spline", "V2": "spline", "Va1": "spline", "Va2": "spline"}  # a chirp
    auto = ra["outputs"][0]["autocorrelation"]
    assert auto["lags"][0] == 0 and auto["values"][0] == pytest.approx(1.0) and len(auto["lags"]) == 26
    assert set(ra["outputs"][0]["cross_correlation"]) == {"V1", "V2"}
    assert resid_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    out_json, out_png = folder / "compare.json", folder / "compare.png"
    rc = twfbip(["compare", str(folder / "n2.json"), steps, "--out", str(out_json), "--plot", str(out_png),
                 "--resid", str(folder / "compare_resid.png"), "--quiet"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    result = json.loads(out_json.read_text())
    held_out = [(o["output"], o["autocorrelation"]["statistic"],
                 {k: c["statistic"] for k, c in o["cross_correlation"].items()}) for o in result["residual_analysis"]["outputs"]]
    with capsys.disabled():
        print("compare on the held-out step log:", result["fit_percent"], held_out, result["residual_analysis"]["summary"])
    assert set(result["fit_percent"]) == set(OUTPUTS)
    assert all(v > 90 for v in result["fit_percent"].values()), result["fit_percent"]
    assert result["adequate"] is True, result["adequate_reason"]
    assert "steps.csv" in cap.out and "w1_tip" in cap.out
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(folder.glob("*.tmp*"))
    # `--outputs` picks columns as `fit --outputs` does: the same simulation, one column scored.
    one = folder / "compare_one.json"
    assert twfbip(["compare", str(folder / "n2.json"), steps, "--outputs", "w1_tip", "--out", str(one), "--quiet"]) == 0
    capsys.readouterr()
    picked = json.loads(one.read_text())
    assert list(picked["fit_percent"]) == ["w1_tip"]
    assert picked["fit_percent"]["w1_tip"] == pytest.approx(result["fit_percent"]["w1_tip"], rel=1e-12)

    # Given sigmas set the standard errors as they are. Given at half the true noise, the
    # residuals are twice the sigma: the standard errors halve (with estimated sigmas they
    # come out at the true noise) and the fit is flagged, since those errors are too small.
    half = [f"--noise={name}={float(sigma) / 2!r}" for name, sigma in SIGMAS["chirp.csv"].items()]
    given, _, cap = _fit(folder, chirp, 2, "n2_given", capsys, *half)
    assert data["covariance_from"] == given["covariance_from"] == "noise sigmas"
    for name in ("zeta", "gamma"):
        ratio = np.asarray(given["stderr"][name], float) / np.asarray(data["stderr"][name], float)
        np.testing.assert_allclose(ratio, 0.5, rtol=0.1)
    noise = given["noise"][0]
    assert {n["source"] for n in noise.values()} == {"given"}
    assert all(1.8 < n["rms_ratio"] < 2.2 for n in noise.values()), noise
    assert given["adequate"] is False
    assert sum("times its given noise sigma" in r for r in given["adequacy"]["reasons"]) == 2
    assert "times its given noise sigma" in cap.err


def test_fit_with_too_few_modes_fails_whiteness(logs, capsys):
    folder, chirp, _ = logs
    # The missing mode leaves residuals 16 times the noise: at the default rtol 1e-6 the
    # adaptive solve's jitter hides the last steps' decrease and the fit stalls (the
    # error then says to tighten --rtol), so this fit runs at the tolerance it asks for.
    data, _, cap = _fit(folder, chirp, 1, "n1", capsys, "--rtol", "1e-9", "--atol", "1e-13")
    ra = data["residual_analysis"]
    stats = [(o["output"], o["autocorrelation"]["statistic"], o["autocorrelation"]["threshold"]) for o in ra["outputs"]]
    with capsys.disabled():
        print("\nwrong model (n = 1):", data["fit_percent"], stats, data["adequacy"]["reasons"])
    assert data["adequate"] is False
    assert any("not white" in reason for reason in data["adequacy"]["reasons"])
    assert not ra["white"]
    assert "FAILED" in cap.out
    warnings = [line for line in cap.err.splitlines() if "warning" in line]
    assert warnings and all(w.startswith("twfbip fit: warning: inadequate fit: ") for w in warnings), warnings
    assert sum("residual analysis: FAILED" in w for w in warnings) == 1


# --- bad input: one line, exit 2, before any simulation -------------------------------------

def _result_file(path, **changes):
    data = {
        "model": {"rig": "clamped", "basis": "stepped", "n_modes": 2, "motor_reaction": False,
                  "self_weight_stiffness": False},
        "options": {"solver": "tsit5", "rtol": 1e-6, "atol": 1e-10, "max_steps": 100000},
        "intersample": {"V1": "pchip", "V2": "pchip"}, "motor_policy": "none", "params": tj.Params.paper(2).to_dict(),
    }
    for key, value in changes.items():
        if value is None:
            data.pop(key)
        else:
            data[key] = value
    path.write_text(json.dumps(data))
    return str(path)


@pytest.mark.parametrize(
    "case, words",
    [
        ("missing_result", ["no-such.json", "no such file"]),
        ("not_json", ["bad.json", "not a valid JSON"]),
        ("no_model", ["old.json", "'model'", "refit"]),
        ("bad_rig", ["'model'", "shaker"]),
        ("bad_params", ["'params'", "m_w"]),
        ("missing_log", ["no-log.csv", "no such file"]),
        ("other_rig", ["robot.csv", "theta1", "clamped"]),
        ("nan_estimate", ["nan.json", "'estimates'", "zeta[1,0]", "not a finite number"]),
        ("null_estimate", ["null.json", "'estimates'", "gamma[1]", "not a finite number"]),
        ("inadmissible_estimate", ["neg.json", "'estimates'", "zeta[0,1]", "-0.01"]),
        ("other_modes", ["modal.csv", "3 modes", "fitted with 2"]),
        ("unknown_output", ["--outputs", "'w3_tip'"]),
        ("missing_output", ["log.csv", "'acc1_tip'"]),
    ],
)
def test_compare_bad_input_exits_2_with_one_line(case, words, tmp_path, capsys):
    good = _result_file(tmp_path / "result.json")
    t = np.linspace(0, 0.1, 11)
    log = tmp_path / "log.csv"
    write_log(log, t, {"w1_tip": np.zeros_like(t)}, piezo=np.zeros((11, 2)))
    robot = tmp_path / "robot.csv"
    write_log(robot, t, {"theta1": np.zeros_like(t), "w1_tip": np.zeros_like(t)}, piezo=np.zeros((11, 2)))
    (tmp_path / "bad.json").write_text("{not json")
    modal = tmp_path / "modal.csv"
    (modal).write_text("t,V1,w1_tip,q1_1,q1_2,q1_3\n" + "".join(f"{x},0,0,0,0,0\n" for x in t))
    zeta = np.asarray(tj.Params.paper(2).zeta)
    mask = {"zeta": [[True, True], [True, True]], "gamma": [True, True]}
    def estimates(name, **values):
        est = {"zeta": zeta.tolist(), "gamma": np.asarray(tj.Params.paper(2).gamma).tolist()}
        for key, (index, v) in values.items():
            a = np.asarray(est[key], dtype=object)
            a[index] = v
            est[key] = a.tolist()
        return _result_file(tmp_path / name, estimates=est, free_mask=mask)
    argv = {
        "missing_result": [str(tmp_path / "no-such.json"), str(log)],
        "not_json": [str(tmp_path / "bad.json"), str(log)],
        "no_model": [_result_file(tmp_path / "old.json", model=None), str(log)],
        "bad_rig": [_result_file(tmp_path / "rig.json", model={"rig": "shaker", "basis": "stepped", "n_modes": 2,
                                                              "motor_reaction": False, "self_weight_stiffness": False}),
                    str(log)],
        "bad_params": [_result_file(tmp_path / "p.json", params={**tj.Params.paper(2).to_dict(), "m_w": -1.0}), str(log)],
        "missing_log": [good, str(tmp_path / "no-log.csv")],
        "other_rig": [good, str(robot)],
        "nan_estimate": [estimates("nan.json", zeta=((1, 0), float("nan"))), str(log)],
        "null_estimate": [estimates("null.json", gamma=((1,), None)), str(log)],
        "inadmissible_estimate": [estimates("neg.json", zeta=((0, 1), -0.01)), str(log)],
        "other_modes": [good, str(modal)],
        "unknown_output": [good, str(log), "--outputs", "w3_tip"],
        "missing_output": [good, str(log), "--outputs", "acc1_tip"],
    }[case]
    assert twfbip(["compare", *argv]) == 2
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1, cap.err
    assert lines[0].startswith("twfbip compare")
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert cap.out == ""


def test_compare_simulates_the_estimates_of_the_result(tmp_path):
    """The model `compare` simulates has the file's estimates where `free_mask` marks them,
    its `params` elsewhere (a result file whose `params` were left at the defaults)."""
    from sysid.problem.fitted import FittedModel

    p0 = tj.Params.paper(2)
    zeta = np.asarray(p0.zeta) * np.array([[1.4, 1.0], [1.0, 1.0]])
    path = _result_file(tmp_path / "r.json", estimates={"zeta": zeta.tolist(), "K_t": 0.5},
                        free_mask={"zeta": [[True, False], [False, False]], "K_t": False})
    fitted = FittedModel.load(path)
    np.testing.assert_array_equal(np.asarray(fitted.params.zeta), np.where([[True, False], [False, False]], zeta, p0.zeta))
    assert float(fitted.params.K_t) == float(p0.K_t)  # not free: the recorded params' value


def test_compare_usage_errors(tmp_path, capsys):
    good = _result_file(tmp_path / "result.json")
    assert twfbip(["compare", good]) == 2  # no log
    assert twfbip(["compare", good, "x.csv", "--plot", str(tmp_path / "fig.bmp")]) == 2
    assert twfbip(["compare", good, "x.csv", "--out", "/no/such/folder/c.json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("twfbip compare") for line in err)
    assert "fig.bmp" in err[1] and "folder" in err[2]
