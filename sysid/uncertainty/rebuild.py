"""The fit's problem rebuilt from its result file and its logs, at the estimate.

A result file of `twfbip fit` records the model, the solver settings, the inputs'
intersample behaviour and motor policy (`FittedModel`), every parameter as used
(the estimates among them), the free elements, the initial states, the noise
model's sigmas per log and output, and the steps (fixed grid or adaptive). That is
all a `Problem` needs: built from it, `z = 0` is the estimate (the free values'
starting guesses are the estimates) and the residuals are weighted as the fit
weighted them, so a profile, a posterior or a bootstrap continues where the fit
stopped.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from sysid.data.logs import load_log
from sysid.problem.experiment import Experiment
from sysid.problem.fitted import FittedModel, FittedModelError
from sysid.problem.free import FreeElement, build_free, parse_free
from sysid.problem.residuals import Problem


@dataclass(frozen=True, eq=False)
class Rebuilt:
    """A fit rebuilt: `problem` (at `z = 0` the estimate), its `experiments`, the result file's
    `data`, and `sigma2`, what scales the cost to a log-likelihood (1 when the fit's covariance came
    from the noise sigmas, else its residual variance)."""

    problem: Problem
    experiments: list[Experiment]
    data: dict[str, Any]
    sigma2: float

    @property
    def labels(self) -> list[str]:
        return self.problem.free.labels


def _estimate(estimates: Mapping[str, Any], e: FreeElement, path: str) -> float:
    try:
        value = estimates[e.name]
        value = value[e.experiment] if e.is_state else np.asarray(value, dtype=float)[e.index]
        return float(value)
    except (KeyError, IndexError, TypeError, ValueError):
        raise FittedModelError(f"{path}: entry 'estimates' has no value for the free {e.label}") from None


def rebuild(result: str | os.PathLike, logs: Sequence[str | os.PathLike]) -> Rebuilt:
    """The problem of the fit that wrote `result`, on `logs` (the fit's logs, in its order).

    Raises `FittedModelError` naming the file and entry, `LogError` for a log, and
    `ExperimentError`/`FreeParameterError` for a log the recorded model cannot take.
    """
    path = os.fspath(result)
    fitted = FittedModel.load(path)
    with open(path, encoding="utf-8") as fh:
        data = json.load(fh)
    if "shooting" in data:
        raise FittedModelError(f"{path}: a multiple-shooting fit; its segment states are not in the result file, "
                               "so it cannot be rebuilt (profile or sample a single-shooting fit)")
    recorded = data.get("logs") or []
    if len(recorded) != len(logs):
        raise FittedModelError(f"{path}: the fit used {len(recorded)} log(s) ({', '.join(map(str, recorded))}), "
                               f"{len(logs)} given; give the fit's logs in its order")
    noise = data.get("noise")
    if not isinstance(noise, list) or len(noise) != len(logs):
        raise FittedModelError(f"{path}: entry 'noise' must hold one object per log (the fit's noise model)")
    params = data["params"] if isinstance(data.get("params"), list) else [data.get("params")] * len(logs)
    states = data.get("initial_state") or [{}] * len(logs)
    steps = data.get("steps") or [{}] * len(logs)
    free_labels = data.get("free")
    if not isinstance(free_labels, list) or not free_labels:
        raise FittedModelError(f"{path}: entry 'free' must list the free values")
    parsed = parse_free(free_labels, fitted.params, len(logs))
    free_states = {(e.experiment, e.state) for e in parsed if e.is_state}
    experiments = []
    for k, log_path in enumerate(logs):
        outputs = tuple(noise[k])
        log = load_log(log_path, outputs)
        y0 = {name: float(v) for name, v in (states[k] or {}).items() if (k, name) not in free_states}
        kind = (steps[k] or {}).get("kind", "grid") if k < len(steps) else "grid"
        experiments.append(Experiment(
            log, model=fitted.model, n_modes=fitted.params.n_modes, overrides=dict(params[k] or {}), y0=y0,
            options=fitted.options, intersample=dict(fitted.intersample), motor=fitted.motor,
            steps="adaptive" if kind == "adaptive" else "grid",
        ))
    init = {e.label: _estimate(data.get("estimates", {}), e, path) for e in parsed if e.is_state}
    free = build_free(free_labels, experiments, init)
    sigmas = [{name: float(entry["sigma"]) for name, entry in noise[k].items()} for k in range(len(logs))]
    problem = Problem.build(experiments, free, sigmas)
    sigma2 = 1.0 if data.get("covariance_from") == "noise sigmas" else float(data.get("residual_variance", 1.0))
    return Rebuilt(problem, experiments, data, sigma2)


def wald(data: Mapping[str, Any], labels: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fit's estimates, standard errors (NaN where the fit has none) and correlation matrix, one
    entry per free label, from a result file's `estimates`, `stderr` and `correlation`."""
    values, stderr = [], []
    for label in labels:
        name, _, rest = label.partition("[")
        idx = tuple(int(i) for i in rest.rstrip("]").split(",")) if rest else ()
        for key, out in (("estimates", values), ("stderr", stderr)):
            entry = data.get(key, {}).get(name)
            if name.startswith("y0."):
                v = entry[idx[0]] if isinstance(entry, list) else None
            else:
                v = np.asarray(entry if entry is not None else np.nan, dtype=float)[idx] if entry is not None else None
            out.append(np.nan if v is None else float(v))
    corr = np.asarray((data.get("correlation") or {}).get("matrix") or np.full((len(labels),) * 2, np.nan), dtype=float)
    return np.asarray(values), np.asarray(stderr), corr
