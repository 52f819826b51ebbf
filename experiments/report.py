"""`report.md`: the settings, natural frequencies and headline numbers of `reproduce`.

Pure formatting of the summary dict that `reproduce` also writes as
`summary.json`; every number in the report comes from that dict.
"""

from __future__ import annotations

import math
from pathlib import Path

from . import output

FIGURES = [
    ("fig04_sweep_input.png", "Fig 4: the sweep input (clamped rig and robot)"),
    ("fig05_spectrum.png", "Fig 5: spectra of the response, peaks and natural frequencies"),
    ("fig06_tip_deflection.png", "Fig 6: straight run, tip deflections"),
    ("fig07_tilt.png", "Fig 7: straight run, base tilts"),
    ("fig08_displacement_x.png", "Fig 8: straight run, displacement X"),
    ("fig09_tilt_turn.png", "Fig 9: turn, base tilts"),
    ("fig10_heading.png", "Fig 10: turn, heading"),
    ("fig11_path_xy.png", "Fig 11: turn, path in the X-Y plane"),
]


def _hz(f) -> str:
    return "—" if f is None or not math.isfinite(f) else f"{f:.3f}"


def _pair(a, b) -> str:
    return _hz(a) if _hz(a) == _hz(b) else f"{_hz(a)} / {_hz(b)}"


def _mm(x) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x * 1e3:.4g} mm"


def _um(x) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x * 1e6:.2f} µm"


def _mrad(x) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x * 1e3:.4g} mrad ({math.degrees(x):.3g}°)"


def _rad(x) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.5f} rad"


def _match_for(matches: list[dict], f_ref: float):
    for m in matches:
        if abs(m["reference_hz"] - f_ref) <= 1e-9 * max(1.0, f_ref):
            return m
    return None


def _peak_cell(match_lists: list[list[dict]], f_ref: float) -> tuple[str, list]:
    """`beam 1 / beam 2` peak frequencies nearest `f_ref`, and the matches."""
    found = [_match_for(ml, f_ref) for ml in match_lists]
    if any(m is None for m in found):
        return "— (outside the band)", found
    return _pair(found[0]["peak_hz"], found[1]["peak_hz"]), found


def _offset_cell(found, resolution: float) -> str:
    if any(m is None for m in found):
        return "—"
    worst = max(abs(m["offset_hz"]) for m in found)
    verdict = "within" if worst <= resolution else "outside"
    return f"{worst:.3f} ({verdict} {resolution:.3f})"


def frequency_tables(summary: dict) -> str:
    """The clamped-rig and robot tables of natural frequencies (markdown)."""
    sw = summary["sweep"]
    lin = sw["linearised"]
    cl, rb = sw["clamped"], sw["robot"]
    uni = lin["uniform_cantilever_hz"]
    n = len(uni)
    band = f"{sw['band_hz'][0]:g}-{sw['band_hz'][1]:g} Hz"
    lines = [
        f"**Clamped rig** (bases locked; record {cl['t1_s']:g} s, FFT resolution {cl['resolution_hz']:.4f} Hz)",
        "",
        "| mode | analytic uniform cantilever (bare beam) [Hz] | linearised [Hz] | FFT peak of tip deflection, "
        "beam 1 / beam 2 [Hz] | FRF peak, beam 1 / beam 2 [Hz] | worst FRF peak − linearised (resolution) [Hz] |",
        "|---|---|---|---|---|---|",
    ]
    clamped_hz = lin["clamped_hz"]
    for i in range(n):
        pair = clamped_hz[2 * i : 2 * i + 2]
        f_ref = min(lin["clamped_modes_hz"], key=lambda f: abs(f - pair[0]))
        fft, _ = _peak_cell(cl["fft_match"], f_ref)
        frf, found = _peak_cell(cl["frf_match"], f_ref)
        lines.append(f"| {i + 1} | {_hz(uni[i])} | {_pair(*pair)} | {fft} | {frf} | {_offset_cell(found, cl['resolution_hz'])} |")
    lines += [
        "",
        f"**Robot** (upright, paper's motor law; analysed 0-{rb['analysed_until_s']:.3f} s, "
        f"FFT resolution {rb['resolution_hz']:.4f} Hz)",
        "",
        "| mode | analytic uniform cantilever (bare beam) [Hz] | linearised, in phase [Hz] | linearised, anti-phase [Hz] "
        "| FFT peak of tip deflection, beam 1 / beam 2 [Hz] | FRF peak, beam 1 / beam 2 [Hz] "
        "| worst FRF peak − in-phase (resolution) [Hz] |",
        "|---|---|---|---|---|---|---|",
    ]
    inph, anti = lin["robot_in_phase_hz"], lin["robot_anti_phase_hz"]
    for i in range(n):
        f_in = inph[i] if i < len(inph) else math.nan
        f_anti = anti[i] if i < len(anti) else math.nan
        fft, _ = _peak_cell(rb["fft_match"], f_in)
        frf, found = _peak_cell(rb["frf_match"], f_in)
        lines.append(f"| {i + 1} | {_hz(uni[i])} | {_hz(f_in)} | {_hz(f_anti)} | {fft} | {frf} | "
                     f"{_offset_cell(found, rb['resolution_hz'])} |")
    growth = lin["robot_growth_rate_per_s"]
    lines += [
        "",
        f"Robot, unstable modes (the inverted pendulum falling): growth rates "
        f"{', '.join(f'{g:.4f}' for g in growth)} 1/s (time constants "
        f"{', '.join(f'{1 / g:.3f}' for g in growth)} s); {lin['robot_n_rigid']} rigid-body modes (free travel and heading). "
        f"Peaks are searched in the sweep band {band}.",
    ]
    return "\n".join(lines)


