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
    ("fig12_closed_loop_straight.png", "Fig 12: straight run under the tracking controller, X, speed, tilts, motor voltages"),
    ("fig13_closed_loop_turn.png", "Fig 13: turn under the tracking controller, heading, yaw rate, tilts, motor voltages"),
    ("fig14_closed_loop_path_xy.png", "Fig 14: both closed-loop runs, paths in the X-Y plane in metres, to scale"),
]


# Where modal coordinates appear (straight.csv, turn.csv) a reader needs their scale.
MODAL_NOTE = (
    "**Modal coordinates.** A beam's deflection is `w_j(x, t) = Σ_i W_i(x) q_ji(t)`, and the mode shapes are "
    "normalised at the tip to `W_i(L) = 2 (-1)^(i+1)` (+2, −2, +2, ...: the classical clamped-free form "
    "`cosh βx − cos βx − σ (sinh βx − sin βx)`, unscaled; the stepped basis is scaled to the same tip values). So "
    "`q_ji` is in metres and the tip deflection is `w_j(L) = 2 (q_j1 − q_j2 + q_j3 − ...)`: `q1_1 = 1e-3` alone "
    "gives `w1_tip = 2e-3` m. See `docs/model.md`, *Modes*."
)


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
    """`beam 1 / beam 2` peak frequencies nearest `f_ref` (one number where they agree), and the matches."""
    found = [_match_for(ml, f_ref) for ml in match_lists]
    if any(m is None for m in found):
        return "— (outside the band)", found
    return _pair(found[0]["peak_hz"], found[1]["peak_hz"]), found


def _offset_cell(found, resolution: float) -> str:
    if any(m is None for m in found):
        return "—"
    worst = max(abs(m["offset_hz"]) for m in found)
    verdict = "within" if worst <= resolution else "**outside**"
    return f"{worst:.3f} ({verdict} {resolution:.3f})"


def _beams(rows: list[list[str]], column: int) -> str:
    """A peak column's header names both beams only where some row gives two numbers."""
    return "beam 1 / beam 2" if any(" / " in r[column] for r in rows) else "both beams alike"


def _table(head: list[str], rows: list[list[str]], peak_columns: dict[int, str]) -> list[str]:
    """A markdown table; `peak_columns` {index: what} get a header naming the beams."""
    head = [f"{peak_columns[i]}, {_beams(rows, i)} [Hz]" if i in peak_columns else h for i, h in enumerate(head)]
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head), *("| " + " | ".join(r) + " |" for r in rows)]


def _miss_sentence(summary: dict) -> str:
    """Every peak outside the resolution, said (the table only marks it)."""
    misses = summary["derived"]["peak_misses"]
    if not misses:
        return "Every peak found lies within the record's resolution of its linearised frequency."
    seen, parts = set(), []
    for m in misses:
        key = (m["rig"], m["kind"], m["reference_hz"])
        if key in seen:  # the two beams alike: one sentence
            continue
        seen.add(key)
        beams = sorted(x["beam"] for x in misses if (x["rig"], x["kind"], x["reference_hz"]) == key)
        parts.append(
            f"on the {m['rig']} rig the {m['kind'].upper()} peak of beam{'s' if len(beams) > 1 else ''} "
            f"{' and '.join(map(str, beams))} near {m['reference_hz']:.3f} Hz is at {m['peak_hz']:.3f} Hz, "
            f"{abs(m['offset_hz']):.3f} Hz {'below' if m['offset_hz'] < 0 else 'above'} the linearised frequency, "
            f"more than the {m['resolution_hz']:.3f} Hz resolution")
    frf_ok = not any(m["kind"] == "frf" for m in misses)
    why = (" The FFT of the response carries the chirp's own spectral ripple, which pulls the peak of a lightly "
           "damped mode off its resonance; the FRF divides it out" + (", and every FRF peak is within the resolution."
                                                                        if frf_ok else "."))
    return "Outside the resolution: " + "; ".join(parts) + "." + (why if any(m["kind"] == "fft" for m in misses) else "")


