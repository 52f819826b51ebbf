"""What each scenario is run with: horizons, sampling, solver, number of modes.

The paper gives no sweep duration, horizon or tolerances; the choices are here,
in one place, and `report.md` prints them. `--quick` shortens the clamped-rig
sweep (the longest record) and keeps everything else, so that the quick run
still shows the fall and still resolves both beam modes. The model and the solver
settings are held as the objects every run takes (`Model`, `SolverOptions`); the
command line resolves their names once.
"""

from __future__ import annotations

import dataclasses

from twfbip_jax.integration.options import SolverOptions
from twfbip_jax.structure.model import Model
from twfbip_jax.structure.rigs import AbstractRig


@dataclasses.dataclass(frozen=True)
class Settings:
    """Run settings shared by the scenario scripts.

    n_modes: assumed modes per beam. model: the robot with the modal basis of every
    run (`on` puts it on another rig). options: the solver and PID tolerances of every
    run (the core's measured default solver, Dopri8, BENCHMARKS.md). sample_hz: output rate of the clamped-rig sweep (10 samples per period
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
    # The paper's uniform basis by default; SteppedBasis() for the exact two-segment modes.
    model: Model = dataclasses.field(default_factory=Model)
    options: SolverOptions = dataclasses.field(default_factory=lambda: SolverOptions(rtol=1e-8, atol=1e-10))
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
    def make(cls, n_modes: int = 2, quick: bool = False, model: Model | None = None) -> "Settings":
        model = Model() if model is None else model
        if quick:
            return cls(n_modes=n_modes, quick=True, model=model, clamped_chirp_s=8.0, clamped_tail_s=2.0,
                       compare_draws=8, compare_t1=4.0, compare_samples=401)
        return cls(n_modes=n_modes, quick=False, model=model)

    def on(self, rig: AbstractRig) -> Model:
        """The runs' model on `rig` (same basis and switches)."""
        return dataclasses.replace(self.model, rig=rig)

    def drive_command(self, turn: bool):
        """The tracking controller's command: the set speed, and for the turn the yaw rate from `drive_turn_at`."""
        from twfbip_jax.inputs.scenarios import DriveCommand

        return DriveCommand(self.drive_speed, self.drive_yaw_rate if turn else 0.0, self.drive_turn_at, self.drive_ramp_s)

    def to_json(self) -> dict:
        """The settings as `summary.json` writes them: the model as its basis name, the options as
        the solver's name and tolerances."""
        out = {"n_modes": self.n_modes, "quick": self.quick, "basis": self.model.basis_name,
               "solver": self.options.solver_name, "rtol": self.options.rtol, "atol": self.options.atol}
        out.update({f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in out
                    and f.name not in ("model", "options")})
        return out