def _run_rows(st: dict, tu: dict) -> list[str]:
    def fall(d):
        return f"yes, at t = {d['t_fall_s']:.3f} s" if d["fell"] else f"no (horizon {d['t1_s']:g} s)"

    e = st["early_t_s"]

    def pair(fmt, a, b):
        return f"{fmt(a[0])}, {fmt(a[1])} | {fmt(b[0])}, {fmt(b[1])}"

    return [
        "| quantity | straight run | turn |",
        "|---|---|---|",
        f"| falls (a tilt reaches π/2) | {fall(st)} | {fall(tu)} |",
        f"| X at t = {e:g} s | {_mm(st['early']['X_m'])} | {_mm(tu['early']['X_m'])} |",
        f"| Y at t = {e:g} s | {_mm(st['early']['Y_m'])} | {_mm(tu['early']['Y_m'])} |",
        f"| heading φ at t = {e:g} s | {_mrad(st['early']['heading_rad'])} | {_mrad(tu['early']['heading_rad'])} |",
        f"| θ1, θ2 at t = {e:g} s | {pair(_rad, st['early']['tilt_rad'], tu['early']['tilt_rad'])} |",
        f"| max tip deflection \\|w1\\|, \\|w2\\| over 0-{e:g} s | "
        f"{pair(_um, st['early']['max_abs_tip_deflection_m'], tu['early']['max_abs_tip_deflection_m'])} |",
        f"| final X (last sample, t = {st['t_last_sample_s']:.3f} s / {tu['t_last_sample_s']:.3f} s) | "
        f"{_mm(st['final_X_m'])} | {_mm(tu['final_X_m'])} |",
        f"| final Y | {_mm(st['final_Y_m'])} | {_mm(tu['final_Y_m'])} |",
        f"| heading φ after the run (last sample) | {_mrad(st['final_heading_rad'])} | {_mrad(tu['final_heading_rad'])} |",
        f"| max tilt \\|θ1\\|, \\|θ2\\| (whole run) | {pair(_rad, st['max_abs_tilt_rad'], tu['max_abs_tilt_rad'])} |",
        f"| max \\|Y\\|, max \\|φ\\| (whole run) | {_mm(st['max_abs_Y_m'])}, {_mrad(st['max_abs_heading_rad'])} | "
        f"{_mm(tu['max_abs_Y_m'])}, {_mrad(tu['max_abs_heading_rad'])} |",
        f"| max motor voltage \\|V_a\\| | {st['max_abs_motor_voltage_V']:.5f} V | {tu['max_abs_motor_voltage_V']:.5f} V |",
        f"| solver steps | {st['n_steps']} | {tu['n_steps']} |",
    ]


