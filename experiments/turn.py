"""Turn (paper Figs 9-11): steps of 1 V on patch 1 and 0.9 V on patch 2, the paper's motor law.

The unequal steps tilt the two bases differently, the motors (driven by the
tilts) then turn the wheels at different speeds, and the robot yaws. Run with
the straight run's horizon and sampling (one compiled solve for both); the
robot falls within it, which the figures mark.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import twfbip_jax as tj

from . import output, plotting
from .runs import RobotRun, headline, run_columns, run_scenario
from .settings import Settings
from .straight import fall_column, growth_rate, plot_tilt

MM, UM, MRAD = 1e3, 1e6, 1e3
TITLE = "turn ($V_1 = 1$ V, $V_2 = 0.9$ V steps)"


def plot_tilt_turn(run: RobotRun, path: Path, sigma: float, early_t: float) -> Path:
    return plot_tilt(run, path, sigma, early_t, TITLE, "Fig 9")


def side(heading_rad: float) -> str:
    """Which way a heading points: phi > 0 turns the robot to the left (side 2)."""
    return "left" if heading_rad > 0 else ("right" if heading_rad < 0 else "straight ahead")


def heading_course(run: RobotRun) -> dict:
    """How the heading goes, for the report's sentence and Fig 10: its extreme, reversal, end.

    `extreme`: the largest |phi| over the record (before the fall); `reversal_t_s`:
    the last time phi changes sign after the extreme (None if it never does);
    `final`: the last sample before the fall.
    """
    t, phi = plotting.finite_until(run.t, run.valid, run.coordinate("phi"))
    k = int(np.argmax(np.abs(phi)))
    after = np.sign(phi[k:])
    crossings = np.flatnonzero((after[1:] != after[:-1]) & (after[1:] != 0))
    if crossings.size:
        i = k + int(crossings[-1])  # phi[i], phi[i + 1] bracket the zero: interpolate it
        reversal = float(t[i] - phi[i] * (t[i + 1] - t[i]) / (phi[i + 1] - phi[i]))
    else:
        reversal = None
    return {
        "extreme_rad": float(phi[k]), "extreme_t_s": float(t[k]), "extreme_side": side(float(phi[k])),
        "reversal_t_s": reversal,
        "final_rad": float(phi[-1]), "final_t_s": float(t[-1]), "final_side": side(float(phi[-1])),
    }


def plot_heading(run: RobotRun, path: Path) -> Path:
    fig, axes = plotting.figure(2, 1, height=6.0)
    t, phi, tilt = plotting.finite_until(run.t, run.valid, run.coordinate("phi"), run.q[:, 3:5])
    a = axes[0, 0]
    a.plot(t, MRAD * phi, color="tab:purple", linewidth=1.4, label="heading $\\varphi$")
    a.set_xlim(0, run.t1)
    a.set_ylabel("heading $\\varphi$ [mrad]")
    a.set_xlabel("time t [s]")
    a.set_title("(a) rotation of the robot about the vertical axis (positive: to the left)")
    # The extreme and the zero crossing the report's sentence gives, marked where it says.
    course = heading_course(run)
    a.plot(course["extreme_t_s"], MRAD * course["extreme_rad"], "v", color="k", linestyle="none",
           label=f"extreme {MRAD * course['extreme_rad']:.3f} mrad at t = {course['extreme_t_s']:.3f} s "
                 f"(to the {course['extreme_side']})")
    if course["reversal_t_s"] is not None:
        a.plot(course["reversal_t_s"], 0.0, "o", color="k", markerfacecolor="none", linestyle="none",
               label=f"back through 0 at t = {course['reversal_t_s']:.3f} s")
    plotting.mark_fall(a, run.t_fall)
    a.legend(loc="lower left")
    b = axes[1, 0]
    b.plot(t, MRAD * (tilt[:, 0] - tilt[:, 1]), color="tab:brown", linewidth=1.2,
           label="$\\theta_1 - \\theta_2$")
    b.set_ylabel("$\\theta_1 - \\theta_2$ [mrad]")
    b.set_xlabel("time t [s]")
    b.set_title("(b) the difference of the base tilts (positive: base 1, the right one, leans further)")
    b.set_xlim(0, run.t1)
    plotting.mark_fall(b, run.t_fall, text=False, label=False)
    b.legend(loc="upper left")
    fig.suptitle(f"Fig 10 - {TITLE}: heading")
    data = {"t_s": t, "phi_mrad": MRAD * phi, "theta1_minus_theta2_mrad": MRAD * (tilt[:, 0] - tilt[:, 1]),
            "extreme_t_s": [course["extreme_t_s"]], "extreme_phi_mrad": [MRAD * course["extreme_rad"]],
            "reversal_t_s": [] if course["reversal_t_s"] is None else [course["reversal_t_s"]], **fall_column(run)}
    return output.save_figure(fig, path, data)


def plot_path(run: RobotRun, path: Path) -> Path:
    fig, axes = plotting.figure(1, 1, height=5.0)
    t, X, Y = plotting.finite_until(run.t, run.valid, run.coordinate("X"), run.coordinate("Y"))
    a = axes[0, 0]
    a.plot(MM * X, UM * Y, color="tab:green", linewidth=1.4, label="path of the robot centre")
    a.plot(MM * X[0], UM * Y[0], "o", color="k", label="start, t = 0")
    end = "fall" if run.fell else "end"
    a.plot(MM * X[-1], UM * Y[-1], "s", color="tab:red", label=f"{end}, t = {t[-1]:.3f} s")
    # Time marks along the path, every 0.25 s but skipping any that would crowd the
    # last one (the robot barely moves until the tilt has grown).
    # The end marker counts as a mark too, so that no label sits on it.
    span = np.array([np.ptp(MM * X) or 1.0, np.ptp(UM * Y) or 1.0])
    last = np.array([MM * X[0], UM * Y[0]])
    end_point = np.array([MM * X[-1], UM * Y[-1]])
    marks = []
    for tm in np.arange(0.25, t[-1], 0.25):
        k = int(np.searchsorted(t, tm))
        here = np.array([MM * X[k], UM * Y[k]])
        if min(np.max(np.abs(here - last) / span), np.max(np.abs(here - end_point) / span)) < 0.08:
            continue
        last = here
        marks.append((float(t[k]), *here))
        a.plot(*here, ".", color="0.3")
        a.annotate(f"{t[k]:g} s", tuple(here), textcoords="offset points", xytext=(4, 4), fontsize=8)
    a.set_xlabel("X [mm]")
    a.set_ylabel("Y [µm]")
    a.set_title("X in mm, Y in µm: the axes are not to the same scale")
    a.legend(loc="best")
    fig.suptitle(f"Fig 11 - {TITLE}: path in the X-Y plane")
    data = {"t_s": t, "X_mm": MM * X, "Y_um": UM * Y, "mark_t_s": [m[0] for m in marks],
            "mark_X_mm": [m[1] for m in marks], "mark_Y_um": [m[2] for m in marks]}
    return output.save_figure(fig, path, data)


def run_turn(params: tj.Params, out_dir, settings: Settings, progress=None) -> dict:
    """The turn: Figs 9-11 and `turn.csv` in `out_dir`; returns its headline numbers."""
    out = Path(out_dir)
    if progress:
        progress(f"turn: {settings.run_t1:g} s horizon, {settings.run_samples} samples")
    run = run_scenario(params, "turn", settings)
    sigma = growth_rate(params, settings.model)
    files = [
        plot_tilt_turn(run, out / "fig09_tilt_turn.png", sigma, settings.early_t),
        plot_heading(run, out / "fig10_heading.png"),
        plot_path(run, out / "fig11_path_xy.png"),
        output.write_csv(out / "turn.csv", run_columns(run)),
    ]
    summary = headline(run, settings)
    summary["growth_rate_per_s"] = sigma
    summary["heading"] = heading_course(run)
    summary["files"] = [p.name for p in files]
    return summary


def plot_closed_loop_turn(run: RobotRun, reference: np.ndarray, command, path: Path) -> Path:
    """Fig 13: the turn under the tracking controller: heading and yaw rate against the command, tilts, voltages."""
    from .straight import closed_loop_panels

    fig, axes = plotting.figure(2, 2, height=7.0, width=11.0)
    t, phi, w = plotting.finite_until(run.t, run.valid, run.coordinate("phi"), run.coordinate("phi_dot"))
    phi_r = np.interp(t, reference[:, 0], reference[:, 3])
    w_r = np.interp(t, reference[:, 0], reference[:, 5])
    a = axes[0, 0]
    a.plot(t, phi, color="tab:purple", linewidth=1.6, label="heading $\\varphi$")
    a.plot(t, phi_r, color="k", linewidth=0.9, linestyle="--", label="commanded heading")
    a.axvline(command.turn_at, color="0.5", linewidth=0.8, linestyle=":", label=f"turn starts, t = {command.turn_at:g} s")
    a.set_xlim(0, run.t1)
    a.set_xlabel("time t [s]")
    a.set_ylabel("heading $\\varphi$ [rad]")
    a.set_title(f"(a) heading: turned {phi[-1] - phi[0]:.3f} rad ({np.degrees(phi[-1] - phi[0]):.0f}°), "
                f"commanded {command.heading(float(t[-1])):.3f} rad")
    a.legend(loc="upper left")
    b = axes[0, 1]
    b.plot(t, w, color="tab:purple", linewidth=1.4, label="yaw rate $\\dot\\varphi$")
    b.plot(t, w_r, color="k", linewidth=0.9, linestyle="--", label="command")
    b.set_xlim(0, run.t1)
    b.set_xlabel("time t [s]")
    b.set_ylabel("yaw rate $\\dot\\varphi$ [rad/s]")
    b.set_title("(b) yaw rate against the command (positive: to the left)")
    b.legend(loc="upper left")
    data = closed_loop_panels((axes[1, 0], axes[1, 1]), run, reference)
    axes[1, 0].set_title("(c) " + axes[1, 0].get_title())
    axes[1, 1].set_title("(d) " + axes[1, 1].get_title() + "; they differ in the turn")
    fig.suptitle(f"Fig 13 - {TITLE} under the tracking controller: {command.speed:g} m/s, then "
                 f"{command.yaw_rate:g} rad/s from t = {command.turn_at:g} s" + (" - it falls" if run.fell else ""))
    return output.save_figure(fig, path, {"t_s": t, "phi_rad": phi, "phi_ref_rad": phi_r, "phi_dot_rad_per_s": w,
                                          "phi_dot_ref_rad_per_s": w_r, **data, **fall_column(run)})


def plot_closed_loop_paths(runs: dict, path: Path) -> Path:
    """Fig 14: the paths in the X-Y plane [m, to scale] of the closed-loop runs and their references."""
    fig, axes = plotting.figure(1, 1, height=6.0, width=8.0)
    a = axes[0, 0]
    data = {}
    colors = {"straight": "tab:green", "turn": "tab:purple"}
    # The turn first: the straight run, drawn over it, shows where the two share their first metres.
    for name, (run, reference) in sorted(runs.items(), key=lambda item: item[0] != "turn"):
        t, X, Y = plotting.finite_until(run.t, run.valid, run.coordinate("X"), run.coordinate("Y"))
        a.plot(X, Y, color=colors[name], linewidth=2.0, label=f"{name} run, robot centre")
        a.plot(reference[:, 1], reference[:, 2], color="k", linewidth=0.8, linestyle="--",
               label="reference paths (command integrated)" if name == "turn" else None, zorder=3)
        marks = np.arange(1.0, t[-1] + 1e-9, 1.0)
        k = np.searchsorted(t, marks - 1e-9)
        a.plot(X[k], Y[k], ".", color=colors[name], markersize=7)
        for tm, x, y in zip(marks, X[k], Y[k]):
            if name == "turn" and "straight" in runs and abs(y) < 0.02:
                continue  # still on the straight run's line, whose marks are there
            a.annotate(f"{tm:g} s", (x, y), textcoords="offset points", xytext=(4, 6 if name == "straight" else -12),
                       fontsize=8, color=colors[name])
        a.plot(X[-1], Y[-1], "s", color=colors[name], markersize=7)
        data.update({f"{name}_t_s": t, f"{name}_X_m": X, f"{name}_Y_m": Y,
                     f"{name}_ref_X_m": np.interp(t, reference[:, 0], reference[:, 1]),
                     f"{name}_ref_Y_m": np.interp(t, reference[:, 0], reference[:, 2])})
    a.plot(0.0, 0.0, "o", color="k", label="start, t = 0")
    a.set_aspect("equal", adjustable="datalim")
    a.set_xlabel("X [m]")
    a.set_ylabel("Y [m] (positive: to the left)")
    a.set_title("to scale; dots every 1 s, squares at the end")
    a.legend(loc="best")
    fig.suptitle("Fig 14 - the straight run and the turn under the tracking controller: paths in the X-Y plane\n"
                 "(the open-loop runs of Figs 8 and 11 move millimetres before they fall)")
    return output.save_figure(fig, path, data)


def run_turn_closed_loop(params: tj.Params, out_dir, settings: Settings, progress=None):
    """The turn under the tracking controller: Fig 13 and `turn_closed_loop.csv`; returns its
    headline numbers, the run and its reference path."""
    from .runs import run_tracking, tracking_headline

    out = Path(out_dir)
    command = settings.drive_command(turn=True)
    if progress:
        progress(f"turn under the tracking controller: {command.speed:g} m/s, then {command.yaw_rate:g} rad/s "
                 f"from t = {command.turn_at:g} s, {settings.drive_t1:g} s horizon")
    run, reference = run_tracking(params, "turn", settings)
    files = [plot_closed_loop_turn(run, reference, command, out / "fig13_closed_loop_turn.png"),
             output.write_csv(out / "turn_closed_loop.csv", run_columns(run))]
    summary = tracking_headline(run, reference, command)
    summary["files"] = [p.name for p in files]
    return summary, run, reference
