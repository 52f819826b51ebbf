"""Frequency sweep (paper Figs 4-5): a chirp on both patches, spectra of the response.

Run on two rigs. On the clamped rig (bases locked: the beams alone) the chirp
(`sweep` scenario: linear, 1-50 Hz, 1 V) lasts `clamped_chirp_s` and the record
goes on through `clamped_tail_s` of free decay, so the spectrum resolution is
`1 / (chirp + tail)`. On the robot, with the paper's motor law, the upright
state is unstable and the robot falls within a few seconds, before a 20 s sweep
would pass even 15 Hz; its chirp is therefore `robot_chirp_s` long, and the
record is analysed only up to the time a base tilt first reaches
`robot_tilt_analysed` (small angles: the regime the linearisation describes).

For each rig: the amplitude spectrum (Hann window) of the tip deflections (and
of the base tilts on the robot), its most prominent peaks, and the frequency
response `W_tip / V` as output over input spectrum, compared with the natural
frequencies of the linearisation and of the analytic uniform cantilever.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

import twfbip_jax as tj
from twfbip_jax.analysis import spectrum as sp

from . import output, plotting
from .runs import shared_robot_input
from .settings import Settings

SCENARIO = tj.get_scenario("sweep")
F0_HZ = float(tj.inputs.scenarios.SWEEP_F0_HZ)
F1_HZ = float(tj.inputs.scenarios.SWEEP_F1_HZ)
AMPLITUDE_V = float(tj.inputs.scenarios.SWEEP_AMPLITUDE_V)


@dataclasses.dataclass(frozen=True)
class RigSweep:
    """One rig's sweep: the record, the analysed part, its spectra and peaks (per beam)."""

    rig: tj.AbstractRig
    chirp_s: float
    t1: float
    t: np.ndarray
    piezo_voltage: np.ndarray
    tip_deflection: np.ndarray
    tilt: np.ndarray
    valid: np.ndarray
    fell: bool
    t_fall: float
    n_steps: int
    analysed_until: float
    spectrum: sp.Spectrum
    tilt_spectrum: sp.Spectrum | None
    frf: sp.FrequencyResponse
    fft_peaks: tuple[list[sp.Peak], list[sp.Peak]]
    frf_peaks: tuple[list[sp.Peak], list[sp.Peak]]
    tilt_peaks: tuple[list[sp.Peak], list[sp.Peak]] | None


def _distinct(freqs: np.ndarray, rel: float = 1e-6) -> np.ndarray:
    """Merge frequencies equal to `rel` (the two identical beams of the clamped rig)."""
    out: list[float] = []
    for f in np.sort(np.asarray(freqs, dtype=float)):
        if not out or abs(f - out[-1]) > rel * f:
            out.append(float(f))
    return np.asarray(out)


def linearised_frequencies(params: tj.Params, model: tj.Model = tj.Model()) -> dict:
    """Natural frequencies three ways' reference: linearisation on each rig, analytic cantilever.

    `model`: the basis and switches, put on each rig. `robot_in_phase` are the robot's
    modes in which both sides move alike (those of the planar rig, which ties them);
    equal voltages on both patches excite only these.
    """
    n = params.n_modes
    clamped, robot, planar = (
        tj.natural_frequencies(params, dataclasses.replace(model, rig=rig))
        for rig in (tj.Clamped(), tj.Robot(), tj.Planar())
    )
    in_phase = np.asarray(planar["freq_hz"])
    robot_hz = np.asarray(robot["freq_hz"])
    anti = np.asarray([f for f in robot_hz if np.min(np.abs(in_phase - f)) > 1e-6 * f])
    return {
        "clamped_hz": np.asarray(clamped["freq_hz"]),
        "clamped_modes_hz": _distinct(clamped["freq_hz"]),
        "robot_hz": robot_hz,
        "robot_in_phase_hz": in_phase,
        "robot_anti_phase_hz": anti,
        "robot_growth_rate_per_s": np.asarray(robot["growth_rate_per_s"]),
        # The symmetric sweep drives only the in-phase (planar) unstable mode.
        "robot_in_phase_growth_per_s": np.asarray(planar["growth_rate_per_s"]),
        "robot_n_rigid": int(robot["n_rigid"]),
        "uniform_cantilever_hz": np.asarray(tj.uniform_cantilever_hz(params, tj.uniform_beta_L(n))),
    }


