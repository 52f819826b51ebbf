"""A fitted model as a result file records it, and read back from that file.

`settings_json` is what `FitResult.to_json` adds so that the file alone rebuilds the
simulation a fit ran (rig, basis, modelling switches, solver settings, input
intersample per input channel, motor policy); `FittedModel.load` reads a result file back into the
`Model`, `Params` (the estimates with every fixed value), `SolverOptions` and input
settings, so that `twfbip compare` can simulate logs the fit did not see.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Any, Mapping

from twfbip_jax.structure.model import BASES, RIGS, Model, ModelError
from twfbip_jax.integration.options import SOLVERS, OptionsError, SolverOptions
from twfbip_jax.physics.params import ParameterError, Params
from twfbip_jax.inputs.policies import AbstractPolicy, NoMotor, PaperLaw

from sysid.problem.experiment import FIT_OPTIONS, Experiment
from sysid.data.inputs import channel_kinds
from sysid.data.logs import Log
from sysid.problem.measurement import MeasurementError, check_fixed, split_name

#: Motor policies for logs without `Va1, Va2`, by the name a result file records.
MOTOR_POLICIES: dict[str, type[AbstractPolicy]] = {"paper": PaperLaw, "none": NoMotor}


class FittedModelError(ValueError):
    """A result file cannot be read back as a model; the message names the file and the entry."""


def _policy_name(policy: AbstractPolicy) -> str:
    return next((k for k, v in MOTOR_POLICIES.items() if type(policy) is v), type(policy).__name__)


def settings_json(experiment: Experiment) -> dict[str, Any]:
    """The entries of a result file that rebuild the experiment's simulation (not the parameters)."""
    model, options = experiment.model, experiment.options
    return {
        "model": {
            "rig": model.rig.name, "basis": model.basis_name, "n_modes": experiment.params.n_modes,
            "motor_reaction": model.motor_reaction, "self_weight_stiffness": model.self_weight_stiffness,
        },
        "options": {"solver": options.solver_name, "rtol": options.rtol, "atol": options.atol,
                    "max_steps": options.max_steps},
        "intersample": channel_kinds(experiment.intersample),
        "motor_policy": _policy_name(experiment.motor),
    }


@dataclass(frozen=True)
class FittedModel:
    """What a fit identified, ready to simulate another log of the same rig."""

    path: str
    model: Model
    params: Params
    options: SolverOptions
    intersample: Mapping[str, str]
    motor: AbstractPolicy
    #: The fit's measurement terms `{"delay.w1_tip": 0.004}` (`sysid.problem.measurement`).
    measurement: Mapping[str, float] = field(default_factory=dict)

    @classmethod
    def from_json(cls, data: Mapping[str, Any], path: str = "<result>") -> "FittedModel":
        def entry(key: str, where: Mapping[str, Any] = data, what: str = ""):
            if not isinstance(where, Mapping) or key not in where:
                raise FittedModelError(
                    f"{path}: no entry {what + key!r}; expected a result file of `twfbip fit` (one written before "
                    "the fit recorded its model cannot be compared: refit)"
                )
            return where[key]

        model_rec, options_rec = entry("model"), entry("options")
        try:
            model = Model.from_names(
                entry("rig", model_rec, "model."), entry("basis", model_rec, "model."),
                motor_reaction=bool(entry("motor_reaction", model_rec, "model.")),
                self_weight_stiffness=bool(entry("self_weight_stiffness", model_rec, "model.")),
            )
            solver = entry("solver", options_rec, "options.")
            if solver not in SOLVERS:
                raise OptionsError(f"unknown solver {solver!r}; expected one of {', '.join(SOLVERS)}")
            options = SolverOptions(
                solver=SOLVERS[solver](), rtol=float(entry("rtol", options_rec, "options.")),
                atol=float(entry("atol", options_rec, "options.")),
                max_steps=int(entry("max_steps", options_rec, "options.")), tilt_limit=FIT_OPTIONS.tilt_limit,
            )
        except (ModelError, OptionsError, TypeError, ValueError) as e:
            if isinstance(e, FittedModelError):
                raise
            raise FittedModelError(f"{path}: entry 'model' or 'options': {e}") from None
        params_rec = entry("params")
        # A joint fit records one parameter set per log; its estimates are shared, and
        # a held-out log is simulated with the first log's fixed values.
        if isinstance(params_rec, list) and params_rec:
            params_rec = params_rec[0]
        if not isinstance(params_rec, Mapping):
            raise FittedModelError(f"{path}: entry 'params' must be an object {{name: value}}")
        try:
            params = Params.from_overrides(dict(params_rec))
        except ParameterError as e:
            raise FittedModelError(f"{path}: entry 'params': {e}") from None
        n_modes = entry("n_modes", model_rec, "model.")
        if n_modes != params.n_modes:
            raise FittedModelError(f"{path}: 'model.n_modes' is {n_modes} but 'params.zeta' has {params.n_modes} modes")
        intersample, policy = entry("intersample"), entry("motor_policy")
        try:
            intersample = channel_kinds(intersample if isinstance(intersample, Mapping) else {"?": intersample})
        except ValueError as e:
            raise FittedModelError(f"{path}: entry 'intersample': {e}") from None
        if policy not in MOTOR_POLICIES:
            raise FittedModelError(f"{path}: 'motor_policy' {policy!r} cannot be rebuilt; expected one of "
                                   f"{', '.join(MOTOR_POLICIES)}")
        measurement = data.get("measurement", {})
        try:
            if not isinstance(measurement, Mapping):
                raise MeasurementError("expected an object {term.column: value}")
            for name, value in measurement.items():
                check_fixed({name: value}, (split_name(name)[1],), "")
        except MeasurementError as e:
            raise FittedModelError(f"{path}: entry 'measurement': {str(e).lstrip(': ')}") from None
        return cls(path, model, params, options, intersample, MOTOR_POLICIES[policy](), dict(measurement))

    @classmethod
    def load(cls, path: str | os.PathLike) -> "FittedModel":
        """Read a result file of `twfbip fit`; `FittedModelError` names the file and what is wrong."""
        path = os.fspath(path)
        try:
            with open(path, encoding="utf-8") as fh:
                data = json.load(fh)
        except FileNotFoundError:
            raise FittedModelError(f"{path}: no such file") from None
        except IsADirectoryError:
            raise FittedModelError(f"{path}: is a directory, expected a result file (JSON)") from None
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise FittedModelError(f"{path}: not a valid JSON result file: {e}") from None
        except OSError as e:
            raise FittedModelError(f"{path}: cannot read: {e.strerror}") from None
        if not isinstance(data, dict):
            raise FittedModelError(f"{path}: expected a JSON object (a result file of `twfbip fit`)")
        return cls.from_json(data, path)

    def experiment(self, log: Log, y0: Mapping[str, float] | None = None) -> Experiment:
        """The log simulated with the fitted model (from `y0`, default rest)."""
        return Experiment(
            log, model=self.model, n_modes=self.params.n_modes, overrides=self.params.to_dict(), y0=dict(y0 or {}),
            options=self.options, intersample=dict(self.intersample), motor=self.motor,
            measurement={k: v for k, v in self.measurement.items() if split_name(k)[1] in log.outputs},
        )
