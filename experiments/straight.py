"""Straight run (paper Figs 6-8): unit steps on both patches, the paper's motor law.

The input is symmetric, so `Y` and `phi` stay zero to rounding. The step bends both
beams forward; the robot, an open-loop inverted pendulum, then tips over
forwards, and as the beams lean the bases roll backwards (the motor law's
`0.01 V/rad` is far too weak to catch it). The figures cover the horizon and
mark the fall.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import twfbip_jax as tj

from . import output, plotting
from .runs import RobotRun, headline, run_columns, run_scenario
from .settings import Settings

UM, MM = 1e6, 1e3


def plot_tip_deflection(run: RobotRun, path: Path, early_t: float) -> Path:
    fig, axes = plotting.figure(2, 1, height=6.5)
    t, w = plotting.finite_until(run.t, run.valid, run.tip_deflection)
    a = axes[0, 0]
    plotting.beam_lines(a, t, MM * w)
    a.set_xlim(0, run.t1)
    a.set_ylabel("tip deflection $w_j(L, t)$ [mm]")
    a.set_xlabel("time t [s]")
    a.set_title("(a) whole run: the deflection grows as the beams tip over")
    plotting.mark_fall(a, run.t_fall)
    a.legend(loc="upper left")
    b = axes[1, 0]
    early = t <= early_t
    plotting.beam_lines(b, t[early], UM * w[early])
    b.set_xlim(0, early_t)
    b.set_ylabel("tip deflection $w_j(L, t)$ [µm]")
    b.set_xlabel("time t [s]")
    b.set_title(f"(b) first {early_t:g} s: vibration after the step (note µm)")
    b.legend(loc="lower right")
    fig.suptitle("Fig 6 - straight run ($V_1 = V_2 = 1$ V steps): tip deflection of the beams\n"
                 "(symmetric input: the two beams move alike and their curves overlap)")
    data = {"t_s": t, "w1_tip_mm": MM * w[:, 0], "w2_tip_mm": MM * w[:, 1],
            "early_t_s": t[early], "early_w1_tip_um": UM * w[early, 0], "early_w2_tip_um": UM * w[early, 1],
            **fall_column(run)}
    return output.save_figure(fig, path, data)


def plot_tilt(run: RobotRun, path: Path, growth_rate: float, early_t: float, title: str, fig_label: str) -> Path:
    """Tilts: linear (to the fall) and |theta| on a log scale against the linearised growth."""
    fig, axes = plotting.figure(2, 1, height=6.5)
    t, tilt = plotting.finite_until(run.t, run.valid, run.q[:, 3:5])
    data = {"t_s": t, "theta1_rad": tilt[:, 0], "theta2_rad": tilt[:, 1]}
    a = axes[0, 0]
    for j in range(2):
        style = dict(plotting.BEAM_STYLE[j])
        style["label"] = f"$\\theta_{j + 1}$, base {j + 1} ({'right' if j == 0 else 'left'})"
        a.plot(t, tilt[:, j], linewidth=1.2, **style)
    a.axhline(np.pi / 2, color="0.5", linewidth=0.8, linestyle="-.", label="tilt limit $\\pi/2$ (beam on the ground)")
    a.set_xlim(0, run.t1)
    a.set_ylabel("base tilt $\\theta_j$ [rad]")
    a.set_xlabel("time t [s]")
    a.set_title("(a) tilt angle (positive: beam leans forward)")
    plotting.mark_fall(a, run.t_fall)
    a.legend(loc="center left")
    b = axes[1, 0]
    positive = t > 0
    for j in range(2):
        style = dict(plotting.BEAM_STYLE[j])
        style["label"] = f"$|\\theta_{j + 1}|$"
        b.semilogy(t[positive], np.abs(tilt[positive, j]), linewidth=1.2, **style)
    if np.isfinite(growth_rate) and growth_rate > 0:
        # Anchor the reference line at early_t, where the growing mode dominates and
        # the angle is still small (the linearisation's regime).
        anchor = float(np.interp(early_t, t, np.abs(tilt[:, 0])))
        ref = anchor * np.exp(growth_rate * (t - early_t))
        b.semilogy(t, ref, color="k", linewidth=0.9, linestyle=":",
                   label=f"$\\propto e^{{\\sigma t}}$, $\\sigma$ = {growth_rate:.3f} 1/s (linearised)")
        data["linearised_growth_rad"] = ref
    b.set_xlim(0, run.t1)
    b.set_ylabel("$|\\theta_j|$ [rad] (log scale)")
    b.set_xlabel("time t [s]")
    b.set_title("(b) the same on a log scale: exponential growth of the unstable tilt mode")
    plotting.mark_fall(b, run.t_fall, text=False, label=False)
    b.legend(loc="lower right")
    same = bool(np.allclose(tilt[:, 0], tilt[:, 1], rtol=1e-9, atol=1e-12))
    fig.suptitle(f"{fig_label} - {title}: tilt of the bases"
                 + ("\n(symmetric input: the two bases tilt alike and their curves overlap)" if same else ""))
    return output.save_figure(fig, path, {**data, **fall_column(run)})


def plot_displacement_x(run: RobotRun, path: Path) -> Path:
    fig, axes = plotting.figure(1, 1, height=4.2)
    t, X = plotting.finite_until(run.t, run.valid, run.coordinate("X"))
    a = axes[0, 0]
    a.plot(t, MM * X, color="tab:green", linewidth=1.4, label="X (robot centre)")
    a.set_xlim(0, run.t1)
    a.set_xlabel("time t [s]")
    a.set_ylabel("displacement X [mm]")
    a.set_title("negative X: the bases roll backwards while the beams tip forwards")
    plotting.mark_fall(a, run.t_fall)
    a.legend(loc="lower left")
    fig.suptitle("Fig 8 - straight run ($V_1 = V_2 = 1$ V steps): displacement in X")
    return output.save_figure(fig, path, {"t_s": t, "X_mm": MM * X, **fall_column(run)})


def fall_column(run: RobotRun) -> dict:
    """The fall marker of a figure, as its one-row CSV column (none without a fall)."""
    return {"t_fall_s": [run.t_fall]} if run.fell else {}


def growth_rate(params: tj.Params, model: tj.Model = tj.Model()) -> float:
    """The robot's fastest unstable rate [1/s] by linearisation (NaN if none)."""
    rates = tj.natural_frequencies(params, model)["growth_rate_per_s"]
    return float(rates[0]) if len(rates) else float("nan")


