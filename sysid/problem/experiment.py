"""An experiment: one log together with its model and the settings held fixed in a fit.

The experiment turns a log into what `simulate` needs (inputs as signals, sample
times from zero, the initial state) and a simulation back into the log's output
columns (`twfbip_jax.structure.outputs`). Fixed parameter values (`overrides`, the command
line's fixed values), the number of modes, the `Model` (rig, basis, switches) and the
`SolverOptions` belong to the experiment, so that logs taken with, say, another
payload can be fitted jointly with shared free parameters. So do what is known of
the test itself: how each input was held between samples (`intersample`) and the
noise of each output (`noise`), which a sidecar `LOG.json` may give.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any, Mapping

import diffrax
import numpy as np
from jaxtyping import Float

from twfbip_jax.structure.model import Model
from twfbip_jax.integration.options import SolverOptions
from twfbip_jax.structure.outputs import MEASURED_OUTPUTS
from twfbip_jax.physics.params import Params
from twfbip_jax.inputs.policies import AbstractPolicy, GivenVoltages, PaperLaw
from twfbip_jax.integration.simulate import Simulation, simulate
from twfbip_jax.structure.state import StateError, full_state

from twfbip_jax.inputs.signals import Sampled

from sysid.data.inputs import channel_kinds, logged_channels, resolved_kinds, step_warnings
from sysid.data.logs import MOTOR_COLUMNS, PIEZO_COLUMNS, Log, LogError
from sysid.problem.measurement import MeasurementError, check_fixed, split_name

# A fit needs the response to well below the measurement noise, not to 1e-8, and
# its Jacobian is the exact derivative of the discretised solution (forward mode),
# so it stays consistent with the cost. atol is small because beam coordinates are ~1e-5.
FIT_OPTIONS = SolverOptions(solver=diffrax.Tsit5(), rtol=1e-6, atol=1e-10, max_steps=100_000)


STEPS = ("grid", "adaptive")


class ExperimentError(ValueError):
    """An experiment's settings do not fit its log or rig."""


class ZeroOutputError(LogError):
    """A log's output column is always zero on the experiment's rig: `column` names it,
    `zero` lists every output the rig keeps at zero."""

    def __init__(self, message: str, column: str, zero: tuple[str, ...]):
        super().__init__(message)
        self.column, self.zero = column, tuple(zero)


@dataclass(frozen=True, kw_only=True, eq=False)
class Conditions:
    """What an experiment holds fixed besides its log and its parameter values: declared once
    for `Experiment` and for a fit's settings of every log (`sysid.FitSettings`).

    `model`: rig, basis and modelling switches; `n_modes`: modes of the paper defaults;
    `y0`: fixed initial state by name (`theta1`, `q1_1_dot`, ...), zero elsewhere;
    `options`: the solver settings of the fit's simulations; `intersample`: how each
    logged input is read between samples (`{"V1": "zoh"}`; channels not named are
    `auto`: spline, or pchip where the channel holds a step, `sysid.data.inputs.DEFAULT_INTERSAMPLE`); `motor`: the motor policy when the log has no `Va1, Va2`, or a sampled
    policy (a `DigitalController`) that closes the loop whatever the log's `Va` columns
    say; `noise`: known noise standard deviations of outputs `{name: sigma}` in their SI
    units (the others are estimated); `steps`: "grid" for the fit's fixed steps on the
    sample grid (`sysid.problem.grid`), "adaptive" for the adaptive solver at `options`'
    tolerances; `measurement`: fixed terms of the outputs' measurement model
    `{"gain.strain1": 1.02, "delay.w1_tip": 0.003}` (`sysid.problem.measurement`; the
    others are an ideal sensor's unless free); `quantum`: known quantisation steps of
    outputs `{name: step}` (the noise model's floor, `sysid.problem.noise`).
    """

    model: Model = field(default_factory=Model)
    n_modes: int = 2
    y0: Mapping[str, float] = field(default_factory=dict)
    options: SolverOptions = FIT_OPTIONS
    intersample: Mapping[str, str] = field(default_factory=dict)
    motor: AbstractPolicy = field(default_factory=PaperLaw)
    noise: Mapping[str, float] = field(default_factory=dict)
    steps: str = "grid"
    measurement: Mapping[str, float] = field(default_factory=dict)
    quantum: Mapping[str, float] = field(default_factory=dict)

    def conditions_for(self, log: Log) -> dict[str, Any]:
        """These conditions as `Experiment` keywords for `log`: of the noise, measurement terms
        and quantisation steps, those of its outputs (one setting serves logs of other columns)."""
        return dict(
            model=self.model, n_modes=self.n_modes, y0=dict(self.y0), options=self.options,
            intersample=dict(self.intersample), motor=self.motor, steps=self.steps,
            noise={k: v for k, v in self.noise.items() if k in log.outputs},
            measurement={k: v for k, v in self.measurement.items() if split_name(k)[1] in log.outputs},
            quantum={k: v for k, v in self.quantum.items() if k in log.outputs},
        )