def _rates_text(modes: list[dict]) -> str:
    """Growth rates with both times a reader may want, each named."""
    def listed(key: str, fmt: str) -> str:
        return ", ".join(format(m[key], fmt) for m in modes)

    return (f"growth rate{'s' if len(modes) > 1 else ''} σ = {listed('growth_rate_per_s', '.4f')} 1/s, time constant "
            f"1/σ = {listed('time_constant_s', '.3f')} s (the tilt multiplies by e), time to double ln 2/σ = "
            f"{listed('doubling_time_s', '.3f')} s")


def frequency_tables(summary: dict) -> str:
    """The clamped-rig and robot tables of natural frequencies (markdown)."""
    sw = summary["sweep"]
    lin = sw["linearised"]
    cl, rb = sw["clamped"], sw["robot"]
    uni = lin["uniform_cantilever_hz"]
    n = len(uni)
    band = f"{sw['band_hz'][0]:g}-{sw['band_hz'][1]:g} Hz"
    rows = []
    clamped_hz = lin["clamped_hz"]
    for i in range(n):
        pair = clamped_hz[2 * i : 2 * i + 2]
        f_ref = min(lin["clamped_modes_hz"], key=lambda f: abs(f - pair[0]))
        fft, fft_found = _peak_cell(cl["fft_match"], f_ref)
        frf, found = _peak_cell(cl["frf_match"], f_ref)
        rows.append([str(i + 1), _hz(uni[i]), _pair(*pair), fft, _offset_cell(fft_found, cl["resolution_hz"]), frf,
                     _offset_cell(found, cl["resolution_hz"])])
    lines = [
        f"**Clamped rig** (bases locked; record {cl['t1_s']:g} s, FFT resolution {cl['resolution_hz']:.4f} Hz)",
        "",
        *_table(["mode", "analytic uniform cantilever (bare beam) [Hz]", "linearised [Hz]", "",
                 "\\|FFT peak − linearised\\| (resolution) [Hz]", "",
                 "\\|FRF peak − linearised\\| (resolution) [Hz]"],
                rows, {3: "FFT peak of tip deflection", 5: "FRF peak"}),
    ]
    rows = []
    inph, anti = lin["robot_in_phase_hz"], lin["robot_anti_phase_hz"]
    for i in range(n):
        f_in = inph[i] if i < len(inph) else math.nan
        f_anti = anti[i] if i < len(anti) else math.nan
        fft, fft_found = _peak_cell(rb["fft_match"], f_in)
        frf, found = _peak_cell(rb["frf_match"], f_in)
        rows.append([str(i + 1), _hz(uni[i]), _hz(f_in), _hz(f_anti), fft, _offset_cell(fft_found, rb["resolution_hz"]),
                     frf, _offset_cell(found, rb["resolution_hz"])])
    lines += [
        "",
        f"**Robot** (upright, paper's motor law; analysed 0-{rb['analysed_until_s']:.3f} s, "
        f"FFT resolution {rb['resolution_hz']:.4f} Hz)",
        "",
        *_table(["mode", "analytic uniform cantilever (bare beam) [Hz]", "linearised, in phase [Hz]",
                 "linearised, anti-phase [Hz]", "", "\\|FFT peak − in-phase\\| (resolution) [Hz]", "",
                 "\\|FRF peak − in-phase\\| (resolution) [Hz]"],
                rows, {4: "FFT peak of tip deflection", 6: "FRF peak"}),
        "",
        f"Where the beams' peaks differ the cell gives beam 1 / beam 2 and the offset is the worse one. "
        f"Peaks are searched in the sweep band {band}. {_miss_sentence(summary)}",
        "",
        f"Robot, unstable modes (the inverted pendulum falling): "
        f"{_rates_text(summary['derived']['robot_unstable_modes'])}; "
        f"{lin['robot_n_rigid']} rigid-body modes (free travel and heading).",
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
    for name, d in summary.get("closed_loop", {}).items():
        if name not in ("straight", "turn"):
            continue
        fall = f"falls at t = {d['t_fall_s']:.3f} s" if d["fell"] else f"no fall up to {d['t1_s']:g} s"
        out.append(f"{name}, tracking controller: {fall}; final X = {_m(d['final_X_m'])}, Y = {_m(d['final_Y_m'])}, "
                   f"heading turned {d['heading_turned_rad']:.4f} rad (commanded {d['commanded_heading_rad']:.4f}), "
                   f"max |theta| = {d['peak_tilt_rad']:.4f} rad")
    if "control_compare" in summary:
        cc = summary["control_compare"]
        out.append("controllers, stays up over " + f"{cc['settings']['n_draws']} draws: "
                   + ", ".join(f"{k} {v:.3g}" for k, v in cc["stays_up"].items()))
    return out


def _zeta_shift(summary: dict) -> str:
    shifts = summary["derived"]["displacement_peak_shift_percent"]
    return " and ".join(f"{x:.2g} % (mode {i + 1})" for i, x in enumerate(shifts))


def _heading_prose(tu: dict) -> str:
    """The turn's heading as Fig 10 draws it: which way first, where it turns back, where it ends."""
    e, h = tu["early_t_s"], tu["heading"]
    th1, th2 = tu["early"]["tilt_rad"]
    fin1, fin2 = tu["final_tilt_rad"]
    text = (f"In the turn the weaker step on beam 2 leaves θ1 {'>' if th1 > th2 else '<'} θ2 "
            f"(at t = {e:g} s: {th1:.5f} vs {th2:.5f} rad; θ1 − θ2 = {(fin1 - fin2) * 1e3:.4g} mrad at the last sample, "
            f"Fig 10b). The heading (Fig 10a, φ > 0 to the left) goes to the {h['extreme_side']} first: its largest "
            f"excursion is {_mrad(h['extreme_rad'])} at t = {h['extreme_t_s']:.3f} s")
    if h["reversal_t_s"] is not None:
        text += (f"; then it turns back, crosses zero at t = {h['reversal_t_s']:.3f} s and ends at "
                 f"{_mrad(h['final_rad'])}, to the {h['final_side']}, at the last sample (t = {h['final_t_s']:.3f} s")
    else:
        text += f", and it ends at {_mrad(h['final_rad'])}, to the {h['final_side']} (t = {h['final_t_s']:.3f} s"
    return text + (", the fall)." if tu["fell"] else ", the horizon).")


def _runs_prose(summary: dict) -> str:
    """What the step runs show, worded from their numbers."""
    st, tu = summary["straight"], summary["turn"]
    e = st["early_t_s"]
    fitted = st["fitted_growth_rate_per_s"]
    parts = [
        f"What the runs show. The step bends the beams forward (up to {_um(max(st['early']['max_abs_tip_deflection_m']))} "
        f"at the tip in the first {e:g} s) and they ring at the first beam mode. The open-loop robot is an inverted "
        f"pendulum: its upright state has an unstable tilt mode (linearised "
        f"{_rates_text([summary['derived']['straight_unstable_mode']])}; a straight-line fit of log |θ1| over "
        f"{st['fit_window_s'][0]:g}-{st['fit_window_s'][1]:g} s of the simulated straight run gives {fitted:.3f} 1/s; "
        "Fig 7b draws the linearised slope over the simulated |θ|).",
    ]
    if st["fell"]:
        parts.append(f"The small lean the step gives grows until the robot falls at t = {st['t_fall_s']:.3f} s.")
    else:
        parts.append(f"It has not fallen by the {st['t1_s']:g} s horizon.")
    direction = "backwards (X < 0)" if st["final_X_m"] < 0 else "forwards (X > 0)"
    parts.append(
        f"The paper's motor law, {summary['params']['k_theta']:g} V per radian of tilt, gives at most "
        f"{st['max_abs_motor_voltage_V']:.4f} V, and the bases roll {direction} as the beams tip forwards."
    )
    parts.append(
        f"In the straight run the input is symmetric: |Y| stays below {_mm(st['max_abs_Y_m'])} and |φ| below "
        f"{_mrad(st['max_abs_heading_rad'])} (rounding)."
    )
    parts.append(_heading_prose(tu))
    return " ".join(parts)


def _m(x) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.3f} m"


