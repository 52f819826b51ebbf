"""Validation of a fitted model on logs it was not fitted to, as MATLAB's `compare`.

Each log is simulated with the fitted model as its result file records it
(`fitted.FittedModel`): its inputs, from rest (or a given initial state), at its
sample times, through the fit's measurement model (its fixed and shared fitted terms:
offset, gain, delay, drift). Reported per output: the fit percent `100 (1 - |y - y_hat| / |y - mean y|)`
(`result.fit_percent`), per log and pooled over the logs, and the residual analysis
(`residual_analysis`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import jax.numpy as jnp
import numpy as np
from jaxtyping import Float

from twfbip_jax.structure.outputs import fields_for, output_columns

from sysid.problem.experiment import Experiment
from sysid.problem.measurement import Measurement
from sysid.problem.noise import resolution
from sysid.problem.fitted import FittedModel
from sysid.data.logs import Log
from sysid.results.residual_analysis import ResidualAnalysis, analyse_logs
from sysid.results.result import fit_percent


@dataclass(frozen=True, eq=False)
class Comparison:
    """Measured against simulated on held-out logs: `simulated` `(K, m)` per log, in the
    log's output order; fit percent per log and pooled; the residual analysis."""

    fitted: FittedModel
    experiments: list[Experiment]
    simulated: list[Float[np.ndarray, "K m"]]
    fit_percent_per_log: list[dict[str, float]]
    fit_percent: dict[str, float]
    residuals: ResidualAnalysis

    @property
    def logs(self) -> list[Log]:
        return [e.log for e in self.experiments]

    def to_json(self) -> dict[str, Any]:
        return {
            "result": self.fitted.path,
            "logs": [log.path for log in self.logs],
            "fit_percent": self.fit_percent,
            "fit_percent_per_log": self.fit_percent_per_log,
            **self.residuals.to_json(),
        }


def compare(fitted: FittedModel, logs: Sequence[Log], y0: Mapping[str, float] | None = None) -> Comparison:
    """Simulate every log with the fitted model and score it (`SimulationError` if a run fails)."""
    experiments = [fitted.experiment(log, y0) for log in logs]
    simulated, per_log = [], []
    pooled: dict[str, tuple[list, list]] = {}
    for exp in experiments:
        names = exp.log.output_names
        sim = output_columns(exp.simulate(fitted.params, check=True, fields=fields_for(names)), names)
        if exp.measurement:  # through the fit's sensor chain
            sim = Measurement.build(names, exp.measurement)(jnp.asarray(exp.times), sim)
        sim = np.asarray(sim)
        simulated.append(sim)
        per_log.append({name: fit_percent(exp.log.outputs[name], sim[:, j]) for j, name in enumerate(names)})
        for j, name in enumerate(names):
            measured, model = pooled.setdefault(name, ([], []))
            measured.append(exp.log.outputs[name])
            model.append(sim[:, j])
    overall = {name: fit_percent(np.concatenate(y), np.concatenate(y_hat)) for name, (y, y_hat) in pooled.items()}
    floors = [{n: resolution(e, n) for n in e.log.output_names} for e in experiments]
    return Comparison(fitted, experiments, simulated, per_log, overall, analyse_logs(logs, simulated, floors=floors))
