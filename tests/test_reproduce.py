"""`twfbip reproduce --quick`: every file written, and the sweep's peaks at the linearised frequencies.

One in-process run into a temporary folder (`quick_reproduce` in conftest.py),
shared with tests/test_figures.py: its compiles are the cost, about a minute on two cores.
"""

import csv
import json
import math

import numpy as np
import pytest

import twfbip_jax as tj
from twfbip_cli.main import main as twfbip


def reproduce_main(argv):
    """`twfbip reproduce ARGV`."""
    return twfbip(["reproduce", *argv])

FIGURES = [
    "fig04_sweep_input.png", "fig05_spectrum.png", "fig06_tip_deflection.png", "fig07_tilt.png",
    "fig08_displacement_x.png", "fig09_tilt_turn.png", "fig10_heading.png", "fig11_path_xy.png",
    "fig12_closed_loop_straight.png", "fig13_closed_loop_turn.png", "fig14_closed_loop_path_xy.png",
]
DATA = [
    "sweep_clamped.csv", "sweep_robot.csv", "spectrum_clamped.csv", "spectrum_robot.csv",
    "straight.csv", "turn.csv", "report.md", "summary.json", "straight_closed_loop.csv", "turn_closed_loop.csv",
] + [name.replace(".png", ".csv") for name in FIGURES]


@pytest.fixture(scope="module")
def quick_run(quick_reproduce):
    """The session's quick run (conftest.py), shared with tests/test_figures.py."""
    return quick_reproduce["out"], quick_reproduce["summary"], quick_reproduce["report"]


@pytest.fixture(scope="module")
def linearised():
    p = tj.Params.paper(2)
    return {
        "clamped": np.unique(np.round(tj.natural_frequencies(p, tj.Model(rig=tj.Clamped()))["freq_hz"], 9)),
        "robot_in_phase": tj.natural_frequencies(p, tj.Model(rig=tj.Planar()))["freq_hz"],
    }


def test_every_file_is_there_and_not_empty(quick_run):
    out, _, _ = quick_run
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n", name
        assert len(data) > 20_000, name  # a real plot, not a blank canvas
    for name in DATA:
        assert (out / name).stat().st_size > 500, name
    # Atomic writes leave no temporary files behind.
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]
    report = (out / "report.md").read_text()
    for name in FIGURES:
        assert f"]({name})" in report  # every figure linked


def test_clamped_frf_peaks_are_the_linearised_frequencies(quick_run, linearised):
    _, summary, report = quick_run
    cl = summary["sweep"]["clamped"]
    resolution = cl["resolution_hz"]
    assert resolution == pytest.approx(1.0 / cl["t1_s"], rel=1e-3)
    for beam in range(2):
        peaks = cl["frf_peaks_hz"][beam]
        assert len(peaks) == len(linearised["clamped"]) == 2
        for f_lin in linearised["clamped"]:
            nearest = min(peaks, key=lambda f: abs(f - f_lin))
            assert abs(nearest - f_lin) <= resolution, (beam, f_lin, nearest, resolution)
            # The report states the same peak, in its clamped-rig table.
            assert f"{nearest:.3f}" in report.split("**Robot**")[0]
    assert all(m["within_resolution"] for beam in cl["frf_match"] for m in beam)
    # The table's last column, |FRF peak - linearised|, says so on every row.
    rows = [r for r in report.split("**Robot**")[0].splitlines() if r.startswith("| 1 ") or r.startswith("| 2 ")]
    assert len(rows) == 2 and all(r.rstrip(" |").split("|")[-1].strip().split(" (")[1].startswith("within") for r in rows)


def test_robot_peaks_are_its_in_phase_frequencies(quick_run, linearised):
    _, summary, report = quick_run
    rb = summary["sweep"]["robot"]
    resolution = rb["resolution_hz"]
    for kind in ("fft_peaks_hz", "frf_peaks_hz"):
        for beam in range(2):
            for f_lin in linearised["robot_in_phase"]:
                nearest = min(rb[kind][beam], key=lambda f: abs(f - f_lin))
                assert abs(nearest - f_lin) <= resolution, (kind, beam, f_lin, nearest)
    # Analysed only while the tilt is small, and that is said.
    assert rb["max_abs_tilt_analysed_rad"] <= 0.1 + 1e-12
    assert f"analysed 0-{rb['analysed_until_s']:.3f} s" in report