def run_straight(params: tj.Params, out_dir, settings: Settings, progress=None) -> dict:
    """The straight run: Figs 6-8 and `straight.csv` in `out_dir`; returns its headline numbers."""
    out = Path(out_dir)
    if progress:
        progress(f"straight run: {settings.run_t1:g} s horizon, {settings.run_samples} samples")
    run = run_scenario(params, "straight", settings)
    sigma = growth_rate(params, settings.model)
    files = [
        plot_tip_deflection(run, out / "fig06_tip_deflection.png", settings.early_t),
        plot_tilt(run, out / "fig07_tilt.png", sigma, settings.early_t,
                  "straight run ($V_1 = V_2 = 1$ V steps)", "Fig 7"),
        plot_displacement_x(run, out / "fig08_displacement_x.png"),
        output.write_csv(out / "straight.csv", run_columns(run)),
    ]
    summary = headline(run, settings)
    summary["growth_rate_per_s"] = sigma
    summary["files"] = [p.name for p in files]
    return summary


MRAD = 1e3


def closed_loop_panels(axes, run: RobotRun, reference: np.ndarray) -> dict:
    """Tilts [mrad] and motor voltages [V] of a closed-loop run, in `axes` (two panels); their CSV columns."""
    t, tilt, Va = plotting.finite_until(run.t, run.valid, run.q[:, 3:5], run.motor_voltage)
    a, b = axes
    plotting.beam_lines(a, t, MRAD * tilt)
    a.set_xlim(0, run.t1)
    a.set_xlabel("time t [s]")
    a.set_ylabel("base tilt $\\theta_j$ [mrad]")
    a.set_title("tilts: the robot balances (positive: leans forward)")
    a.legend(["$\\theta_1$, base 1 (right)", "$\\theta_2$, base 2 (left)"], loc="upper right")
    for j in range(2):
        b.plot(t, Va[:, j], linewidth=1.2, color=plotting.BEAM_STYLE[j]["color"],
               linestyle=plotting.BEAM_STYLE[j]["linestyle"], label=f"$V_{{a{j + 1}}}$, motor {j + 1}")
    b.set_xlim(0, run.t1)
    b.set_xlabel("time t [s]")
    b.set_ylabel("motor voltage $V_{aj}$ [V]")
    b.set_title("motor voltages (limit 12 V)")
    b.legend(loc="upper right")
    return {"theta1_mrad": MRAD * tilt[:, 0], "theta2_mrad": MRAD * tilt[:, 1], "Va1_V": Va[:, 0], "Va2_V": Va[:, 1]}


