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


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    default_t1: float

    def piezo(self, t1: float) -> AbstractSignal:
        if self.name == "rest":
            return Zero()
        if self.name == "straight":
            return Step(1.0)
        if self.name == "turn":
            return Step([1.0, 0.9])
        if self.name == "sweep":
            return LinearChirp(SWEEP_AMPLITUDE_V, SWEEP_F0_HZ, SWEEP_F1_HZ, duration=t1)
        raise AssertionError(self.name)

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
}


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; expected one of {', '.join(SCENARIOS)}") from None
