"""What a reader sees: every figure labelled and drawn cleanly, its numbers beside it, the prose true to them.

The figures come from the session's one `reproduce --quick` run (`quick_reproduce`
in conftest.py, shared with tests/test_reproduce.py), checked as each is saved;
the fit figure of `sysid` is drawn from a small hand-made result (no solve).
"""

import csv
import math
import pathlib
import re
import types
import warnings

import numpy as np
import pytest

from experiments import output, plotting

ROOT = pathlib.Path(__file__).resolve().parents[1]

FIGURES = [
    "fig04_sweep_input.png", "fig05_spectrum.png", "fig06_tip_deflection.png", "fig07_tilt.png",
    "fig08_displacement_x.png", "fig09_tilt_turn.png", "fig10_heading.png", "fig11_path_xy.png",
    "fig12_closed_loop_straight.png", "fig13_closed_loop_turn.png", "fig14_closed_loop_path_xy.png",
]
# The unit a figure CSV's column name ends in (`t_s`, `phi_mrad`, `a_clamped_fft_w1_tip_um_per_V`).
UNIT = re.compile(r"_(s|Hz|V|m|mm|um|rad|mrad|urad|um_per_V)$")


def _columns(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    return header, {name: [r[k] for r in body] for k, name in enumerate(header)}


def _floats(cells):
    return np.array([float(c) if c != "" else math.nan for c in cells])


def test_every_figure_is_drawn_without_warnings(quick_reproduce):
    figures = quick_reproduce["figures"]
    assert sorted(figures) == sorted(FIGURES)
    assert {name: f["warnings"] for name, f in figures.items() if f["warnings"]} == {}


def test_every_axis_has_x_and_y_labels_with_units(quick_reproduce):
    figures = quick_reproduce["figures"]
    assert {name: f["labels"] for name, f in figures.items() if f["labels"]} == {}


def test_each_figure_has_its_numbers_beside_it(quick_reproduce):
    out = quick_reproduce["out"]
    for name in FIGURES:
        header, cols = _columns(out / name.replace(".png", ".csv"))
        assert header and all(UNIT.search(h) for h in header), (name, [h for h in header if not UNIT.search(h)])
        assert any(h.endswith("t_s") or h.endswith("f_Hz") or h == "X_mm" for h in header), name


def test_csv_cells_have_no_negative_zero_and_no_binary_noise_in_times(quick_reproduce):
    out = quick_reproduce["out"]
    for path in sorted(out.glob("*.csv")):
        header, cols = _columns(path)
        for h in header:
            assert "-0.0" not in cols[h], (path.name, h)
            if (h == "t_s" or h.endswith("_t_s")) and sum(bool(c) for c in cols[h]) > 2:
                # Sample times (a series, not a marker such as an interpolated crossing)
                # print as short decimals: 3.525, not 3.5250000000000004.
                noisy = [c for c in cols[h] if c and len(c.replace("-", "").replace(".", "").lstrip("0")) > 12]
                assert not noisy, (path.name, h, noisy[:3])


def test_heading_sentence_matches_fig10(quick_reproduce):
    out, summary, report = quick_reproduce["out"], quick_reproduce["summary"], quick_reproduce["report"]
    _, cols = _columns(out / "fig10_heading.csv")
    t, phi = _floats(cols["t_s"]), _floats(cols["phi_mrad"])
    ok = np.isfinite(phi)
    t, phi = t[ok], phi[ok]
    h = summary["turn"]["heading"]
    k = int(np.argmax(np.abs(phi)))
    # The extreme the text gives is the plotted one: value, time and side.
    assert h["extreme_rad"] * 1e3 == pytest.approx(phi[k], rel=1e-12)
    assert h["extreme_t_s"] == pytest.approx(t[k], abs=1e-12)
    assert h["extreme_side"] == ("left" if phi[k] > 0 else "right")
    assert h["final_rad"] * 1e3 == pytest.approx(phi[-1], rel=1e-12)
    assert h["final_side"] == ("left" if phi[-1] > 0 else "right")
    # In the paper's turn the heading goes right for most of the run and reverses at the end.
    assert phi[k] < 0 < phi[-1] and np.mean(phi < 0) > 0.5
    assert t[k] < h["reversal_t_s"] < t[-1]
    crossing = np.flatnonzero(np.diff(np.sign(phi[k:])) > 0)[-1] + k
    assert t[crossing] <= h["reversal_t_s"] <= t[crossing + 1]
    # Fig 10a marks the same extreme and crossing (the figure's CSV holds the markers).
    assert float(cols["extreme_t_s"][0]) == h["extreme_t_s"] and float(cols["reversal_t_s"][0]) == h["reversal_t_s"]
    assert f"goes to the {h['extreme_side']} first" in report
    assert f"at t = {h['extreme_t_s']:.3f} s" in report
    assert f"crosses zero at t = {h['reversal_t_s']:.3f} s" in report
    assert f"to the {h['final_side']}, at the last sample" in report


def test_unstable_mode_times_are_named(quick_reproduce):
    summary, report = quick_reproduce["summary"], quick_reproduce["report"]
    for mode in summary["derived"]["robot_unstable_modes"]:
        assert mode["time_constant_s"] == pytest.approx(1 / mode["growth_rate_per_s"])
        assert mode["doubling_time_s"] == pytest.approx(math.log(2) / mode["growth_rate_per_s"])
        assert f"{mode['time_constant_s']:.3f}" in report and f"{mode['doubling_time_s']:.3f}" in report
    assert "time constant 1/σ" in report and "time to double ln 2/σ" in report


def test_peaks_outside_the_resolution_are_said(quick_reproduce):
    summary, report = quick_reproduce["summary"], quick_reproduce["report"]
    misses = summary["derived"]["peak_misses"]
    for rig in ("clamped", "robot"):
        d = summary["sweep"][rig]
        for kind in ("fft", "frf"):
            for beam, matches in enumerate(d[f"{kind}_match"]):
                for m in matches:
                    said = [x for x in misses if (x["rig"], x["kind"], x["beam"], x["reference_hz"])
                            == (rig, kind, beam + 1, m["reference_hz"])]
                    assert bool(said) == (not m["within_resolution"])
    for m in misses:
        assert f"is at {m['peak_hz']:.3f} Hz, {abs(m['offset_hz']):.3f} Hz" in report
    # Where both beams give one number, the header says so instead of naming two.
    table = report.split("How each column is found")[0]
    assert "both beams alike" in table and " / " not in "".join(r for r in table.splitlines() if r[:3] in ("| 1", "| 2"))


def test_report_cites_the_project_model_page_and_explains_modal_coordinates(quick_reproduce):
    report = quick_reproduce["report"]
    # Every file the report cites is one the repository has (a reader has only the repository).
    cited = set(re.findall(r"[\w./-]+\.md\b", report))
    assert "docs/model.md" in cited
    assert all((ROOT / c).exists() for c in cited if "/" in c), cited
    assert "W_i(L) = 2 (-1)^(i+1)" in report and "`q1_1 = 1e-3` alone gives `w1_tip = 2e-3` m" in report


def test_grid_times_and_negative_zero():
    t = np.arange(4001) * 0.001
    assert repr(float(output.on_grid(t)[3525])) == "3.525"
    assert repr(float(output.on_grid(np.arange(161) * 0.025)[141])) == "3.525"
    padded = np.concatenate([np.arange(5) * 0.1, [np.nan]])
    assert np.isnan(output.on_grid(padded)[-1]) and output.on_grid(padded)[3] == 0.3
    assert output.on_grid(np.array([0.0, 1.0, 3.0])).tolist() == [0.0, 1.0, 3.0]  # not a grid: unchanged
    assert output._cell(-0.0) == "0.0" and output._cell(math.nan) == ""


def test_label_check_finds_missing_units():
    fig, axes = plotting.figure(1, 2)
    a, b = axes[0]
    a.set_xlabel("time t [s]")
    a.set_ylabel("heading (positive left)")
    b.set_xlabel("X (mm)")
    b.set_ylabel("ratio [-]")
    twin = b.twinx()
    twin.set_ylabel("frequency [Hz]")
    problems = plotting.label_problems(fig)
    assert len(problems) == 1 and "has no unit" in problems[0]
    plotting.plt.close(fig)


def _fake_fit(n_logs=2, K=200):
    """Just what `sysid.results.plots.fit_figure` reads from a `FitResult`."""
    t = np.linspace(0.0, 2.0, K)
    outputs = ("w1_tip", "theta1")
    experiments, problems, simulated, percent = [], [], [], []
    for k in range(n_logs):
        truth = {"w1_tip": 4e-5 * np.sin(40 * t) * np.exp(-t), "theta1": 1e-2 * t ** 2}
        measured = {n: v + 1e-7 * np.cos(90 * t) for n, v in truth.items()}
        experiments.append(types.SimpleNamespace(log=types.SimpleNamespace(t=t, outputs=measured, name=f"log{k}")))
        problems.append(types.SimpleNamespace(outputs=outputs, mask=np.ones((K, 2), dtype=bool)))
        simulated.append(np.stack([truth[n] for n in outputs], axis=1))
        percent.append({n: 99.0 for n in outputs})
    return types.SimpleNamespace(problem=types.SimpleNamespace(experiments=problems), experiments=experiments,
                                 simulated=simulated, fit_percent_per_log=percent, converged=True,
                                 labels=["zeta[1,1]", "gamma[1]"], cost=1.0e-3, extra={})


def test_fit_figure_is_labelled_and_lays_out_cleanly(tmp_path):
    from sysid.results import plots

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fig = plots.fit_figure(_fake_fit())
        assert plotting.label_problems(fig) == []
        # No legend inside a panel: one for the figure, below the rows.
        assert all(ax.get_legend() is None for ax in fig.axes) and len(fig.legends) == 1
        fig.savefig(tmp_path / "fit.png", dpi=60)
    plotting.plt.close(fig)


def test_convergence_figure_is_labelled_and_has_its_numbers(tmp_path, monkeypatch):
    """`reproduce`'s full-mode figure, from made-up study numbers (the study itself is slow)."""
    from experiments import convergence

    n = [1, 2, 3, 4]
    study = {basis: {"freq_rel_error": np.full((4, convergence.N_FREQ), 1e-3),
                     "tip_gain_m_per_V": [2e-6, 2.1e-6, 2.1e-6, 2.1e-6]} for basis in ("uniform", "stepped")}
    data = {"n": n, **study, "fe": {"tip_gain_m_per_V": 2.1e-6, "freq_rel_error_estimate": [1e-9]}}
    problems = []
    save = output.save_figure
    monkeypatch.setattr(convergence, "save_figure",
                        lambda fig, *a, **k: (problems.extend(plotting.label_problems(fig)), save(fig, *a, **k)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        convergence.plot(data, tmp_path / "convergence.png")
    assert problems == []
    header, cols = _columns(tmp_path / "convergence.csv")
    assert cols["n_modes"] == ["1", "2", "3", "4"] and "stepped_tip_gain_um_per_V" in header