def forward_speed(run: RobotRun) -> np.ndarray:
    phi = run.coordinate("phi")
    return np.cos(phi) * run.coordinate("X_dot") + np.sin(phi) * run.coordinate("Y_dot")


def plot_closed_loop_straight(run: RobotRun, reference: np.ndarray, path: Path) -> Path:
    """Fig 12: the straight run under the tracking controller: X and speed against the command, tilts, voltages."""
    fig, axes = plotting.figure(2, 2, height=7.0, width=11.0)
    t, X, v = plotting.finite_until(run.t, run.valid, run.coordinate("X"), forward_speed(run))
    X_r = np.interp(t, reference[:, 0], reference[:, 1])
    v_r = np.interp(t, reference[:, 0], reference[:, 4])
    a = axes[0, 0]
    a.plot(t, X, color="tab:green", linewidth=1.6, label="X (robot centre)")
    a.plot(t, X_r, color="k", linewidth=0.9, linestyle="--", label="reference $X_r$ (command integrated)")
    a.set_xlim(0, run.t1)
    a.set_xlabel("time t [s]")
    a.set_ylabel("displacement X [m]")
    a.set_title(f"(a) X: {X[-1]:.2f} m at t = {t[-1]:g} s")
    a.legend(loc="upper left")
    b = axes[0, 1]
    b.plot(t, v, color="tab:green", linewidth=1.4, label="forward speed")
    b.plot(t, v_r, color="k", linewidth=0.9, linestyle="--", label="command")
    b.set_xlim(0, run.t1)
    b.set_xlabel("time t [s]")
    b.set_ylabel("forward speed [m/s]")
    b.set_title("(b) forward speed against the command")
    b.legend(loc="lower right")
    data = closed_loop_panels((axes[1, 0], axes[1, 1]), run, reference)
    axes[1, 0].set_title("(c) " + axes[1, 0].get_title())
    axes[1, 1].set_title("(d) " + axes[1, 1].get_title())
    fig.suptitle("Fig 12 - straight run ($V_1 = V_2 = 1$ V steps) under the tracking controller: "
                 "the robot drives while it balances" + (" - it falls" if run.fell else ""))
    return output.save_figure(fig, path, {"t_s": t, "X_m": X, "X_ref_m": X_r, "speed_m_per_s": v,
                                          "speed_ref_m_per_s": v_r, **data, **fall_column(run)})


def run_straight_closed_loop(params: tj.Params, out_dir, settings: Settings, progress=None):
    """The straight run under the tracking controller: Fig 12 and `straight_closed_loop.csv`;
    returns its headline numbers, the run and its reference path."""
    from .runs import run_tracking, tracking_headline

    out = Path(out_dir)
    if progress:
        progress(f"straight run under the tracking controller: {settings.drive_speed:g} m/s, "
                 f"{settings.drive_t1:g} s horizon, {settings.drive_samples} samples")
    run, reference = run_tracking(params, "straight", settings)
    files = [plot_closed_loop_straight(run, reference, out / "fig12_closed_loop_straight.png"),
             output.write_csv(out / "straight_closed_loop.csv", run_columns(run))]
    summary = tracking_headline(run, reference, settings.drive_command(turn=False))
    summary["files"] = [p.name for p in files]
    return summary, run, reference