@dataclass(frozen=True, eq=False)
class Experiment(Conditions):
    """A log, the model it was taken on, and what is held fixed when fitting it.

    `log`: the data; `overrides`: fixed parameter values `{name: value}` over the paper
    defaults with `n_modes` modes; the rest are the `Conditions` (model, initial state,
    solver options, intersample behaviour, motor policy, known noise, steps, measurement
    terms, quantisation), checked against the log here.
    """

    log: Log
    overrides: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.model, Model):
            raise ExperimentError(f"model must be a twfbip_jax.Model, got {self.model!r}")
        try:
            self.kinds
        except ValueError as e:
            raise ExperimentError(f"{self.log.path}: {e}") from None
        if self.steps not in STEPS:
            raise ExperimentError(f"steps must be one of {', '.join(STEPS)}, got {self.steps!r}")
        for name, sigma in self.noise.items():
            if name not in self.log.outputs:
                raise ExperimentError(
                    f"{self.log.path}: noise of {name!r}, which is not a fitted output of this log "
                    f"({', '.join(self.log.output_names)})"
                )
            if not (isinstance(sigma, (int, float)) and not isinstance(sigma, bool) and np.isfinite(sigma) and sigma > 0):
                raise ExperimentError(f"{self.log.path}: noise of {name!r} must be a finite number > 0, got {sigma!r}")
        try:
            check_fixed(self.measurement, self.log.output_names, self.log.path)
        except MeasurementError as e:
            raise ExperimentError(str(e)) from None
        zero = self.model.rig.zero_outputs
        for name in self.log.output_names:
            if name in zero:
                raise ZeroOutputError(
                    f"{self.log.path}: column {name!r}: this output is always zero on the {self.rig!r} rig; "
                    f"expected outputs among {', '.join(c for c in MEASURED_OUTPUTS if c not in zero)}", name, tuple(zero)
                )
        self.params  # validates the overrides and the number of modes now
        self.initial_state()
        self.motor_policy()

    @property
    def rig(self) -> str:
        """The rig's name (`robot`, `clamped`, `planar`)."""
        return self.model.rig.name

    @functools.cached_property
    def params(self) -> Params:
        """Paper defaults with `n_modes` modes and the fixed overrides (`ParameterError` if bad)."""
        return Params.paper(self.n_modes).replace(**dict(self.overrides))

    def initial_state(self) -> Float[np.ndarray, " S"]:
        try:
            return full_state(self.model.rig, self.params.n_modes, self.y0)
        except StateError as e:
            raise ExperimentError(str(e)) from None

    @property
    def times(self) -> Float[np.ndarray, " K"]:
        """Sample times from the first one: the simulation starts at the log's first row."""
        return self.log.t - self.log.t[0]

    @functools.cached_property
    def kinds(self) -> dict[str, str]:
        """The intersample behaviour of every input channel, `auto` read from this log's
        samples (`sysid.data.inputs.resolved_kinds`; ValueError if bad)."""
        return resolved_kinds(channel_kinds(self.intersample), self._input_channels())

    def _input_channels(self) -> dict[str, np.ndarray]:
        logged = PIEZO_COLUMNS if self.log.inputs is None else self.log.inputs  # None: not from a file, V1 and V2
        return logged_channels(self.log.piezo, self.log.motor, tuple(logged))

    def piezo(self) -> Sampled:
        return Sampled(self.times, self.log.piezo, tuple(self.kinds[c] for c in PIEZO_COLUMNS))

    def motor_policy(self) -> AbstractPolicy:
        """The logged motor voltages when the log has them, else the experiment's policy.

        A digital controller (a gains file's) closes the loop in the simulation
        instead, whatever the log's `Va` columns say (docs/shooting.md), bound to the log's samples.
        """
        if self.motor.holds_samples:
            try:
                return self.motor.bind(self.times)
            except ValueError as e:
                raise ExperimentError(f"{self.log.path}: {e}") from None
        if self.log.motor is not None:
            return GivenVoltages(Sampled(self.times, self.log.motor, tuple(self.kinds[c] for c in MOTOR_COLUMNS)))
        return self.motor

    def intersample_warnings(self) -> list[str]:
        """One line per logged input with a step that is read smoothly (`inputs.step_warnings`)."""
        return [f"{self.log.path}: {line}" for line in step_warnings(self.log.t, self._input_channels(), self.kinds)]

    def simulate(self, params: Params, y0=None, *, options: SolverOptions | None = None, check: bool = False,
                 fields=None) -> Simulation:
        """Simulate this experiment at the log's sample times (with `options`, default the experiment's);
        a digital controller closes the loop in the same solve. `fields`: as in `simulate` (default all)."""
        return simulate(
            params, self.piezo(), self.motor_policy(), model=self.model, options=options or self.options,
            ts=self.times, y0=self.initial_state() if y0 is None else y0, check=check, fields=fields,
        )