def _in_band(freqs) -> np.ndarray:
    f = np.asarray(freqs, dtype=float)
    return f[(f >= F0_HZ) & (f <= F1_HZ)]


def _peaks_per_beam(freq_hz, values, n_peaks: int) -> tuple[list[sp.Peak], list[sp.Peak]]:
    mag = np.nan_to_num(np.abs(values))
    return tuple(
        sp.find_peaks(freq_hz, mag[:, j], f_min=F0_HZ, f_max=F1_HZ, n_peaks=max(n_peaks, 1)) for j in range(2)
    )


def run_rig(params: tj.Params, rig: tj.AbstractRig, settings: Settings, n_peaks: int, growth_rates=()) -> RigSweep:
    """Simulate the sweep on `rig` (the clamped rig, or the robot) and analyse it.

    A rig whose bases can tilt (`rig.can_fall`: the robot) is unstable upright: its chirp is
    short and its record is analysed until the tilt reaches `robot_tilt_analysed`, with
    `growth_rates` (its unstable rates [1/s]) removed first. A rig with locked bases
    takes the whole chirp and free decay.
    """
    if not rig.can_fall:
        chirp_s, t1 = settings.clamped_chirp_s, settings.clamped_chirp_s + settings.clamped_tail_s
        K = int(round(t1 * settings.sample_hz)) + 1
        piezo = SCENARIO.piezo(chirp_s)
    else:
        # The step runs' input type and sample count: one compiled solve for all robot runs.
        chirp_s, t1 = settings.robot_chirp_s, settings.robot_t1
        K = settings.run_samples
        piezo = shared_robot_input(SCENARIO.piezo(chirp_s))
    sim = tj.simulate(params, piezo, SCENARIO.motor(), model=settings.on(rig), options=settings.options,
                      t1=t1, n_samples=K)
    t = np.asarray(sim.t)
    dt = float(t[1] - t[0])
    valid = np.asarray(sim.valid, dtype=bool)
    V = np.asarray(sim.piezo_voltage)
    w = np.asarray(sim.tip_deflection)
    tilt = np.asarray(sim.q[:, 3:5])
    if not rig.can_fall:
        end = K
        w_an, tilt_an = w, None
        detrend = "mean"
    else:
        big = ~valid | (np.nan_to_num(np.max(np.abs(tilt), axis=1), nan=np.inf) >= settings.robot_tilt_analysed)
        end = int(np.flatnonzero(big)[0]) if big.any() else K
        # The record is cut while the robot tips over: subtract the unstable mode's
        # exponential (rate from the linearisation) with a linear trend, or its
        # divergence leaks over the whole beam band.
        w_an = sp.remove_growth(w[:end], dt, growth_rates)
        tilt_an = sp.remove_growth(tilt[:end], dt, growth_rates)
        detrend = "none"
    if end < 64:
        raise RuntimeError(f"sweep on the {rig.name} rig: only {end} samples before the tilt reached the analysis limit")
    spectrum = sp.amplitude_spectrum(w_an[:end], dt, window="hann", detrend=detrend)
    # Output over input of the whole record, untapered: the input is a transient that
    # ends inside the record, and a taper would weigh its frequencies unevenly.
    frf = sp.spectral_ratio(V[:end, 0], w_an[:end], dt, window="rectangular")
    tilt_spectrum = None if tilt_an is None else sp.amplitude_spectrum(tilt_an, dt, window="hann", detrend="none")
    return RigSweep(
        rig=rig, chirp_s=chirp_s, t1=t1, t=t, piezo_voltage=V, tip_deflection=w, tilt=tilt, valid=valid,
        fell=bool(sim.fell), t_fall=float(sim.t_fall), n_steps=int(sim.n_steps), analysed_until=float(t[end - 1]),
        spectrum=spectrum, tilt_spectrum=tilt_spectrum, frf=frf,
        fft_peaks=_peaks_per_beam(spectrum.freq_hz, spectrum.amplitude, n_peaks),
        frf_peaks=_peaks_per_beam(frf.freq_hz, frf.H, n_peaks),
        tilt_peaks=None if tilt_spectrum is None else _peaks_per_beam(tilt_spectrum.freq_hz, tilt_spectrum.amplitude, n_peaks),
    )


