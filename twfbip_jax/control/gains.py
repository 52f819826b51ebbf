"""`gains.json`: a continuous-time `LinearFeedback` as a file (docs/control.md).

The fields follow the digital controller's gains file (`format`, `state`, `gain`,
`reference`, `offset_v`), so one reader can serve both; this one adds `kind`,
`inputs` (motor voltages, or piezo and motor voltages) and `limits_v` per input,
and writes `rate_hz: null` (the law acts continuously). A file with a `rate_hz`
is read as the same law acting continuously (its zero-order hold is not modelled here).
"""

from __future__ import annotations

import json
import math
import os

import numpy as np

from twfbip_jax.structure.coordinates import state_names
from twfbip_jax.files import write_json
from twfbip_jax.inputs.policies import INPUTS, MOTOR_INPUTS, LinearFeedback

GAINS_FORMAT = "twfbip-gains/1"


def policy_to_json(policy: LinearFeedback, n: int, **extra) -> dict:
    """The `gains.json` document of a linear feedback for `n` modes (`extra`: provenance fields)."""
    limits = np.asarray(policy.limits)
    return {
        "format": GAINS_FORMAT,
        "kind": "linear_feedback",
        "rate_hz": None,
        "state": state_names(n),
        "inputs": list(policy.inputs),
        "gain": np.asarray(policy.gain).tolist(),
        "reference": np.asarray(policy.reference).tolist(),
        "offset_v": np.asarray(policy.offset).tolist(),
        "limits_v": {u: (float(v) if math.isfinite(v) else None) for u, v in zip(policy.inputs, limits)},
        "smooth_saturation": bool(policy.smooth),
        **extra,
    }


def save_policy(path: str | os.PathLike, policy: LinearFeedback, n: int, **extra) -> None:
    write_json(path, policy_to_json(policy, n, **extra))


def _matrix(data: dict, key: str, shape: tuple) -> np.ndarray:
    try:
        value = np.asarray(data[key], dtype=float)
    except KeyError:
        raise ValueError(f"missing field {key!r}") from None
    except (TypeError, ValueError):
        raise ValueError(f"{key!r} must be numbers") from None
    if value.shape != shape or not np.all(np.isfinite(value)):
        raise ValueError(f"{key!r} must be finite numbers of shape {shape}, got shape {value.shape}")
    return value


def policy_from_json(data: dict, n: int) -> LinearFeedback:
    """A `LinearFeedback` from a `gains.json` document for `n` modes (`ValueError` names the field)."""
    if not isinstance(data, dict) or data.get("format") != GAINS_FORMAT:
        raise ValueError(f'not a gains file: expected "format": "{GAINS_FORMAT}"')
    if data.get("kind", "linear_feedback") != "linear_feedback":
        raise ValueError(f"kind {data.get('kind')!r}: only 'linear_feedback' is known")
    if data.get("state") != state_names(n):
        raise ValueError(f"'state' does not match {n} mode(s) per beam (expected {state_names(n)[:3]}... of "
                         f"{len(state_names(n))}); use the --modes the gains were designed for")
    inputs = tuple(data.get("inputs", MOTOR_INPUTS))
    if inputs not in (MOTOR_INPUTS, INPUTS):
        raise ValueError(f"'inputs' must be {list(MOTOR_INPUTS)} or {list(INPUTS)}, got {list(inputs)}")
    m, S = len(inputs), len(state_names(n))
    limits = data.get("limits_v")
    if limits is None and data.get("saturation_v") is not None:  # the digital file's one limit
        limits = {u: data["saturation_v"] for u in inputs}
    limits = limits or {}
    if not isinstance(limits, dict) or set(limits) - set(inputs):
        raise ValueError(f"'limits_v' must map some of {list(inputs)} to volts (or null)")
    values = [math.inf if limits.get(u) is None else float(limits[u]) for u in inputs]
    if any(not v > 0 for v in values):
        raise ValueError("'limits_v' must be > 0 V")
    return LinearFeedback(_matrix(data, "gain", (m, S)), _matrix(data, "reference", (S,)),
                          _matrix(data, "offset_v", (m,)), inputs=inputs, limits=values,
                          smooth=bool(data.get("smooth_saturation", False)))


def load_policy(path: str | os.PathLike, n: int) -> LinearFeedback:
    """`policy_from_json` of a file (`ValueError` names the file; a device is refused)."""
    from twfbip_jax.files import special_kind

    kind = special_kind(path)
    if kind is not None and "FIFO" not in kind:  # /dev/zero would be read until the memory is full
        raise ValueError(f"{path}: is {kind}, not a regular file; expected a gains file (JSON)")
    try:
        with open(path, encoding="utf-8") as fh:
            return policy_from_json(json.load(fh), n)
    except (OSError, json.JSONDecodeError, ValueError) as e:
        raise ValueError(f"{path}: {e}") from None