def _closed_fall(d: dict) -> str:
    return f"**yes**, at t = {d['t_fall_s']:.3f} s" if d["fell"] else f"no (horizon {d['t1_s']:g} s)"


def _closed_loop_settings(summary: dict, solver: str) -> list[str]:
    """The closed-loop runs' rows of the settings table (none in an older summary)."""
    if "closed_loop" not in summary:
        return []
    rows = []
    for name, figs, steps in (("straight", "Figs 12, 14", "V1 = V2 = 1 V steps"),
                              ("turn", "Figs 13-14", "V1 = 1 V, V2 = 0.9 V steps")):
        d = summary["closed_loop"][name]
        c = d["command"]
        cmd = f"{c['speed_m_per_s']:g} m/s" + (f", {c['yaw_rate_rad_per_s']:g} rad/s from t = {c['turn_at_s']:g} s"
                                                 if c["yaw_rate_rad_per_s"] else "")
        rows.append(f"| {name}{' run' if name == 'straight' else ''}, closed loop ({figs}) | robot, tracking controller "
                    f"({cmd}) | {steps} at t = 0 | {d['t1_s']:g} s | {d['n_samples']} | {solver} |")
    return rows


def closed_loop_section(summary: dict) -> list[str]:
    """The straight run and the turn under the tracking controller: table, figures, prose (markdown lines)."""
    cl = summary["closed_loop"]
    st, tu = cl["straight"], cl["turn"]
    cs, ct = st["command"], tu["command"]
    err = tu["heading_error_percent"]

    def both(key, fmt):
        return f"| {fmt(st[key])} | {fmt(tu[key])} |"

    rows = [
        "| quantity | straight run, closed loop | turn, closed loop |",
        "|---|---|---|",
        f"| command | {cs['speed_m_per_s']:g} m/s (ramp {cs['ramp_s']:g} s) | {ct['speed_m_per_s']:g} m/s, then "
        f"{ct['yaw_rate_rad_per_s']:g} rad/s from t = {ct['turn_at_s']:g} s (ramps {ct['ramp_s']:g} s) |",
        f"| falls | {_closed_fall(st)} | {_closed_fall(tu)} |",
        f"| final X, Y (t = {st['t_last_sample_s']:g} s / {tu['t_last_sample_s']:g} s) | {_m(st['final_X_m'])}, "
        f"{_m(st['final_Y_m'])} | {_m(tu['final_X_m'])}, {_m(tu['final_Y_m'])} |",
        f"| reference X_r, Y_r there | {_m(st['reference_final_X_m'])}, {_m(st['reference_final_Y_m'])} | "
        f"{_m(tu['reference_final_X_m'])}, {_m(tu['reference_final_Y_m'])} |",
        "| distance to the reference point " + both("final_distance_to_reference_m", lambda x: f"{x * 1e3:.3g} mm"),
        "| distance rolled along the heading " + both("distance_rolled_m", _m),
        "| forward speed at the end " + both("final_speed_m_per_s", lambda x: f"{x:.4f} m/s"),
        f"| heading turned (commanded) | {st['heading_turned_rad']:.3g} rad (0) | {tu['heading_turned_rad']:.4f} rad, "
        f"{math.degrees(tu['heading_turned_rad']):.1f}° ({tu['commanded_heading_rad']:.4f} rad"
        + (f", error {err:+.2g} %" if err is not None else "") + ") |",
        "| peak tilt max \\|θ_j\\| " + both("peak_tilt_rad", lambda x: f"{x:.4f} rad ({math.degrees(x):.2f}°)"),
        "| max tip deflection \\|w1\\|, \\|w2\\| | "
        + " | ".join(f"{_um(d['max_abs_tip_deflection_m'][0])}, {_um(d['max_abs_tip_deflection_m'][1])}" for d in (st, tu))
        + " |",
        "| max motor voltage \\|V_a\\| " + both("max_abs_motor_voltage_V", lambda x: f"{x:.3f} V"),
        "| solver steps " + both("n_steps", str),
    ]
    verdict = []
    for name, d in (("straight run", st), ("turn", tu)):
        if d["fell"]:
            verdict.append(f"In the {name} the robot **falls** at t = {d['t_fall_s']:.3f} s.")
    if not verdict:
        verdict.append("Neither run falls.")
    prose = (
        "The same patch steps as the paper's runs (Figs 6-11), with the paper's motor law replaced by the tracking "
        f"controller of `twfbip simulate --scenario drive` ({cl['controller']}: docs/control.md, *Tracking*). "
        f"In the straight run the robot drives {_m(st['final_X_m'])} in X in {st['t_last_sample_s']:g} s "
        f"(the reference: {_m(st['reference_final_X_m'])}) while it balances, leaning at most "
        f"{st['peak_tilt_rad']:.4f} rad; in the turn it drives {ct['speed_m_per_s']:g} m/s, turns from "
        f"t = {ct['turn_at_s']:g} s and its heading turns {tu['heading_turned_rad']:.4f} rad against "
        f"{tu['commanded_heading_rad']:.4f} rad commanded. " + " ".join(verdict)
        + " The open-loop runs move millimetres before they fall (Figs 8 and 11); these move metres."
    )
    return [
        "## Under the controller: the straight run and the turn while balancing",
        "",
        "\n".join(rows),
        "",
        prose,
        "",
        f"- **Fig 12** (`{FIGURES[8][0]}`): the straight run under the controller: (a) X [m] against the reference, "
        "(b) forward speed against the command, (c) base tilts, (d) motor voltages.",
        f"- **Fig 13** (`{FIGURES[9][0]}`): the turn under the controller: (a) heading against the commanded heading, "
        "(b) yaw rate against the command, (c) base tilts, (d) motor voltages.",
        f"- **Fig 14** (`{FIGURES[10][0]}`): the paths of both closed-loop runs in the X-Y plane, in metres and to "
        "scale, with the reference paths dashed.",
        "",
        f"![Fig 12]({FIGURES[8][0]})",
        "",
        f"![Fig 13]({FIGURES[9][0]})",
        "",
        f"![Fig 14]({FIGURES[10][0]})",
        "",
    ]