def match_peaks(reference_hz, peaks: list[sp.Peak], resolution_hz: float) -> list[dict]:
    """For each reference frequency in the band, the nearest peak found and the offset."""
    rows = []
    for f in _in_band(reference_hz):
        if peaks:
            p = min(peaks, key=lambda p: abs(p.freq_hz - f))
            rows.append({"reference_hz": float(f), "peak_hz": p.freq_hz, "offset_hz": p.freq_hz - float(f),
                         "within_resolution": bool(abs(p.freq_hz - f) <= resolution_hz)})
        else:
            rows.append({"reference_hz": float(f), "peak_hz": math.nan, "offset_hz": math.nan, "within_resolution": False})
    return rows


def _chirp_frequency(t, chirp_s):
    return np.where(t <= chirp_s, F0_HZ + (F1_HZ - F0_HZ) * t / chirp_s, np.nan)


def plot_input(clamped: RigSweep, robot: RigSweep, path: Path) -> Path:
    fig, axes = plotting.figure(2, 1, height=6.4)
    data = {}
    handles = {}
    for ax, run, name in ((axes[0, 0], clamped, "clamped rig"), (axes[1, 0], robot, "robot")):
        t, V = plotting.finite_until(run.t, run.valid, run.piezo_voltage)
        f_inst = _chirp_frequency(t, run.chirp_s)
        ax.plot(t, V[:, 0], color="tab:blue", linewidth=0.4, label="$V_1 = V_2$ (both patches)")
        ax.set_ylabel("piezo voltage [V]")
        ax.set_ylim(-1.3 * AMPLITUDE_V, 1.3 * AMPLITUDE_V)
        ax.set_xlim(0, run.t1)
        ax.set_xlabel("time t [s]")
        twin = ax.twinx()
        twin.plot(t, f_inst, color="k", linewidth=1.2, linestyle="--", label="instantaneous frequency")
        twin.set_ylabel("frequency [Hz]")
        twin.set_ylim(0, 1.1 * F1_HZ)
        twin.grid(False)
        title = f"({'ab'[run.rig.can_fall]}) {name}: {run.chirp_s:g} s chirp, then {run.t1 - run.chirp_s:g} s at 0 V"
        prefix = run.rig.name + "_"
        data.update({prefix + "t_s": t, prefix + "V1_V": V[:, 0], prefix + "frequency_Hz": f_inst})
        if run.rig.can_fall:
            tilt = float(np.max(np.abs(run.tilt[run.t <= run.analysed_until])))
            ax.axvline(run.analysed_until, color="tab:green", linewidth=1.2,
                       label=f"robot analysed up to {run.analysed_until:.2f} s ($|\\theta| \\leq$ {tilt:.2g} rad)")
            plotting.mark_fall(ax, run.t_fall, text_y=0.1)
            data.update({"robot_analysed_until_s": [run.analysed_until], "robot_max_abs_tilt_analysed_rad": [tilt]})
            if run.fell:
                data["robot_t_fall_s"] = [run.t_fall]
            else:
                title += " (no fall within the horizon)"
        ax.set_title(title)
        for a in (ax, twin):
            for h, l in zip(*a.get_legend_handles_labels()):
                handles.setdefault(l, h)
    # Below the panels: inside, a legend would hide the top of the frequency ramp.
    fig.legend(list(handles.values()), list(handles.keys()), loc="outside lower center", ncol=2)
    fig.suptitle(f"Fig 4 - sweep input: linear chirp {F0_HZ:g}-{F1_HZ:g} Hz, {AMPLITUDE_V:g} V amplitude")
    return output.save_figure(fig, path, data)


def _mark_frequencies(ax, freqs, *, color, linestyle, label):
    for i, f in enumerate(_in_band(freqs)):
        ax.axvline(f, color=color, linestyle=linestyle, linewidth=1.1, label=label if i == 0 else None, zorder=1)


# The two lines of a spectrum panel: the beams' tip deflections, or (Fig 5f) the base tilts.
BEAM_LABELS = ("beam 1", "beam 2")
TILT_LABELS = ("$\\theta_1$ (base 1)", "$\\theta_2$ (base 2)")
# One legend entry per side for both kinds of line: the tilt panel's curves share the beams' styles.
SIDE_LABELS = ("side 1 (right): beam 1, or $\\theta_1$ in (f)", "side 2 (left): beam 2, or $\\theta_2$ in (f)")
# Each kind of natural frequency its own style: two of them share panels (d)-(f) and the legend.
MARKERS = {
    "clamped": dict(color="k", linestyle="-", label="linearised, clamped rig"),
    "uniform": dict(color="0.55", linestyle="-.", label="analytic uniform cantilever (bare beam)"),
    "in_phase": dict(color="tab:green", linestyle="--", label="linearised, robot, in phase"),
    "anti_phase": dict(color="tab:red", linestyle=":", label="linearised, robot, anti-phase (beside the in-phase lines)"),
}