def headline_lines(summary: dict) -> list[str]:
    """One line per scenario, as `reproduce` prints them."""
    sw = summary["sweep"]
    out = []
    for rig in ("clamped", "robot"):
        d = sw[rig]
        peaks = ", ".join(_hz(f) for f in d["frf_peaks_hz"][0])
        fall = f", falls at t = {d['t_fall_s']:.3f} s" if d["fell"] else ""
        out.append(f"sweep, {rig}: FRF peaks (beam 1) {peaks} Hz, resolution {d['resolution_hz']:.4f} Hz{fall}")
    for name in ("straight", "turn"):
        d = summary[name]
        fall = f"falls at t = {d['t_fall_s']:.3f} s" if d["fell"] else f"no fall up to {d['t1_s']:g} s"
        out.append(
            f"{name}: {fall}; final X = {_mm(d['final_X_m'])}, max |theta| = {max(d['max_abs_tilt_rad']):.5f} rad, "
            f"heading after the run = {_mrad(d['final_heading_rad'])}; at t = {d['early_t_s']:g} s: "
            f"X = {_mm(d['early']['X_m'])}, max |theta| = {max(d['early']['max_abs_tilt_rad']):.5f} rad, "
            f"heading = {_mrad(d['early']['heading_rad'])}"
        )
    return out


def _zeta_shift(summary: dict) -> str:
    zeta = summary["params"]["zeta"][0]
    return " and ".join(f"{100 * (1 - math.sqrt(1 - 2 * z * z)):.2g} % (mode {i + 1})" for i, z in enumerate(zeta[:2]))


def _split_hz(lin: dict) -> float:
    inph, anti = lin["robot_in_phase_hz"], lin["robot_anti_phase_hz"]
    return max((abs(a - b) for a, b in zip(inph, anti)), default=math.nan)


def _runs_prose(st: dict, tu: dict) -> str:
    """What the step runs show, worded from their numbers."""
    e = st["early_t_s"]
    sigma, fitted = st["growth_rate_per_s"], st["fitted_growth_rate_per_s"]
    parts = [
        f"What the runs show. The step bends the beams forward (up to {_um(max(st['early']['max_abs_tip_deflection_m']))} "
        f"at the tip in the first {e:g} s) and they ring at the first beam mode. The open-loop robot is an inverted "
        f"pendulum: its upright state has an unstable tilt mode (linearised growth rate {sigma:.3f} 1/s, the tilt "
        f"multiplying by e every {1 / sigma:.3f} s; a straight-line fit of log |θ1| over "
        f"{st['fit_window_s'][0]:g}-{st['fit_window_s'][1]:g} s of the simulated straight run gives {fitted:.3f} 1/s; "
        "Fig 7b draws the linearised slope over the simulated |θ|).",
    ]
    if st["fell"]:
        parts.append(f"The small lean the step gives grows until the robot falls at t = {st['t_fall_s']:.3f} s.")
    else:
        parts.append(f"It has not fallen by the {st['t1_s']:g} s horizon.")
    direction = "backwards (X < 0)" if st["final_X_m"] < 0 else "forwards (X > 0)"
    parts.append(
        f"The paper's motor law, 0.01 V per radian of tilt, gives at most {st['max_abs_motor_voltage_V']:.4f} V, "
        f"and the bases roll {direction} as the beams tip forwards."
    )
    parts.append(
        f"In the straight run the input is symmetric: |Y| stays below {_mm(st['max_abs_Y_m'])} and |φ| below "
        f"{_mrad(st['max_abs_heading_rad'])} (rounding)."
    )
    th1, th2 = tu["early"]["tilt_rad"]
    side = "left" if tu["final_heading_rad"] > 0 else "right"
    parts.append(
        f"In the turn the weaker step on beam 2 leaves θ1 {'>' if th1 > th2 else '<'} θ2 "
        f"(at t = {e:g} s: {th1:.5f} vs {th2:.5f} rad), the tilt-driven motors turn the wheels at different rates, "
        f"and the heading reaches {_mrad(tu['final_heading_rad'])} (to the {side}) by the end of the run."
    )
    return " ".join(parts)