def _spread_text(spread: dict) -> str:
    names = {"K_t": "K_t", "R_a": "R_a", "zeta": "every ζ", "m_w": "m_w", "m_b": "m_b"}
    return ", ".join(f"{names.get(k, k)} ±{v:g} %" for k, v in spread.items())


def control_compare_section(summary: dict) -> list[str]:
    """The controllers compared (experiments.control_compare): table, robustness, worst draws (markdown lines)."""
    cc = summary["control_compare"]
    c = cc["settings"]
    lines = [
        "## Controllers compared (experiments.control_compare)",
        "",
        f"From θ1 = θ2 = {c['tilt_rad']:g} rad at rest, {c['t1_s']:g} s, {c['n_samples']} samples, n = {c['n_modes']} "
        f"mode per beam, {c['solver']}. The row is the nominal parameters (`Params.paper({c['n_modes']})`); "
        f"`stays_up` is the fraction of {c['n_draws']} parameter draws (uniform, independent: {_spread_text(c['spread_percent'])} "
        f"about the nominal values; seed {c['seed']}) that do not fall within {c['t1_s']:g} s. Settling: every later "
        "|θ_j| below 5 % of the start's largest tilt (nan: it fell). "
        + ("The gradient-tuned gain is that of `" + c["gains_file"] + "`." if c.get("gains_file") else
           "No gradient-tuned gain here: `twfbip reproduce --gains FILE.json` (from `twfbip control tune`) adds it."),
        "",
        cc["markdown_table"],
        "",
        "Worst draw per controller (the first that fell, else the largest peak tilt, the latest settling among "
        "equal peaks; the drawn values; draws are numbered from 0):",
        "",
    ]
    labels = list(next(iter(cc["worst"].values()))["params"])
    lines += ["| controller | draw | fell | peak tilt [rad] | settling [s] | " + " | ".join(labels) + " |",
              "|" + "---|" * (5 + len(labels))]
    for name, w in cc["worst"].items():
        settle = "—" if w["settling_s"] is None else f"{w['settling_s']:.3g}"
        lines.append(f"| {name} | {w['draw']} | {'yes' if w['fell'] else 'no'} | {w['peak_tilt_rad']:.4g} | {settle} | "
                     + " | ".join(f"{w['params'][k]:.4g}" for k in labels) + " |")
    lines += ["", "In the ensemble the fall is reported at the end of the solver step that crossed π/2, so a "
              "fallen run's peak tilt (the nominal row's too) can exceed π/2 a little.", ""]
    return lines