def _in_phase_split(in_phase, anti_phase) -> float:
    """The largest distance [Hz] from an in-band anti-phase frequency to the nearest in-phase one."""
    near = [min(abs(a - f) for f in in_phase) for a in _in_band(anti_phase)] if len(in_phase) else []
    return max(near, default=math.nan)


def _spectrum_panel(ax, freq, values, peaks, scale, unit, title, names=BEAM_LABELS):
    for j in range(2):
        style = dict(plotting.BEAM_STYLE[j], label=SIDE_LABELS[j])
        ax.semilogy(freq, scale * np.abs(values[:, j]), linewidth=1.0, **style)
        for p in peaks[j]:
            ax.plot(p.freq_hz, scale * p.amplitude, marker="o" if j == 0 else "x", color=style["color"],
                    markersize=7 if j == 0 else 6, markerfacecolor="none" if j == 0 else None, linestyle="none",
                    label=f"peak found, side {j + 1}")
    ax.set_xlim(0, 1.1 * F1_HZ)
    ax.set_ylabel(unit)
    ax.set_title(title)
    # The y range of the sweep band: below 1 Hz the robot's slow fall (and on both
    # rigs the mean) would set the scale.
    band = (freq >= F0_HZ) & (freq <= 1.1 * F1_HZ)
    v = scale * np.abs(values[band])
    v = v[np.isfinite(v) & (v > 0)]
    ax.set_ylim(max(v.min(), v.max() * 1e-5) / 2, v.max() * 4)
    # The peaks under the axis, not on it, where a box would hide a frequency line.
    note = ", ".join(f"{p.freq_hz:.2f}" for p in peaks[0])
    ax.set_xlabel(f"frequency [Hz]\npeaks found ({names[0]}): {note} Hz")


def _spectrum_data(prefix: str, freq, values, peaks, scale: float, unit: str, names: tuple[str, str]) -> dict:
    """The columns of one spectrum panel: frequency, both lines, the peaks marked."""
    cols = {f"{prefix}_f_Hz": freq}
    for j, name in enumerate(names):
        cols[f"{prefix}_{name}_{unit}"] = scale * np.abs(values[:, j])
        cols[f"{prefix}_{name}_peak_Hz"] = [p.freq_hz for p in peaks[j]]
        cols[f"{prefix}_{name}_peak_{unit}"] = [scale * p.amplitude for p in peaks[j]]
    return cols


def _table_panel(ax, clamped: RigSweep, robot: RigSweep, lin: dict) -> None:
    """The peaks against the linearised and analytic frequencies, as text (beam 1)."""
    ax.axis("off")
    rows = [f"{'':9s}{'uniform':>9s}{'linear.':>9s}{'FFT':>9s}{'FRF':>9s}"]
    uni = list(lin["uniform_cantilever_hz"])
    for name, run, ref in (("clamped", clamped, lin["clamped_modes_hz"]), ("robot", robot, lin["robot_in_phase_hz"])):
        fft = match_peaks(ref, run.fft_peaks[0], run.spectrum.record_hz)
        frf = match_peaks(ref, run.frf_peaks[0], run.frf.resolution_hz)
        for k, (m1, m2) in enumerate(zip(fft, frf)):
            f_uni = uni[k] if k < len(uni) else math.nan
            rows.append(f"{name if k == 0 else '':9s}{f_uni:9.3f}{m1['reference_hz']:9.3f}"
                        f"{m1['peak_hz']:9.3f}{m2['peak_hz']:9.3f}")
        rows.append(f"{'':9s}resolution {run.spectrum.record_hz:.3f} Hz")
        rows.append("")
    legend = ("uniform: analytic bare-beam cantilever\nlinear.: linearised model (robot: in phase)\n"
              "FFT, FRF: peaks of (a, d) and (b, e)\n\nThe clamped rig's bases are locked:\nit has no tilt spectrum.")
    ax.text(0.0, 0.97, "\n".join(rows) + "\n" + legend, family="monospace", fontsize=9.5, va="top", ha="left",
            transform=ax.transAxes)
    ax.set_title("(c) natural frequencies, beam 1 [Hz]")


