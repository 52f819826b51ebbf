"""RMS tip deflection of each beam during a drive, with and without the patch loop.

The drive scenario's `TrackingController` (`twfbip_jax.control.tracking`) on the motors alone
(the LQR at `TRACKING_WEIGHTS`) against the same motor law with the patch loop added
(`control.patch_loop`, `PATCH_LOOP_WEIGHTS`): the same command, parameters, start (rest)
and solver, and the same motion of the robot (the motors keep their law). The
motor-only law runs as the four-input law with zero patch rows (the same voltages), so
both share one compiled solve. The RMS is over the whole drive, `sqrt(mean_t w_j(L)^2)`
per beam, at the output samples.

Run: `python -m experiments.drive_damping` (prints the Markdown table for n = 1 and 2; the
CLI gives the same runs: `twfbip simulate --scenario drive [--with-piezo] --samples 1001`).
"""

from __future__ import annotations

import numpy as np

import twfbip_jax as tj
from twfbip_jax.control.lqr import TRACKING_WEIGHTS, linear_model, lqr_controller, patch_loop
from twfbip_jax.inputs.policies import INPUTS
from twfbip_jax.inputs.scenarios import DriveCommand
from twfbip_jax.control.tracking import tracking_controller

from .control_compare import four_inputs

OPTIONS = tj.SolverOptions(rtol=1e-8, atol=1e-10)  # the CLI's simulate defaults (Dopri8)


def drive_controllers(params, command: DriveCommand, t1: float, linear=None) -> dict:
    """The drive's tracking controller without (`motors`) and with the patch loop (`motors + patches`),
    each on all four inputs (as `Scenario.motor(..., with_piezo=)` builds them)."""
    linear = linear_model(params, INPUTS) if linear is None else linear
    motors = lqr_controller(params, TRACKING_WEIGHTS, linear=linear)
    laws = {"motors": four_inputs(motors), "motors + patches": patch_loop(params, motors, linear=linear)}
    return {name: tracking_controller(law, linear, params.n_modes, command.signal(), t1) for name, law in laws.items()}


def drive_summary(sim) -> dict:
    """Tip RMS per beam [m], peak patch and motor voltage [V], peak tilt [rad], end heading [rad], fell."""
    valid = np.asarray(sim.valid)
    tip = np.asarray(sim.tip_deflection)[valid]
    return {"tip_rms_m": [float(v) for v in np.sqrt(np.mean(tip**2, axis=0))],
            "peak_piezo_V": float(np.max(np.abs(np.asarray(sim.piezo_voltage)[valid]))),
            "peak_motor_V": float(np.max(np.abs(np.asarray(sim.motor_voltage)[valid]))),
            "peak_tilt_rad": float(np.max(np.abs(np.asarray(sim.q)[valid, 3:5]))),
            "heading_rad": float(np.asarray(sim.q)[valid][-1, 2]), "fell": bool(sim.fell)}


def drive_tip_rms(params, command: DriveCommand = DriveCommand(), *, t1: float = 10.0, n_samples: int = 1001,
                  options=OPTIONS) -> dict[str, dict]:
    """`drive_summary` of the drive under each design (from rest, no piezo signal but the loop's)."""
    return {name: drive_summary(tj.simulate(params, None, policy, t1=t1, n_samples=n_samples, options=options,
                                            check=False))
            for name, policy in drive_controllers(params, command, t1).items()}


def markdown(n: int, rows: dict[str, dict]) -> str:
    lines = ["| n | loop | tip RMS beam 1 [m] | tip RMS beam 2 [m] | peak patch [V] | peak motor [V] | "
             "peak tilt [rad] | heading at t1 [rad] | fell |", "|---|---|---|---|---|---|---|---|---|"]
    for name, r in rows.items():
        lines.append(f"| {n} | {name} | {r['tip_rms_m'][0]:.3g} | {r['tip_rms_m'][1]:.3g} | {r['peak_piezo_V']:.3g} | "
                     f"{r['peak_motor_V']:.3g} | {r['peak_tilt_rad']:.3g} | {r['heading_rad']:.4f} | {r['fell']} |")
    return "\n".join(lines)


if __name__ == "__main__":  # the drive scenario's defaults: 0.3 m/s, 0.5 rad/s from t = 4 s, 10 s
    command = DriveCommand()
    print(f"{command}, 10 s, 1001 samples, {OPTIONS.describe()}")
    for n in (1, 2):
        print()
        print(markdown(n, drive_tip_rms(tj.Params.paper(n), command)))