def render(summary: dict, convergence_md: str | None = None) -> str:
    s = summary["settings"]
    sw, st, tu = summary["sweep"], summary["straight"], summary["turn"]
    cl, rb = sw["clamped"], sw["robot"]
    solver = f"{s['solver']}, rtol = {s['rtol']:g}, atol = {s['atol']:g}"
    band = f"{sw['band_hz'][0]:g}-{sw['band_hz'][1]:g} Hz"
    fall_robot_sweep = (f"falls at t = {rb['t_fall_s']:.3f} s" if rb["fell"]
                        else f"does not fall within its {rb['t1_s']:g} s horizon")
    md = [
        "# The paper's section IV, reproduced",
        "",
        f"Written by `{summary['command']}` (twfbip-jax {summary['version']}) in {summary['timing_s']['total_s']:.1f} s. "
        f"Parameters: the paper's Table I with MODEL.md's assumed values (`Params.paper({s['n_modes']})`), "
        f"n = {s['n_modes']} assumed modes per beam (uniform clamped-free basis, as the paper)"
        + (", **quick mode** (short clamped-rig sweep)." if s["quick"] else "."),
        "",
        "## Settings",
        "",
        "| scenario | rig | input | horizon | output samples | solver |",
        "|---|---|---|---|---|---|",
        f"| sweep (Figs 4-5) | clamped (bases locked) | linear chirp {band}, {sw['amplitude_V']:g} V on both patches, "
        f"{cl['chirp_s']:g} s, then 0 V | {cl['t1_s']:g} s ({cl['chirp_s']:g} s chirp + {cl['t1_s'] - cl['chirp_s']:g} s free decay) "
        f"| {cl['sample_hz']:g} Hz | {solver} |",
        f"| sweep (Figs 4-5) | robot, paper's motor law | linear chirp {band}, {sw['amplitude_V']:g} V on both patches, "
        f"{rb['chirp_s']:g} s, then 0 V | {rb['t1_s']:g} s, analysed 0-{rb['analysed_until_s']:.3f} s "
        f"| {rb['sample_hz']:g} Hz | {solver} |",
        f"| straight run (Figs 6-8) | robot, paper's motor law | V1 = V2 = 1 V steps at t = 0 | {st['t1_s']:g} s "
        f"(stops at the fall) | {st['n_samples']} | {solver} |",
        f"| turn (Figs 9-11) | robot, paper's motor law | V1 = 1 V, V2 = 0.9 V steps at t = 0 | {tu['t1_s']:g} s "
        f"(stops at the fall) | {tu['n_samples']} | {solver} |",
        "",
        "All runs start at rest, upright and undeformed. The paper's motor law is its eq 46, "
        "`V_aj = 0.01 max(θ_j, 0)` V. A run stops when a base tilt reaches π/2 (the beam on the ground).",
        "",
        "## Natural frequencies, three ways",
        "",
        frequency_tables(summary),
        "",
        "How each column is found:",
        "",
        "- *analytic uniform cantilever*: `β_i² / L² · sqrt(E_b I_b / (ρ_b A_b)) / 2π` of the bare beam "
        "(no patch). The patch stiffens the root 38 mm of the beam, which raises every mode above these values.",
        "- *linearised*: undamped modes of the model about upright rest (`natural_frequencies`), on each rig. "
        "On the robot, the *in-phase* modes (both sides alike: the planar rig's) are the ones equal voltages on both "
        "patches excite; the *anti-phase* ones stay silent in this symmetric sweep.",
        "- *FFT peak*: the most prominent local maxima of the amplitude spectrum of the tip deflection (Hann window, "
        "sub-bin placement by a parabola through the log-magnitudes), one per linearised mode in the band.",
        "- *FRF peak*: the same on `|W_tip(f) / V(f)|`, the response over the input spectrum of the whole record, "
        "untapered (the chirp is a transient inside the record). The division removes the chirp's own spectral "
        "ripple, which otherwise pulls the response peak of a lightly damped mode off its resonance, most near the "
        f"band's ends; a displacement response peaks at `f_n sqrt(1 - 2ζ²)`, below `f_n` by {_zeta_shift(summary)}.",
        "- On the robot, before either spectrum, a least-squares fit of `a + b t + c exp(σ t)` is subtracted from "
        "each series, with σ the linearised growth rate of the in-phase unstable mode: the tipping over is a slow "
        "divergence that would otherwise leak over the whole band.",
        "",
        f"![Fig 4]({FIGURES[0][0]})",
        "",
        f"![Fig 5]({FIGURES[1][0]})",
        "",
        "## Sweep",
        "",
        f"On the clamped rig the largest tip deflection is {_um(cl['max_abs_tip_deflection_m'])} "
        f"({cl['n_steps']} solver steps). "
        f"On the robot the sweep is a different experiment: the upright robot is unstable, so its record is analysed "
        f"only while both tilts stay below {s['robot_tilt_analysed']:g} rad (0-{rb['analysed_until_s']:.3f} s, "
        f"largest tilt there {_rad(rb.get('max_abs_tilt_analysed_rad', math.nan))}); the robot {fall_robot_sweep}. "
        f"That short record gives a coarse {rb['resolution_hz']:.3f} Hz resolution, which cannot separate the in-phase "
        f"and anti-phase modes (they differ by at most {_split_hz(sw['linearised']):.3f} Hz), and its chirp is "
        f"{rb['chirp_s']:g} s instead of {cl['chirp_s']:g} s so that the whole band is swept before the tilt grows. "
        "The base tilts respond at the beam frequencies too (Fig 5f): the beams' vibration rocks the bases.",
        "",
        "## Straight run and turn",
        "",
        "\n".join(_run_rows(st, tu)),
        "",
        f"![Fig 6]({FIGURES[2][0]})",
        "",
        f"![Fig 7]({FIGURES[3][0]})",
        "",
        f"![Fig 8]({FIGURES[4][0]})",
        "",
        f"![Fig 9]({FIGURES[5][0]})",
        "",
        f"![Fig 10]({FIGURES[6][0]})",
        "",
        f"![Fig 11]({FIGURES[7][0]})",
        "",
        _runs_prose(st, tu),
        "",
        "## Horizons: what was chosen and why",
        "",
        "The paper gives no sweep duration, no horizon and no tolerances (and its figures are not in the source "
        "text), so these are choices:",
        "",
        f"- Clamped sweep: the scenario's {cl['chirp_s']:g} s chirp"
        + (" (quick mode: shortened)" if s["quick"] else " (the `sweep` scenario's default)")
        + f", then {cl['t1_s'] - cl['chirp_s']:g} s at 0 V so that the ringing after the sweep is in the record: "
        f"resolution {cl['resolution_hz']:.4f} Hz, with {cl['sample_hz']:g} samples per second ({cl['sample_hz'] / sw['band_hz'][1]:g} per period at the top of the band).",
        f"- Robot sweep: a {rb['chirp_s']:g} s chirp, the whole band before the tilt grows; horizon {rb['t1_s']:g} s "
        f"({rb['n_samples']} samples, as the other robot runs, so that all robot runs share one compiled solve); "
        f"analysed up to |θ| = {s['robot_tilt_analysed']:g} rad, where sin θ ≈ θ within 0.2 %.",
        f"- Straight run and turn: {st['t1_s']:g} s, which covers the scenario's default 2 s (small angles: the "
        "numbers at t = 2 s above) and the fall that follows; the runs stop at the fall, marked on Figs 6-11. "
        "Both share one compiled solve.",
        "",
    ]
    if convergence_md:
        md += ["## Convergence study (experiments.convergence)", "", convergence_md.strip(), ""]
    md += [
        "## Files",
        "",
        "| file | what |",
        "|---|---|",
        *[f"| [{name}]({name}) | {what} |" for name, what in FIGURES],
        "| [sweep_clamped.csv](sweep_clamped.csv), [sweep_robot.csv](sweep_robot.csv) | sweep series: t, V, tip deflections (robot: tilts, valid, analysed) |",
        "| [spectrum_clamped.csv](spectrum_clamped.csv), [spectrum_robot.csv](spectrum_robot.csv) | amplitude spectra and FRF (magnitude, phase) |",
        "| [straight.csv](straight.csv), [turn.csv](turn.csv) | all coordinates and rates, tip deflections, voltages, torques, F_s; empty after the fall |",
        *(["| [convergence.png](convergence.png) | convergence in the number of modes (experiments.convergence) |"]
          if summary.get("convergence") is not None else []),
        "| [summary.json](summary.json) | every number of this report, machine-readable |",
        "",
        f"Wall time: sweep {summary['timing_s']['sweep_s']:.1f} s, straight run {summary['timing_s']['straight_s']:.1f} s, "
        f"turn {summary['timing_s']['turn_s']:.1f} s (compiles included).",
        "",
    ]
    return "\n".join(md)


def write_report(path: Path, summary: dict, convergence_md: str | None = None) -> Path:
    return output.write_text(path, render(summary, convergence_md))
