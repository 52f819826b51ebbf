"""An experiment: one log together with its rig and the settings held fixed in a fit.

The experiment turns a log into what `simulate` needs (inputs as signals, sample
times from zero, the initial state) and a simulation back into the log's output
columns. Fixed parameter values (`overrides`, the CLI's `--set`) and the number of
modes belong to the experiment, so that logs taken with, say, another payload can
be fitted jointly with shared free parameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from twfbip_jax.coordinates import n_coordinates, state_names
from twfbip_jax.dynamics import constraint_row
from twfbip_jax.params import Params
from twfbip_jax.policies import GivenVoltages, NoMotor, PaperLaw
from twfbip_jax.rigs import get_rig
from twfbip_jax.simulate import SOLVERS, Simulation, simulate

from .inputs import INTERPOLATIONS, LogInput
from .logs import Log, LogError, OUTPUT_COLUMNS

RIGS = ("clamped", "robot", "planar")
MOTOR_POLICIES = ("paper", "none")
# Outputs that are identically zero on a rig carry no information: a log column of
# them is a mistake (wrong rig or wrong column), so it is refused.
ZERO_OUTPUTS = {
    "clamped": ("X", "Y", "phi", "theta1", "theta2", "Fs"),
    "planar": ("Y", "phi", "Fs"),
    "robot": (),
}


class ExperimentError(ValueError):
    """An experiment's settings do not fit its log or rig."""


@dataclass(frozen=True)
class SimOptions:
    """Solver and model options of the fit's simulations (all static: a change recompiles).

    The tolerances are looser than `simulate`'s defaults: a fit needs the response to
    well below the measurement noise, not to 1e-8, and the Jacobian is the exact
    derivative of the discretised solution (forward mode), so it stays consistent.
    `atol` is small because beam coordinates are ~1e-5.
    """

    solver: str = "tsit5"
    rtol: float = 1e-6
    atol: float = 1e-10
    max_steps: int = 100_000
    tilt_limit: float | None = math.pi / 2
    motor_reaction: bool = False
    self_weight_stiffness: bool = False
    basis: str = "uniform"
    interpolation: str = "pchip"
    motor_policy: str = "paper"

    def __post_init__(self):
        if self.solver not in SOLVERS:
            raise ExperimentError(f"unknown ODE solver {self.solver!r}; expected one of {', '.join(SOLVERS)}")
        if self.interpolation not in INTERPOLATIONS:
            raise ExperimentError(
                f"unknown input interpolation {self.interpolation!r}; expected one of {', '.join(INTERPOLATIONS)}"
            )
        if self.motor_policy not in MOTOR_POLICIES:
            raise ExperimentError(
                f"unknown motor policy {self.motor_policy!r}; expected one of {', '.join(MOTOR_POLICIES)}"
            )
        if not (self.rtol > 0 and self.atol > 0):
            raise ExperimentError(f"tolerances must be > 0, got rtol={self.rtol}, atol={self.atol}")


def state_direction(rig: str, n: int, name: str) -> Float[np.ndarray, " S"]:
    """The full-state change `(q, q_dot)` when the rig's coordinate behind `name` moves by 1.

    On the planar rig the sides are tied, so `theta1` moves `theta1` and `theta2`;
    a coordinate the rig locks (the clamped rig's `X`) raises `ExperimentError`.
    """
    names = state_names(n)
    if name not in names:
        raise ExperimentError(
            f"unknown state {name!r}; expected a coordinate ({', '.join(names[: len(names) // 2])}) "
            "or a rate (the same with _dot)"
        )
    N = n_coordinates(n)
    E = get_rig(rig).embedding(n)
    i = names.index(name)
    rate = i >= N
    rows = E[i - N if rate else i]
    cols = np.flatnonzero(rows)
    if cols.size == 0:
        raise ExperimentError(f"state {name!r} is locked at zero on the {rig!r} rig")
    q = E[:, cols[0]]
    return np.concatenate([np.zeros(N), q]) if rate else np.concatenate([q, np.zeros(N)])