def render(summary: dict, convergence_md: str | None = None) -> str:
    s = summary["settings"]
    sw, st, tu = summary["sweep"], summary["straight"], summary["turn"]
    cl, rb = sw["clamped"], sw["robot"]
    d = summary["derived"]
    solver = f"{s['solver']}, rtol = {s['rtol']:g}, atol = {s['atol']:g}"
    band = f"{sw['band_hz'][0]:g}-{sw['band_hz'][1]:g} Hz"
    fall_robot_sweep = (f"falls at t = {rb['t_fall_s']:.3f} s" if rb["fell"]
                        else f"does not fall within its {rb['t1_s']:g} s horizon")
    md = [
        "# The paper's section IV, reproduced",
        "",
        f"Written by `{summary['command']}` (twfbip-jax {summary['version']}) in {summary['timing_s']['total_s']:.1f} s. "
        f"Parameters: the paper's Table I with the assumed values that the project's model page, `docs/model.md`, "
        f"documents (`Params.paper({s['n_modes']})`), "
        f"n = {s['n_modes']} assumed modes per beam (uniform clamped-free basis, as the paper)"
        + (", **quick mode** (short clamped-rig sweep)." if s["quick"] else "."),
        "",
        "## Settings",
        "",
        "| scenario | rig | input | horizon | output samples | solver |",
        "|---|---|---|---|---|---|",
        f"| sweep (Figs 4-5) | clamped (bases locked) | linear chirp {band}, {sw['amplitude_V']:g} V on both patches, "
        f"{cl['chirp_s']:g} s, then 0 V | {cl['t1_s']:g} s ({cl['chirp_s']:g} s chirp + {d['clamped_tail_s']:g} s free decay) "
        f"| {cl['sample_hz']:g} Hz | {solver} |",
        f"| sweep (Figs 4-5) | robot, paper's motor law | linear chirp {band}, {sw['amplitude_V']:g} V on both patches, "
        f"{rb['chirp_s']:g} s, then 0 V | {rb['t1_s']:g} s, analysed 0-{rb['analysed_until_s']:.3f} s "
        f"| {rb['sample_hz']:g} Hz | {solver} |",
        f"| straight run (Figs 6-8) | robot, paper's motor law | V1 = V2 = 1 V steps at t = 0 | {st['t1_s']:g} s "
        f"(stops at the fall) | {st['n_samples']} | {solver} |",
        f"| turn (Figs 9-11) | robot, paper's motor law | V1 = 1 V, V2 = 0.9 V steps at t = 0 | {tu['t1_s']:g} s "
        f"(stops at the fall) | {tu['n_samples']} | {solver} |",
        *_closed_loop_settings(summary, solver),
        "",
        "All runs start at rest, upright and undeformed. The paper's motor law is its eq 46, "
        f"`V_aj = {summary['params']['k_theta']:g} max(θ_j, 0)` V. A run stops when a base tilt reaches π/2 (the beam on the ground).",
        "",
        "## Natural frequencies, three ways",
        "",
        frequency_tables(summary),
        "",
        "How each column is found:",
        "",
        "- *analytic uniform cantilever*: `β_i² / L² · sqrt(E_b I_b / (ρ_b A_b)) / 2π` of the bare beam "
        f"(no patch). The patch stiffens the root {summary['params']['L_p'] * 1e3:g} mm of the beam, which raises "
        "every mode above these values.",
        "- *linearised*: undamped modes of the model about upright rest (`natural_frequencies`), on each rig. "
        "On the robot, the *in-phase* modes (both sides alike: the planar rig's) are the ones equal voltages on both "
        "patches excite; the *anti-phase* ones stay silent in this symmetric sweep. In Fig 5 (d)-(f) the anti-phase "
        "lines (red, dotted) lie on the in-phase ones (green, dashed): the two differ by at most "
        f"{summary['derived']['in_anti_phase_split_hz']:.3f} Hz, less than a line's width at this scale.",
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
        f"and anti-phase modes (they differ by at most {summary['derived']['in_anti_phase_split_hz']:.3f} Hz), and its chirp is "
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
        _runs_prose(summary),
        "",
        *(closed_loop_section(summary) if "closed_loop" in summary else []),
        *(control_compare_section(summary) if "control_compare" in summary else []),
        "## Horizons: what was chosen and why",
        "",
        "The paper gives no sweep duration, no horizon and no tolerances (and its figures are not in the source "
        "text), so these are choices:",
        "",
        f"- Clamped sweep: the scenario's {cl['chirp_s']:g} s chirp"
        + (" (quick mode: shortened)" if s["quick"] else " (the `sweep` scenario's default)")
        + f", then {d['clamped_tail_s']:g} s at 0 V so that the ringing after the sweep is in the record: "
        f"resolution {cl['resolution_hz']:.4f} Hz, with {cl['sample_hz']:g} samples per second ({d['clamped_samples_per_period_at_top']:g} per period at the top of the band).",
        f"- Robot sweep: a {rb['chirp_s']:g} s chirp, the whole band before the tilt grows; horizon {rb['t1_s']:g} s "
        f"({rb['n_samples']} samples, as the other robot runs, so that all robot runs share one compiled solve); "
        f"analysed up to |θ| = {s['robot_tilt_analysed']:g} rad, where sin θ ≈ θ within "
        f"{d['small_angle_error_percent']:.2g} %.",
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
        *[f"| [{Path(name).with_suffix('.csv')}]({Path(name).with_suffix('.csv')}) | the numbers {what.split(':')[0]} "
          "plots, in its units (column names end in the unit: `t_s`, `phi_mrad`) |" for name, what in FIGURES],
        "| [straight.csv](straight.csv), [turn.csv](turn.csv) | all coordinates and rates, tip deflections, voltages, "
        "torques, F_s; empty after the fall. `qj_i` are the modal coordinates of beam j [m] |",
        *(["| [straight_closed_loop.csv](straight_closed_loop.csv), [turn_closed_loop.csv](turn_closed_loop.csv) | "
           "the same columns for the closed-loop runs (Figs 12-14) |"] if "closed_loop" in summary else []),
        *(["| [convergence.png](convergence.png) | convergence in the number of modes (experiments.convergence) |"]
          if summary.get("convergence") is not None else []),
        "| [summary.json](summary.json) | every number of this report, machine-readable |",
        "",
        MODAL_NOTE,
        "",
        f"Wall time: sweep {summary['timing_s']['sweep_s']:.1f} s, straight run {summary['timing_s']['straight_s']:.1f} s, "
        f"turn {summary['timing_s']['turn_s']:.1f} s"
        + (f", closed-loop runs {summary['timing_s']['closed_loop_s']:.1f} s, controller comparison "
           f"{summary['timing_s']['control_compare_s']:.1f} s" if "closed_loop_s" in summary["timing_s"] else "")
        + " (compiles included).",
        "",
    ]
    return "\n".join(md)


def write_report(path: Path, summary: dict, convergence_md: str | None = None) -> Path:
    return output.write_text(path, render(summary, convergence_md))
