"""The `twfbip` command-line contract (run in-process to share compiled functions)."""

import csv
import io
import json

import numpy as np
import pytest

import twfbip_jax as tj
from twfbip_cli.main import main

FIRST_COLUMNS = ["t", "X", "Y", "phi", "theta1", "theta2", "w1_tip", "w2_tip", "Fs"]


def _rows(text):
    rows = list(csv.reader(io.StringIO(text)))
    return rows[0], np.array(rows[1:], dtype=float)


def test_simulate_csv_contract(tmp_path, capsys, straight_run):
    out = tmp_path / "straight.csv"
    # Same static structure as the conftest straight run: no new compile.
    assert main(["simulate", "--scenario", "straight", "--t1", "2", "--samples", "101",
                 "--rtol", "1e-10", "--atol", "1e-12", "--out", str(out)]) == 0
    header, data = _rows(out.read_text())
    assert header[:9] == FIRST_COLUMNS
    assert {"V1", "V2", "Va1", "Va2", "i1", "i2", "energy"} <= set(header)
    assert data.shape[0] == 101
    np.testing.assert_allclose(data[:, 0], np.linspace(0, 2, 101), rtol=0, atol=1e-15)
    np.testing.assert_allclose(data[:, header.index("w1_tip")], straight_run.tip_deflection[:, 0], rtol=1e-12, atol=1e-20)
    np.testing.assert_allclose(data[:, header.index("V1")], 1.0)
    # Cosmetics: no negative zeros, grid times as the grid formula gives them (0.02, not 0.020000000000000004).
    text = out.read_text()
    assert ",-0.0," not in text and ",-0.0\n" not in text
    times = [line.split(",", 1)[0] for line in text.splitlines()[1:]]
    assert times[:3] == ["0", "0.02", "0.04"] and all(len(t) <= 6 for t in times)
    # Without --out the CSV goes to standard output.
    assert main(["simulate", "--scenario", "straight", "--t1", "2", "--samples", "101",
                 "--rtol", "1e-10", "--atol", "1e-12"]) == 0
    assert capsys.readouterr().out == out.read_text()


def test_simulate_set_and_init(capsys):
    assert main(["simulate", "--scenario", "rest", "--rig", "clamped", "--t1", "0.2", "--samples", "5",
                 "--set", "zeta=[[0.01,0.02,0.03],[0.01,0.02,0.03]]", "--y0", "q1_1=0.001"]) == 0
    header, data = _rows(capsys.readouterr().out)
    assert "q1_3" in header and "q2_3_dot" in header  # n = 3 from zeta's shape
    assert data[0, header.index("q1_1")] == 0.001
    assert np.all(data[:, 1:6] == 0)  # clamped: base locked
    # Uniform-beam modes have |W_i(L)| = 2: q1_1 = 1e-3 is a 2 mm tip deflection.
    assert abs(data[0, header.index("w1_tip")]) == pytest.approx(2e-3, rel=1e-9)


def test_simulate_reports_fall(capsys):
    assert main(["simulate", "--scenario", "rest", "--y0", "theta1=0.3", "--y0", "theta2=0.3",
                 "--t1", "3", "--samples", "31", "--tilt-limit", "1.0"]) == 0
    cap = capsys.readouterr()
    assert "fell" in cap.err and "t = " in cap.err
    header, data = _rows(cap.out)
    assert 1 < data.shape[0] < 31
    assert np.all(np.abs(data[:, header.index("theta1")]) < 1.0)


@pytest.mark.parametrize(
    "argv, words",
    [
        (["simulate", "--scenario", "jump"], ["--scenario", "jump"]),
        (["simulate", "--scenario", "rest", "--set", "mass=1"], ["mass", "valid names"]),
        (["simulate", "--scenario", "rest", "--set", "zeta=[0.1"], ["zeta", "JSON"]),
        (["simulate", "--scenario", "rest", "--set", "gamma=[1,2,3]"], ["gamma", "shape"]),
        (["simulate", "--scenario", "rest", "--set", "m_w=-1"], ["m_w", "> 0"]),
        (["simulate", "--scenario", "rest", "--set", "K_t"], ["--set", "NAME=VALUE"]),
        (["simulate", "--scenario", "rest", "--modes", "9"], ["--modes", "1..8"]),
        (["simulate", "--scenario", "rest", "--modes", "two"], ["--modes", "two"]),
        (["simulate", "--scenario", "rest", "--samples", "1"], ["--samples"]),
        (["simulate", "--scenario", "rest", "--t1", "-1"], ["--t1"]),
        (["simulate", "--scenario", "rest", "--y0", "theta3=0.1"], ["theta3", "valid"]),
        (["simulate", "--scenario", "rest", "--y0", "theta1=abc"], ["theta1", "number"]),
        (["simulate", "--scenario", "rest", "--y0", "Y_dot=1"], ["no-slip"]),
        (["simulate", "--scenario", "rest", "--rig", "clamped", "--y0", "theta1=0.1"], ["clamped", "theta1"]),
        (["simulate", "--scenario", "rest", "--rig", "shaker"], ["--rig", "shaker"]),
        (["simulate", "--scenario", "rest", "--out", "/no/such/folder/x.csv"], ["--out", "folder"]),
        (["simulate", "--scenario", "rest", "--modes", "3", "--set", "zeta=[[0.1,0.1],[0.1,0.1]]"], ["zeta", "--modes"]),
        (["simulate", "--scenario", "rest", "--tilt-limit", "-1"], ["--tilt-limit"]),
        (["simulate", "--scenario", "rest", "--solver", "euler"], ["--solver", "euler"]),
        (["modes", "--rig", "table"], ["--rig", "table"]),
        (["modes", "--modes", "0"], ["--modes"]),
        (["launch"], ["unknown command", "launch"]),
        ([], ["expected a command"]),
    ],
)
def test_bad_arguments_exit_2_with_one_line(argv, words, capsys):
    assert main(argv) == 2
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1, cap.err
    assert lines[0].startswith("twfbip")
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert cap.out == ""


def test_modes_json_and_text(capsys):
    assert main(["modes", "--rig", "clamped", "--modes", "2", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    f = np.array(res["freq_hz"])
    assert np.all(np.diff(f) >= 0) and f.size == 4
    np.testing.assert_allclose(f, tj.natural_frequencies(tj.Params.paper(2), tj.Model(rig=tj.Clamped()))["freq_hz"], rtol=1e-12)
    assert main(["modes", "--rig", "robot", "--no-gravity", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["growth_rate_per_s"] == [] and res["gravity"] is False
    assert main(["modes", "--rig", "robot"]) == 0
    text = capsys.readouterr().out
    assert "unstable mode" in text and "rigid-body" in text
