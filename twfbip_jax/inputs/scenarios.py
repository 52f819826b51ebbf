"""The paper's scenarios (section IV) as named input sets.

The paper gives no sweep band, duration or initial state; the choices here are
documented in docs/model.md and are options of every command.
"""

from __future__ import annotations

from dataclasses import dataclass

from twfbip_jax.physics.params import Params
from twfbip_jax.inputs.policies import AbstractPolicy, PaperLaw
from twfbip_jax.inputs.signals import AbstractSignal, LinearChirp, Ramp, Step, Zero

# Sweep band: covers the first two clamped-beam modes at the defaults
# (about 6 Hz and 38 Hz for n = 2) with margin on both sides.
SWEEP_F0_HZ = 1.0
SWEEP_F1_HZ = 50.0
SWEEP_AMPLITUDE_V = 1.0
# Balance: the LQR (`control.balancing_controller`) as a digital controller, a motor
# dither (unequal, so the robot also yaws) and piezo chirps through both beam modes.
BALANCE_RATE_HZ = 200.0
BALANCE_SATURATION_V = 12.0
BALANCE_DITHER = dict(amplitude=(0.6, 0.3), f0=0.5, f1=15.0)
BALANCE_PIEZO = dict(amplitude=(1.0, 0.8), f0=2.0, f1=60.0)
BALANCE_START = (("theta1", 0.03), ("theta2", 0.02))


@dataclass(frozen=True)
class DriveCommand:
    """The drive scenario's command: ramp to `speed` [m/s] over `ramp_s`, then at `turn_at`
    [s] ramp the yaw rate to `yaw_rate` [rad/s] over `ramp_s`, while balancing."""

    speed: float = 0.3
    yaw_rate: float = 0.5
    turn_at: float = 4.0
    ramp_s: float = 0.5

    def signal(self) -> AbstractSignal:
        """`(forward speed, yaw rate)` as a two-channel signal (`tracking.py`)."""
        return Ramp([self.speed, 0.0], 0.0, self.ramp_s) + Ramp([0.0, self.yaw_rate], self.turn_at, self.ramp_s)

    def heading(self, t: float) -> float:
        """The commanded heading at `t` [rad] (the integral of the yaw-rate ramp)."""
        tau = max(t - self.turn_at, 0.0)
        return self.yaw_rate * (tau - self.ramp_s / 2 if tau >= self.ramp_s else tau**2 / (2 * self.ramp_s))


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    default_t1: float
    #: Named initial state (`--init` overrides); empty: rest.
    initial: tuple[tuple[str, float], ...] = ()
    #: The motors follow a digital controller (`controller`), not `motor()`.
    digital: bool = False

    def piezo(self, t1: float) -> AbstractSignal:
        if self.name == "rest":
            return Zero()
        if self.name == "straight":
            return Step(1.0)
        if self.name == "turn":
            return Step([1.0, 0.9])
        if self.name == "balance":
            b = BALANCE_PIEZO
            return LinearChirp(b["amplitude"], b["f0"], b["f1"], duration=t1)
        if self.name == "sweep":
            return LinearChirp(SWEEP_AMPLITUDE_V, SWEEP_F0_HZ, SWEEP_F1_HZ, duration=t1)
        if self.name == "drive":
            return Zero()
        raise AssertionError(self.name)

    def controller(self, params, t1: float):
        """The balance scenario's digital LQR with saturation and dither (`digital.DigitalController`)."""
        import equinox as eqx
        import jax.numpy as jnp

        from twfbip_jax.control.lqr import balancing_controller
        from twfbip_jax.control.digital import DigitalController

        d = BALANCE_DITHER
        law = balancing_controller(params)
        law = eqx.tree_at(lambda f: f.limits, law, jnp.full(2, BALANCE_SATURATION_V))
        return DigitalController(law, BALANCE_RATE_HZ, LinearChirp(d["amplitude"], d["f0"], d["f1"], duration=t1))

    def motor(self, params: Params | None = None, t1: float | None = None,
              drive: DriveCommand | None = None, *, with_piezo: bool = False) -> AbstractPolicy:
        """The motor policy: the paper's eq 46 (at rest it gives 0 V); for `drive` the LQR
        tracking controller designed on `params` for the command over `[0, t1]`, on the motors
        (`TRACKING_WEIGHTS`), and `with_piezo` with the patch loop (`control.patch_loop`) on top."""
        if self.name != "drive":
            if with_piezo:
                raise ValueError(f"with_piezo: the {self.name!r} scenario has no feedback (only drive)")
            return PaperLaw()
        from twfbip_jax.control.lqr import TRACKING_WEIGHTS, linear_model, lqr_controller, patch_loop
        from twfbip_jax.inputs.policies import INPUTS
        from twfbip_jax.control.tracking import tracking_controller

        if params is None:
            raise ValueError("the drive scenario designs its controller on the parameters: pass params")
        linear = linear_model(params, INPUTS)
        feedback = lqr_controller(params, TRACKING_WEIGHTS, linear=linear)
        if with_piezo:
            feedback = patch_loop(params, feedback, linear=linear)
        t1 = self.default_t1 if t1 is None else t1
        return tracking_controller(feedback, linear, params.n_modes, (drive or DriveCommand()).signal(), t1)


SCENARIOS = {
    "rest": Scenario("rest", "no input, from the given initial state", 2.0),
    "straight": Scenario("straight", "V1 = V2 = 1 V steps at t = 0, paper's motor law (Figs 6-8)", 2.0),
    "turn": Scenario("turn", "V1 = 1 V, V2 = 0.9 V steps at t = 0, paper's motor law (Figs 9-11)", 2.0),
    "sweep": Scenario(
        "sweep",
        f"linear chirp {SWEEP_F0_HZ:g}-{SWEEP_F1_HZ:g} Hz, {SWEEP_AMPLITUDE_V:g} V on both patches over [0, t1] (Figs 4-5)",
        20.0,
    ),
    "balance": Scenario(
        "balance",
        f"digital LQR at {BALANCE_RATE_HZ:g} Hz holds the robot from a small tilt; motor dither and 2-60 Hz "
        "piezo chirps (identification from closed-loop logs)",
        6.0, initial=BALANCE_START, digital=True,
    ),
    "drive": Scenario("drive", "LQR balancing while tracking a forward speed, then a yaw rate (--speed, --yaw-rate, "
                      "--turn-at; docs/control.md)", 10.0),
}


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; expected one of {', '.join(SCENARIOS)}") from None