def full_state(rig: str, n: int, values: Mapping[str, float]) -> Float[np.ndarray, " S"]:
    """Full initial state from named entries, through the rig's free coordinates."""
    y = np.zeros(2 * n_coordinates(n))
    for name, value in values.items():
        d = state_direction(rig, n, name)
        k = np.flatnonzero(d)
        current = y[k]
        if np.any((current != 0) & (current != value)):
            raise ExperimentError(
                f"initial state {name!r} = {value:g} conflicts with a tied coordinate already set to "
                f"{current[current != 0][0]:g} on the {rig!r} rig"
            )
        y = np.where(d != 0, d * value, y)
    if get_rig(rig).nonholonomic:
        N = n_coordinates(n)
        slip = float(np.asarray(constraint_row(jnp.asarray(y[:N]))) @ y[N:])
        if abs(slip) > 1e-12:
            raise ExperimentError(
                f"initial velocity violates the no-slip constraint: sin(phi) X_dot - cos(phi) Y_dot = {slip:g}, "
                "expected 0 (set X_dot along the heading, not Y_dot)"
            )
    return y


def simulated_outputs(sim: Simulation, names: tuple[str, ...]) -> Float[Array, "K m"]:
    """The log's output columns from a simulation, in the order of `names`."""
    columns = []
    for name in names:
        if name in ("X", "Y", "phi", "theta1", "theta2"):
            columns.append(sim.coordinate(name))
        elif name in ("w1_tip", "w2_tip"):
            columns.append(sim.tip_deflection[:, int(name[1]) - 1])
        elif name == "Fs":
            columns.append(sim.lateral_force)
        elif name in ("i1", "i2"):
            columns.append(sim.motor_current[:, int(name[1]) - 1])
        else:
            raise KeyError(f"unknown output {name!r}; expected one of {', '.join(OUTPUT_COLUMNS)}")
    return jnp.stack(columns, axis=1)


@dataclass(frozen=True, eq=False)
class Experiment:
    """A log, the rig it was taken on, and what is held fixed when fitting it.

    `overrides`: fixed parameter values `{name: value}` over the paper defaults with
    `n_modes` modes; `y0`: fixed initial state by name (`theta1`, `q1_1_dot`, ...),
    zero elsewhere; `options`: the simulation options (`SimOptions`).
    """

    log: Log
    rig: str = "robot"
    n_modes: int = 2
    overrides: Mapping[str, Any] = field(default_factory=dict)
    y0: Mapping[str, float] = field(default_factory=dict)
    options: SimOptions = field(default_factory=SimOptions)

    def __post_init__(self):
        if self.rig not in RIGS:
            raise ExperimentError(f"unknown rig {self.rig!r}; expected one of {', '.join(RIGS)}")
        for name in self.log.output_names:
            if name in ZERO_OUTPUTS[self.rig]:
                raise LogError(
                    f"{self.log.path}: column {name!r}: this output is always zero on the {self.rig!r} rig; "
                    f"expected outputs among {', '.join(c for c in OUTPUT_COLUMNS if c not in ZERO_OUTPUTS[self.rig])}"
                )
        self.base_params()  # validates the overrides and the number of modes now
        self.initial_state()

    def base_params(self) -> Params:
        """Paper defaults with `n_modes` modes and the fixed overrides (`ParameterError` if bad)."""
        return Params.paper(self.n_modes).replace(**dict(self.overrides))

    def initial_state(self) -> Float[np.ndarray, " S"]:
        return full_state(self.rig, self.base_params().n_modes, self.y0)

    @property
    def times(self) -> Float[np.ndarray, " K"]:
        """Sample times from the first one: the simulation starts at the log's first row."""
        return self.log.t - self.log.t[0]

    def piezo(self) -> LogInput:
        return LogInput.from_samples(self.times, self.log.piezo, self.options.interpolation)

    def motor(self):
        """The logged motor voltages when the log has them, else the chosen policy."""
        if self.log.motor is not None:
            return GivenVoltages(LogInput.from_samples(self.times, self.log.motor, self.options.interpolation))
        return PaperLaw() if self.options.motor_policy == "paper" else NoMotor()

    def simulate(self, params: Params, y0=None, *, adjoint: str = "recursive", check: bool = False) -> Simulation:
        """Simulate this experiment at the log's sample times."""
        o = self.options
        ts = self.times
        return simulate(
            params, self.piezo(), self.motor(), rig=self.rig, t1=float(ts[-1]), ts=ts,
            y0=self.initial_state() if y0 is None else y0, solver=o.solver, rtol=o.rtol, atol=o.atol,
            max_steps=o.max_steps, tilt_limit=o.tilt_limit, motor_reaction=o.motor_reaction,
            self_weight_stiffness=o.self_weight_stiffness, basis=o.basis, adjoint=adjoint, check=check,
        )
