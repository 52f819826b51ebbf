"""The numbers the report's prose states that are not measured directly: derived from the summary.

`reproduce` stores them in `summary.json` under `derived`, and `report` words its
sentences from them, so that a program can check every number a reader sees
against the data (`tests/test_figures.py`). Pure functions of the summary dict.
"""

from __future__ import annotations

import math


def rates(growth_per_s: list[float]) -> list[dict]:
    """An unstable mode's rate in the two ways the text gives it.

    time_constant_s = 1/rate (the tilt multiplies by e); doubling_time_s = ln 2/rate.
    """
    return [{"growth_rate_per_s": g, "time_constant_s": 1.0 / g, "doubling_time_s": math.log(2.0) / g}
            for g in growth_per_s]


def peak_misses(sweep: dict) -> list[dict]:
    """Every spectrum peak farther from its linearised frequency than the record's resolution."""
    misses = []
    for rig in ("clamped", "robot"):
        d = sweep[rig]
        for kind in ("fft", "frf"):
            for beam, matches in enumerate(d[f"{kind}_match"]):
                for m in matches:
                    if not m["within_resolution"]:
                        misses.append({"rig": rig, "kind": kind, "beam": beam + 1, "reference_hz": m["reference_hz"],
                                       "peak_hz": m["peak_hz"], "offset_hz": m["offset_hz"],
                                       "resolution_hz": d["resolution_hz"]})
    return misses


def displacement_peak_shift_percent(zeta: list[float]) -> list[float]:
    """How far below f_n a displacement response peaks, `f_n sqrt(1 - 2 zeta^2)`, in percent."""
    return [100.0 * (1.0 - math.sqrt(1.0 - 2.0 * z * z)) for z in zeta]


def derive(summary: dict) -> dict:
    """The derived numbers of a `reproduce` summary (frequencies in Hz, times in s)."""
    sw, st = summary["sweep"], summary["straight"]
    lin, cl = sw["linearised"], sw["clamped"]
    inph, anti = lin["robot_in_phase_hz"], lin["robot_anti_phase_hz"]
    limit = summary["settings"]["robot_tilt_analysed"]
    return {
        "robot_unstable_modes": rates(lin["robot_growth_rate_per_s"]),
        "straight_unstable_mode": rates([st["growth_rate_per_s"]])[0],
        "peak_misses": peak_misses(sw),
        "displacement_peak_shift_percent": displacement_peak_shift_percent(summary["params"]["zeta"][0][:2]),
        "in_anti_phase_split_hz": max((abs(a - b) for a, b in zip(inph, anti)), default=math.nan),
        "clamped_tail_s": cl["t1_s"] - cl["chirp_s"],
        "clamped_samples_per_period_at_top": cl["sample_hz"] / sw["band_hz"][1],
        # 1 - sin(theta)/theta at the robot sweep's analysis limit: how small "small" is.
        "small_angle_error_percent": 100.0 * (1.0 - math.sin(limit) / limit),
    }