def plot_spectrum(clamped: RigSweep, robot: RigSweep, lin: dict, path: Path) -> Path:
    fig, axes = plotting.figure(2, 3, height=8.4, width=14.0)
    um = 1e6
    a, b, c = axes[0]
    d, e, f = axes[1]
    until = f"0-{robot.analysed_until:.2f} s"
    beams, tilts = ("w1_tip", "w2_tip"), ("theta1", "theta2")
    panels = [  # axes, CSV prefix, frequency grid, values, peaks, y unit (label, CSV), title, line names
        (a, "a_clamped_fft", clamped.spectrum.freq_hz, clamped.spectrum.amplitude, clamped.fft_peaks,
         "tip deflection amplitude [µm]", "um", f"(a) clamped rig: FFT of tip deflection, "
         f"{clamped.spectrum.record_hz:.3f} Hz bins", BEAM_LABELS, beams),
        (b, "b_clamped_frf", clamped.frf.freq_hz, clamped.frf.H, clamped.frf_peaks, "|tip deflection / V| [µm/V]",
         "um_per_V", "(b) clamped rig: response / input spectrum (FRF)", BEAM_LABELS, beams),
        (d, "d_robot_fft", robot.spectrum.freq_hz, robot.spectrum.amplitude, robot.fft_peaks,
         "tip deflection amplitude [µm]", "um", f"(d) robot: FFT of tip deflection, {until}, "
         f"{robot.spectrum.record_hz:.2f} Hz bins", BEAM_LABELS, beams),
        (e, "e_robot_frf", robot.frf.freq_hz, robot.frf.H, robot.frf_peaks, "|tip deflection / V| [µm/V]",
         "um_per_V", f"(e) robot: response / input spectrum (FRF), {until}", BEAM_LABELS, beams),
        (f, "f_robot_tilt_fft", robot.tilt_spectrum.freq_hz, robot.tilt_spectrum.amplitude, robot.tilt_peaks,
         "base tilt amplitude [µrad]", "urad", f"(f) robot: FFT of base tilts $\\theta_1$, $\\theta_2$, {until}",
         TILT_LABELS, tilts),
    ]
    data = {}
    for ax, prefix, freq, values, peaks, ylabel, unit, title, names, csv_names in panels:
        _spectrum_panel(ax, freq, values, peaks, um, ylabel, title, names)
        data.update(_spectrum_data(prefix, freq, values, peaks, um, unit, csv_names))
    marks = (("clamped", lin["clamped_modes_hz"], (a, b)), ("uniform", lin["uniform_cantilever_hz"], (a, b)),
             ("in_phase", lin["robot_in_phase_hz"], (d, e, f)), ("anti_phase", lin["robot_anti_phase_hz"], (d, e, f)))
    # The robot's in-phase and anti-phase modes are a few hundredths of a hertz apart: the
    # legend says so, with the split, since the two lines lie on top of each other.
    split = _in_phase_split(lin["robot_in_phase_hz"], lin["robot_anti_phase_hz"])
    styles = {**MARKERS, "anti_phase": {**MARKERS["anti_phase"], "label": "linearised, robot, anti-phase (red dotted: "
                                        f"within {split:.3f} Hz of each in-phase line, so drawn on top of it)"}}
    for kind, freqs, on in marks:
        for ax in on:
            _mark_frequencies(ax, freqs, **styles[kind])
        data[f"linearised_{kind}_Hz" if kind != "uniform" else "uniform_cantilever_Hz"] = _in_band(freqs)
    _table_panel(c, clamped, robot, lin)
    handles = {}
    for ax in (a, d):
        for h, l in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(l, h)
    fig.legend(list(handles.values()), list(handles.keys()), loc="outside lower center", ncol=3, framealpha=0.9)
    fig.suptitle(f"Fig 5 - spectra under the {F0_HZ:g}-{F1_HZ:g} Hz, {AMPLITUDE_V:g} V sweep on both patches "
                 "(beam 2 moves as beam 1: its curves lie on beam 1's); robot record after removing its slow fall")
    return output.save_figure(fig, path, data)