def _read_csv(path):
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) if r[k] != "" else math.nan for r in rows]) for k in rows[0]}


def test_runs_fall_and_the_numbers_match_the_series(quick_run):
    out, summary, report = quick_run
    sigma = tj.natural_frequencies(tj.Params.paper(2), tj.Model(rig=tj.Robot()))["growth_rate_per_s"][0]
    for name in ("straight", "turn"):
        d = summary[name]
        series = _read_csv(out / f"{name}.csv")
        t, X, valid = series["t_s"], series["X_m"], series["valid"] > 0
        # The open-loop robot falls within the 4 s horizon, and the CSV stops there.
        assert d["fell"] and 0 < d["t_fall_s"] < d["t1_s"]
        assert t[valid][-1] <= d["t_fall_s"] < t[~valid][0]
        assert np.all(np.isnan(X[~valid]))
        assert d["final_X_m"] == pytest.approx(X[valid][-1], rel=1e-12)
        assert abs(series["theta1_rad"][valid][-1]) == pytest.approx(math.pi / 2, abs=0.02)
        assert f"yes, at t = {d['t_fall_s']:.3f} s" in report
        # Before the fall the tilt grows at the linearised rate of the unstable mode.
        assert d["fitted_growth_rate_per_s"] == pytest.approx(sigma, rel=0.03)
    st, tu = summary["straight"], summary["turn"]
    assert st["max_abs_heading_rad"] < 1e-9 and st["max_abs_Y_m"] < 1e-12  # symmetric input
    assert abs(tu["final_heading_rad"]) > 1e-5  # unequal steps turn the robot
    assert tu["early"]["tilt_rad"][0] > tu["early"]["tilt_rad"][1]


