"""What each scenario is run with: horizons, sampling, solver, number of modes.

The paper gives no sweep duration, horizon or tolerances; the choices are here,
in one place, and `report.md` prints them. `--quick` shortens the clamped-rig
sweep (the longest record) and keeps everything else, so that the quick run
still shows the fall and still resolves both beam modes.
"""

from __future__ import annotations

import dataclasses

from twfbip_jax.structure.model import Model
from twfbip_jax.integration.options import DEFAULT_SOLVER, SolverOptions


@dataclasses.dataclass(frozen=True)
class Settings:
    """Run settings shared by the scenario scripts.

    n_modes: assumed modes per beam. solver, rtol, atol: diffrax solver and PID
    tolerances. sample_hz: output rate of the clamped-rig sweep (10 samples per period
    at the 50 Hz top of the band). clamped_chirp_s, clamped_tail_s: chirp length on the
    clamped rig and the free decay recorded after it (the spectrum resolution is
    1 / (chirp + tail)). robot_chirp_s, robot_t1: the robot's chirp, shorter because
    the open-loop robot falls within a few seconds, and the horizon of that run.
    robot_tilt_analysed: the robot's sweep is analysed up to the first time a base
    tilt reaches this [rad] (small angles, where the linearisation applies).
    run_t1, run_samples: horizon and samples of the straight run and the turn
    (and the sample count of every robot run).
    early_t: the time at which the runs are also summarised before the fall [s].
    drive_*: the closed-loop straight run and turn (the paper's patch steps, the tracking
    controller of `twfbip_jax.control.tracking` on the motors): horizon, samples, commanded speed
    [m/s], yaw rate [rad/s] of the turn, its start [s] and the ramps [s] (`DriveCommand`).
    compare_*: the controller comparison (`experiments.control_compare`): modes per beam,
    parameter draws, horizon, samples and the initial tilt of both bases [rad].
    """

    n_modes: int = 2
    quick: bool = False
    basis: str = "uniform"  # the paper's; "stepped" for the exact two-segment modes
    solver: str = DEFAULT_SOLVER  # the core's measured default (BENCHMARKS.md)
    rtol: float = 1e-8
    atol: float = 1e-10
    sample_hz: float = 500.0
    clamped_chirp_s: float = 20.0
    clamped_tail_s: float = 10.0
    robot_chirp_s: float = 2.0
    robot_t1: float = 5.0
    robot_tilt_analysed: float = 0.1
    run_t1: float = 4.0
    run_samples: int = 4001
    early_t: float = 2.0
    drive_t1: float = 10.0
    drive_samples: int = 1001
    drive_speed: float = 0.3
    drive_yaw_rate: float = 0.5
    drive_turn_at: float = 4.0
    drive_ramp_s: float = 0.5
    compare_n_modes: int = 1
    compare_draws: int = 256
    compare_t1: float = 10.0
    compare_samples: int = 1001
    compare_tilt: float = 0.1

    @classmethod
    def make(cls, n_modes: int = 2, quick: bool = False, basis: str = "uniform") -> "Settings":
        if quick:
            return cls(n_modes=n_modes, quick=True, basis=basis, clamped_chirp_s=8.0, clamped_tail_s=2.0,
                       compare_draws=8, compare_t1=4.0, compare_samples=401)
        return cls(n_modes=n_modes, quick=False, basis=basis)

    def options(self) -> SolverOptions:
        """The solver settings of every run (names resolved here, once)."""
        return SolverOptions.from_names(self.solver, rtol=self.rtol, atol=self.atol)

    def model(self, rig: str) -> Model:
        return Model.from_names(rig, self.basis)

    def drive_command(self, turn: bool):
        """The tracking controller's command: the set speed, and for the turn the yaw rate from `drive_turn_at`."""
        from twfbip_jax.inputs.scenarios import DriveCommand

        return DriveCommand(self.drive_speed, self.drive_yaw_rate if turn else 0.0, self.drive_turn_at, self.drive_ramp_s)

    def describe_solver(self) -> str:
        return f"{self.solver}, rtol = {self.rtol:g}, atol = {self.atol:g}, {self.basis} modal basis"