def write_csvs(clamped: RigSweep, robot: RigSweep, out: Path) -> list[Path]:
    paths = []
    for run in (clamped, robot):
        cols = {
            "t_s": run.t, "V1_V": run.piezo_voltage[:, 0], "V2_V": run.piezo_voltage[:, 1],
            "w1_tip_m": run.tip_deflection[:, 0], "w2_tip_m": run.tip_deflection[:, 1],
        }
        if run.rig.can_fall:
            cols.update({"theta1_rad": run.tilt[:, 0], "theta2_rad": run.tilt[:, 1], "valid": run.valid,
                         "analysed": run.t <= run.analysed_until})
        paths.append(output.write_csv(out / f"sweep_{run.rig.name}.csv", cols))
        s, frf = run.spectrum, run.frf
        cols = {"f_Hz": s.freq_hz, "W1_amplitude_m": s.amplitude[:, 0], "W2_amplitude_m": s.amplitude[:, 1],
                "H1_abs_m_per_V": np.abs(frf.H[:, 0]), "H2_abs_m_per_V": np.abs(frf.H[:, 1]),
                "H1_phase_rad": np.angle(frf.H[:, 0]), "H2_phase_rad": np.angle(frf.H[:, 1])}
        if run.tilt_spectrum is not None:
            cols.update({"theta1_amplitude_rad": run.tilt_spectrum.amplitude[:, 0],
                         "theta2_amplitude_rad": run.tilt_spectrum.amplitude[:, 1]})
        paths.append(output.write_csv(out / f"spectrum_{run.rig.name}.csv", cols))
    return paths


def _peaks_json(peaks) -> list[list[float]]:
    return [[p.freq_hz for p in beam] for beam in peaks]


def summarise(clamped: RigSweep, robot: RigSweep, lin: dict) -> dict:
    """Numbers for the report and `summary.json` (frequencies in Hz)."""

    def rig_dict(run: RigSweep, reference) -> dict:
        d = {
            "chirp_s": run.chirp_s, "t1_s": run.t1, "sample_hz": 1.0 / float(run.t[1] - run.t[0]),
            "n_samples": int(run.t.size), "n_steps": run.n_steps, "fell": run.fell,
            "t_fall_s": run.t_fall if run.fell else None, "analysed_until_s": run.analysed_until,
            "resolution_hz": run.spectrum.record_hz,
            "fft_peaks_hz": _peaks_json(run.fft_peaks), "frf_peaks_hz": _peaks_json(run.frf_peaks),
            "fft_match": [match_peaks(reference, list(b), run.spectrum.record_hz) for b in run.fft_peaks],
            "frf_match": [match_peaks(reference, list(b), run.frf.resolution_hz) for b in run.frf_peaks],
            "max_abs_tip_deflection_m": float(np.nanmax(np.abs(run.tip_deflection[run.t <= run.analysed_until]))),
        }
        if run.tilt_peaks is not None:
            d["tilt_peaks_hz"] = _peaks_json(run.tilt_peaks)
            d["max_abs_tilt_analysed_rad"] = float(np.nanmax(np.abs(run.tilt[run.t <= run.analysed_until])))
        return d

    return {
        "band_hz": [F0_HZ, F1_HZ], "amplitude_V": AMPLITUDE_V,
        "linearised": {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in lin.items()},
        "clamped": rig_dict(clamped, lin["clamped_modes_hz"]),
        "robot": rig_dict(robot, lin["robot_in_phase_hz"]),
    }


def run_sweep(params: tj.Params, out_dir, settings: Settings, progress=None) -> dict:
    """Both sweeps, Figs 4-5 and their CSVs in `out_dir`; returns the summary dict."""
    out = Path(out_dir)
    say = progress or (lambda msg: None)
    say("linearisation: natural frequencies on the clamped rig, the robot and the planar rig")
    lin = linearised_frequencies(params, settings.model)
    say(f"sweep, clamped rig: {settings.clamped_chirp_s:g} s chirp + {settings.clamped_tail_s:g} s decay")
    clamped = run_rig(params, tj.Clamped(), settings, n_peaks=len(_in_band(lin["clamped_modes_hz"])))
    say(f"sweep, robot: {settings.robot_chirp_s:g} s chirp, horizon {settings.robot_t1:g} s")
    robot = run_rig(params, tj.Robot(), settings, n_peaks=len(_in_band(lin["robot_in_phase_hz"])),
                    growth_rates=lin["robot_in_phase_growth_per_s"])
    files = [plot_input(clamped, robot, out / "fig04_sweep_input.png"),
             plot_spectrum(clamped, robot, lin, out / "fig05_spectrum.png")]
    files += write_csvs(clamped, robot, out)
    summary = summarise(clamped, robot, lin)
    summary["files"] = [p.name for p in files]
    return summary
