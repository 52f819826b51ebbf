"""The step-input runs of the robot (straight run and turn) and their headline numbers.

Every robot run of `reproduce` (straight run, turn and the robot's sweep) shares
one compiled solve: same rig, number of samples and input type. The input type
is a step plus a chirp, the unused one at zero amplitude (`shared_robot_input`):
a new signal type would be a new static structure, and a new compile.
The open-loop robot is an inverted pendulum: from the tiny seed the step gives,
the tilt grows like `exp(sigma t)` and the run stops when a tilt reaches
`tilt_limit` (pi/2, the beam on the ground); samples after the fall are NaN.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np

import twfbip_jax as tj
from twfbip_jax.structure.outputs import output_table

from .settings import Settings


@dataclasses.dataclass(frozen=True)
class RobotRun:
    """A scenario's record and what it was run with: the `Simulation` (numpy leaves,
    NaN after a fall) with the scenario's name, description and horizon.

    Attributes not listed here (`t`, `q`, `tip_deflection`, `valid`, `coordinate`,
    ...) are the simulation's own.
    """

    scenario: str
    description: str
    t1: float
    sim: tj.Simulation

    def __getattr__(self, name):
        # Only reached for names the dataclass does not define: the simulation's fields.
        return getattr(self.__dict__["sim"], name)

    @property
    def fell(self) -> bool:
        return bool(self.sim.fell)

    @property
    def t_fall(self) -> float:
        return float(self.sim.t_fall)

    @property
    def n_steps(self) -> int:
        return int(self.sim.n_steps)

    @property
    def t_end(self) -> float:
        """Where the record ends: the fall, or the horizon."""
        return self.t_fall if self.fell else self.t1


def shared_robot_input(signal) -> tj.SumSignal:
    """A `Step` or a `LinearChirp` as `Step + LinearChirp`, the other term at 0 V (same voltages)."""
    if isinstance(signal, tj.Step):
        return tj.SumSignal((signal, tj.LinearChirp(0.0, 1.0, 1.0, duration=1.0)))
    if isinstance(signal, tj.LinearChirp):
        return tj.SumSignal((tj.Step(0.0), signal))
    raise TypeError(f"shared_robot_input: expected a Step or a LinearChirp, got {type(signal).__name__}")


def run_scenario(params: tj.Params, name: str, settings: Settings) -> RobotRun:
    sc = tj.get_scenario(name)
    sim = tj.simulate(
        params, shared_robot_input(sc.piezo(settings.run_t1)), sc.motor(), model=settings.model,
        options=settings.options, t1=settings.run_t1, n_samples=settings.run_samples,
    )
    host = jax.tree_util.tree_map(np.asarray, sim)
    return RobotRun(scenario=name, description=sc.description, t1=settings.run_t1, sim=host)


def run_tracking(params: tj.Params, name: str, settings: Settings) -> tuple[RobotRun, np.ndarray]:
    """The scenario `name` (`straight` or `turn`: the paper's patch steps) with the tracking
    controller on the motors (the `drive` scenario's: a balancing LQR tracking the command
    `settings.drive_command`), and the reference path `(t, X_r, Y_r, phi_r, v, omega)`.

    Both runs have one horizon and one command structure (the straight run's yaw rate is
    zero), so they share one compiled solve.
    """
    sc = tj.get_scenario(name)
    t1 = settings.drive_t1
    command = settings.drive_command(turn=name == "turn")
    motor = tj.get_scenario("drive").motor(params, t1, command)
    sim = tj.simulate(
        params, shared_robot_input(sc.piezo(t1)), motor, model=settings.model,
        options=settings.options, t1=t1, n_samples=settings.drive_samples,
    )
    host = jax.tree_util.tree_map(np.asarray, sim)
    what = (f"{sc.description.split(', paper')[0]}; the tracking controller on the motors: "
            f"{command.speed:g} m/s" + (f", yaw rate {command.yaw_rate:g} rad/s from t = {command.turn_at:g} s"
                                        if command.yaw_rate else ""))
    return RobotRun(scenario=f"{name}_closed_loop", description=what, t1=t1, sim=host), np.asarray(motor.path)


def tracking_headline(run: RobotRun, reference: np.ndarray, command) -> dict:
    """The numbers the report gives for a closed-loop run: where it went, how far it turned
    against the command, how far it leaned, and whether it fell."""
    ok = run.valid
    last = int(np.flatnonzero(ok)[-1])
    t_last = float(run.t[last])
    X, Y, phi = (run.coordinate(c) for c in ("X", "Y", "phi"))
    X_r, Y_r = (float(np.interp(t_last, reference[:, 0], reference[:, k])) for k in (1, 2))
    commanded = float(command.heading(t_last))
    turned = float(phi[last] - phi[0])
    forward = np.cos(phi) * run.coordinate("X_dot") + np.sin(phi) * run.coordinate("Y_dot")
    tilt = run.q[:, 3:5]
    return {
        "scenario": run.scenario,
        "description": run.description,
        "t1_s": run.t1,
        "n_samples": int(run.t.size),
        "n_steps": run.n_steps,
        "fell": run.fell,
        "t_fall_s": run.t_fall if run.fell else None,
        "t_last_sample_s": t_last,
        "command": {"speed_m_per_s": command.speed, "yaw_rate_rad_per_s": command.yaw_rate,
                    "turn_at_s": command.turn_at, "ramp_s": command.ramp_s},
        "final_X_m": float(X[last]),
        "final_Y_m": float(Y[last]),
        "reference_final_X_m": X_r,
        "reference_final_Y_m": Y_r,
        "final_distance_to_reference_m": float(np.hypot(X[last] - X_r, Y[last] - Y_r)),
        "distance_rolled_m": float(run.travel[last]),
        "final_speed_m_per_s": float(forward[last]),
        "final_heading_rad": float(phi[last]),
        "heading_turned_rad": turned,
        "commanded_heading_rad": commanded,
        "heading_error_percent": 100 * (turned - commanded) / commanded if commanded else None,
        "max_abs_tilt_rad": [float(np.max(np.abs(tilt[ok, j]))) for j in range(2)],
        "peak_tilt_rad": float(np.max(np.abs(tilt[ok]))),
        "max_abs_tip_deflection_m": [float(np.max(np.abs(run.tip_deflection[ok, j]))) for j in range(2)],
        "max_abs_motor_voltage_V": float(np.max(np.abs(run.motor_voltage[ok]))),
    }


def _at(run: RobotRun, values: np.ndarray, t: float) -> float:
    """Value at time t (linear interpolation over the valid samples); NaN after the fall."""
    ok = run.valid
    if not ok.any() or t > run.t[ok][-1] + 1e-12:
        return math.nan
    return float(np.interp(t, run.t[ok], values[ok]))


def headline(run: RobotRun, settings: Settings) -> dict:
    """The numbers the report gives for a step run, before the fall and at its end.

    `final` values are those of the last sample before the fall (or at the horizon).
    """
    ok = run.valid
    last = int(np.flatnonzero(ok)[-1])
    early = settings.early_t
    tilt = run.q[:, 3:5]
    early_mask = ok & (run.t <= early)
    d = {
        "scenario": run.scenario,
        "description": run.description,
        "t1_s": run.t1,
        "n_samples": int(run.t.size),
        "n_steps": run.n_steps,
        "fell": run.fell,
        "t_fall_s": run.t_fall if run.fell else None,
        "t_last_sample_s": float(run.t[last]),
        "final_X_m": float(run.coordinate("X")[last]),
        "final_Y_m": float(run.coordinate("Y")[last]),
        "final_heading_rad": float(run.coordinate("phi")[last]),
        "final_tilt_rad": [float(tilt[last, 0]), float(tilt[last, 1])],
        "max_abs_tilt_rad": [float(np.max(np.abs(tilt[ok, j]))) for j in range(2)],
        "max_abs_tip_deflection_m": [float(np.max(np.abs(run.tip_deflection[ok, j]))) for j in range(2)],
        "max_abs_motor_voltage_V": float(np.max(np.abs(run.motor_voltage[ok]))),
        "max_abs_Y_m": float(np.max(np.abs(run.coordinate("Y")[ok]))),
        "max_abs_heading_rad": float(np.max(np.abs(run.coordinate("phi")[ok]))),
        "early_t_s": early,
        "early": {
            "X_m": _at(run, run.coordinate("X"), early),
            "Y_m": _at(run, run.coordinate("Y"), early),
            "heading_rad": _at(run, run.coordinate("phi"), early),
            "tilt_rad": [_at(run, tilt[:, j], early) for j in range(2)],
            "max_abs_tilt_rad": [float(np.max(np.abs(tilt[early_mask, j]))) for j in range(2)],
            "max_abs_tip_deflection_m": [float(np.max(np.abs(run.tip_deflection[early_mask, j]))) for j in range(2)],
        },
    }
    d.update(fitted_growth(run))
    return d


def fitted_growth(run: RobotRun, window=(1.0, 2.5)) -> dict:
    """Slope of log |theta_1| over `window` [s] (clipped to the record): the simulated growth rate.

    The default window starts once the step's beam transient has decayed into the
    growing mode and ends while the tilt is still small (about 0.05 rad), where the
    linearised rate should hold.
    """
    ok = run.valid & (run.t >= window[0]) & (run.t <= min(window[1], run.t_end))
    theta = np.abs(run.q[ok, 3])
    if ok.sum() < 10 or np.any(theta <= 0):
        return {"fitted_growth_rate_per_s": math.nan, "fit_window_s": list(window)}
    slope = np.polyfit(run.t[ok], np.log(theta), 1)[0]
    return {"fitted_growth_rate_per_s": float(slope), "fit_window_s": [float(run.t[ok][0]), float(run.t[ok][-1])]}


def _unit_suffix(unit: str) -> str:
    return unit.replace(" ", "").replace("/", "_per_").replace("^", "")


def run_columns(run: RobotRun) -> dict[str, np.ndarray]:
    """The raw series of a run as CSV columns: every column of `outputs.output_table`,
    the unit in the name (`X_m`, `theta1_dot_rad_per_s`, `tau1_Nm`), and `valid`."""
    n = (run.q.shape[-1] - 5) // 2
    cols: dict[str, np.ndarray] = {}
    for row in output_table(n).values():
        name = row.name if row.unit == "-" else f"{row.name}_{_unit_suffix(row.unit)}"
        cols[name] = np.asarray(row.compute(run.sim))
    cols["valid"] = np.asarray(run.valid)
    return cols