def test_bad_arguments_exit_2_with_one_line(capsys, tmp_path):
    assert reproduce_main(["--modes", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--modes" in err[0] and "1..8" in err[0]
    afile = tmp_path / "file"
    afile.write_text("x")
    assert reproduce_main(["--out", str(afile)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a folder" in err[0]
    assert reproduce_main(["--frobnicate"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert reproduce_main(["--help"]) == 0
    assert "--quick" in capsys.readouterr().out


def test_closed_loop_runs_drive_and_turn_while_balancing(quick_run):
    """Under the tracking controller the straight run drives metres and the turn turns as commanded."""
    out, summary, report = quick_run
    cl = summary["closed_loop"]
    st, tu = cl["straight"], cl["turn"]
    for d in (st, tu):
        assert not d["fell"] and d["t_fall_s"] is None
        assert d["t_last_sample_s"] == pytest.approx(d["t1_s"])
        assert 0 < d["peak_tilt_rad"] < 0.2 and d["peak_tilt_rad"] == max(d["max_abs_tilt_rad"])
        assert d["max_abs_motor_voltage_V"] <= 12.0 + 1e-9
    # The straight run: drives its reference's X (tens of cm and more), straight ahead.
    assert st["final_X_m"] > 0.5
    assert st["final_X_m"] == pytest.approx(st["reference_final_X_m"], rel=0.05)
    assert abs(st["final_Y_m"]) < 1e-6 and abs(st["heading_turned_rad"]) < 1e-6
    assert st["final_speed_m_per_s"] == pytest.approx(st["command"]["speed_m_per_s"], rel=0.02)
    # The turn: the heading turns by the commanded amount, within 5 %, and the robot leaves the X axis.
    assert tu["command"]["yaw_rate_rad_per_s"] > 0 and tu["commanded_heading_rad"] > 1.0
    assert tu["heading_turned_rad"] == pytest.approx(tu["commanded_heading_rad"], rel=0.05)
    assert abs(tu["heading_error_percent"]) < 5
    assert tu["final_Y_m"] > 0.3  # a left turn (phi > 0), metres from the straight run's line
    # The numbers are those of the series written beside them.
    series = _read_csv(out / "straight_closed_loop.csv")
    assert series["valid"].all() and st["final_X_m"] == pytest.approx(series["X_m"][-1], rel=1e-12)
    fig13 = _read_csv(out / "fig13_closed_loop_turn.csv")
    assert tu["heading_turned_rad"] == pytest.approx(fig13["phi_rad"][-1] - fig13["phi_rad"][0], rel=1e-12)
    fig14 = _read_csv(out / "fig14_closed_loop_path_xy.csv")
    assert fig14["straight_X_m"][-1] == pytest.approx(st["final_X_m"]) and fig14["turn_Y_m"][-1] == pytest.approx(tu["final_Y_m"])
    # The report says which figure is which and gives the summary's numbers.
    section = report.split("## Under the controller")[1].split("\n## ")[0]
    for name in ("fig12_closed_loop_straight.png", "fig13_closed_loop_turn.png", "fig14_closed_loop_path_xy.png"):
        assert f"`{name}`" in section and f"]({name})" in section
    assert f"drives {st['final_X_m']:.3f} m in X" in section
    assert f"its heading turns {tu['heading_turned_rad']:.4f} rad against {tu['commanded_heading_rad']:.4f} rad" in section
    assert "Neither run falls." in section


def test_controller_comparison_is_in_the_summary_and_the_report(quick_run):
    _, summary, report = quick_run
    cc = summary["control_compare"]
    s = cc["settings"]
    assert s["n_draws"] == 8 and s["n_modes"] == 1 and s["gains_file"] is None  # quick mode: small
    names = ["paper law", "LQR (motors)", "LQR (motors + patches)"]
    assert list(cc["rows"]) == names == list(cc["stays_up"]) == list(cc["worst"])
    # The paper's law falls from 0.1 rad, in every draw; both LQRs hold every draw up.
    assert cc["rows"]["paper law"]["fell"] == 1 and cc["stays_up"]["paper law"] == 0
    assert cc["worst"]["paper law"]["fell"] and cc["worst"]["paper law"]["draw"] == 0
    for name in names[1:]:
        r = cc["rows"][name]
        assert r["fell"] == 0 and cc["stays_up"][name] == 1 and not cc["worst"][name]["fell"]
        assert 0 < r["settling_s"] < s["t1_s"] and r["peak_tilt_rad"] == pytest.approx(s["tilt_rad"], rel=0.05)
    assert cc["rows"]["LQR (motors)"]["peak_piezo_V"] == 0 < cc["rows"]["LQR (motors + patches)"]["peak_piezo_V"]
    # The worst draw's values lie within the stated spread of the nominal parameters.
    nominal = tj.Params.paper(1)
    for w in cc["worst"].values():
        assert {"K_t", "R_a", "m_w", "m_b", "zeta[0,0]", "zeta[1,0]"} <= set(w["params"])
        for label, value in w["params"].items():
            name = label.split("[")[0]
            ref = np.asarray(getattr(nominal, name))[tuple(int(i) for i in label[len(name) + 1:-1].split(","))] \
                if "[" in label else float(getattr(nominal, name))
            assert abs(value / ref - 1) <= s["spread_percent"][name] / 100 + 1e-12, label
    section = report.split("## Controllers compared")[1].split("\n## ")[0]
    assert cc["markdown_table"] in section and "stays_up" in section
    for name, w in cc["worst"].items():
        assert f"| {name} | {w['draw']} | {'yes' if w['fell'] else 'no'} | {w['peak_tilt_rad']:.4g} |" in section


def test_gains_file_errors_exit_2_before_any_run(capsys, tmp_path):
    bad = tmp_path / "gains.json"
    bad.write_text("{}")
    assert reproduce_main(["--quick", "--gains", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--gains" in err[0] and "gains.json" in err[0]
