"""The paper's scenarios (section IV) as named input sets.

The paper gives no sweep band, duration or initial state; the choices here are
documented in docs/model.md and are options of every command.
"""

from __future__ import annotations

from dataclasses import dataclass

from .policies import AbstractPolicy, PaperLaw
from .signals import AbstractSignal, LinearChirp, Step, Zero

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
        raise AssertionError(self.name)

    def controller(self, params, t1: float):
        """The balance scenario's digital LQR with saturation and dither (`digital.DigitalController`)."""
        from .control import balancing_controller
        from .digital import DigitalController

        d = BALANCE_DITHER
        return DigitalController(balancing_controller(params), BALANCE_RATE_HZ, BALANCE_SATURATION_V,
                                 LinearChirp(d["amplitude"], d["f0"], d["f1"], duration=t1))

    def motor(self) -> AbstractPolicy:
        # The paper's eq 46 in every scenario; at rest it gives 0 V.
        return PaperLaw()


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
}


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; expected one of {', '.join(SCENARIOS)}") from None
