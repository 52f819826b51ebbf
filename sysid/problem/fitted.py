"""A fitted model as a result file records it, and read back from that file.

`settings_json` is what `FitResult.to_json` adds so that the file alone rebuilds the
simulation a fit ran (rig, basis, modelling switches, solver settings, input
intersample per input channel, motor policy); `FittedModel.load` reads a result file back into the
`Model`, `Params` (the file's `estimates` over its `params`, every fixed value), `SolverOptions` and input
settings, so that `twfbip compare` can simulate logs the fit did not see.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from typing import Any, Mapping

import jax
import numpy as np

from twfbip_jax.structure.model import BASES, RIGS, Model, ModelError
from twfbip_jax.integration.options import SOLVERS, OptionsError, SolverOptions
from twfbip_jax.physics.params import ParameterError, Params
from twfbip_jax.inputs.policies import AbstractPolicy, NoMotor, PaperLaw

from sysid.problem.experiment import FIT_OPTIONS, Experiment
from sysid.data.inputs import channel_kinds
from sysid.data.logs import Log
from sysid.problem.measurement import MeasurementError, check_fixed, is_measurement_name, split_name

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
        # What `auto` read this log's channels as (a rebuild for another log reads that one's).
        "intersample_read": dict(experiment.kinds),
        "motor_policy": _policy_name(experiment.motor),
    }


def _with_estimates(params: Params, data: Mapping[str, Any], path: str) -> Params:
    """`params` with the file's `estimates` where `free_mask` marks them free (every entry of an
    estimate without a mask): what is simulated is what the file reports. `FittedModelError`
    names an estimate that is not finite or breaks its parameter's constraint."""
    estimates = data.get("estimates")
    if estimates is None:
        return params
    if not isinstance(estimates, Mapping):
        raise FittedModelError(f"{path}: entry 'estimates' must be an object {{name: value}}")
    masks = data.get("free_mask") if isinstance(data.get("free_mask"), Mapping) else {}
    changes = {}
    for name, value in estimates.items():
        if name.startswith("y0.") or is_measurement_name(name):
            continue  # a log's fitted initial state or a sensor's term (`measurement`), not a parameter of the model
        if name not in Params.names():
            raise FittedModelError(f"{path}: entry 'estimates': unknown parameter {name!r}")
        current = np.asarray(getattr(params, name), dtype=float)
        try:
            # JSON null (a NaN written by `json_safe`) reads as NaN.
            arr = np.asarray(jax.tree.map(lambda v: np.nan if v is None else v, value, is_leaf=lambda v: v is None),
                             dtype=float)
        except (TypeError, ValueError):
            raise FittedModelError(f"{path}: entry 'estimates.{name}': expected numbers, got {value!r}") from None
        if arr.shape != current.shape:
            raise FittedModelError(f"{path}: entry 'estimates.{name}': shape {arr.shape}, but the model's {name} has "
                                   f"shape {current.shape}")
        mask = masks.get(name)
        mask = np.ones(current.shape, bool) if mask is None else np.asarray(mask, dtype=bool)
        if mask.shape != current.shape:
            raise FittedModelError(f"{path}: entry 'free_mask.{name}': shape {mask.shape}, expected {current.shape}")
        constraint = Params.constraint(name)
        for index in zip(*np.nonzero(mask)) if mask.ndim else ([()] if mask else []):
            v = arr[index]
            label = name + (f"[{','.join(map(str, index))}]" if index else "")
            if not np.isfinite(v):
                raise FittedModelError(f"{path}: entry 'estimates': {label} = {v} is not a finite number")
            if not constraint.check(np.asarray(v)):
                raise FittedModelError(f"{path}: entry 'estimates': {label} = {v:g} must be {constraint.description}")
        changes[name] = np.where(mask, arr, current)
    try:
        return params.replace(**changes)
    except ParameterError as e:
        raise FittedModelError(f"{path}: entry 'estimates': {e}") from None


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
        params = _with_estimates(params, data, path)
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
        """The log simulated with the fitted model (from `y0`, default rest); `FittedModelError`
        when the log's columns say it was taken on another rig or with another number of modes."""
        n = self.params.n_modes
        modal = sorted({int(m.group(1)) for c in log.ignored if (m := re.fullmatch(r"q[12]_(\d+)", c))})
        if modal and modal[-1] != n:
            raise FittedModelError(f"{log.path}: the log has modal columns of {modal[-1]} modes (q1_{modal[-1]}) but "
                                   f"{self.path} was fitted with {n}; compare a log of the same number of modes")
        zero = [c for c in log.output_names if c in self.model.rig.zero_outputs]
        if zero:
            raise FittedModelError(f"{log.path}: column {zero[0]!r} is always zero on the {self.model.rig.name!r} rig "
                                   f"that {self.path} was fitted on: a log of another rig")
        return Experiment(
            log, model=self.model, n_modes=self.params.n_modes, overrides=self.params.to_dict(), y0=dict(y0 or {}),
            options=self.options, intersample=dict(self.intersample), motor=self.motor,
            measurement={k: v for k, v in self.measurement.items() if split_name(k)[1] in log.outputs},
        )
