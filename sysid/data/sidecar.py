"""The sidecar `LOG.json` beside `LOG.csv`: what is known of the test that the CSV cannot say.

    {"rig": "clamped",
     "params": {"L": 0.27},
     "channels": {"V1": {"unit": "V", "intersample": "zoh"},
                  "w1_tip": {"unit": "m", "noise": 2e-8, "delay": 0.003, "offset": 1e-5},
                  "strain1": {"gain": 1.04, "quantum": 1e-7}}}

Every key is optional. `channels.NAME.unit` is checked against the log format's
SI unit (a log in mm is refused, not fitted); `intersample` (inputs only) is as
`--intersample`, `noise` (outputs only) a known noise standard deviation in the
channel's unit; `offset`, `gain`, `delay`, `drift` (outputs only) are known terms
of the channel's measurement model (`sysid.problem.measurement`: a calibration,
held fixed unless `--free` names them); `quantum` (outputs only) the DAQ's
quantisation step in the channel's unit (its noise floor is at least
`quantum / sqrt(12)`; without it the step is detected from the logged values); `rig` and `params` (fixed values, as `--set`) are those of this
test. The command line overrides each of them. Bad content is a `SidecarError`
naming the file and the key.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from typing import Any

from twfbip_jax.structure.model import RIGS
from twfbip_jax.structure.outputs import INPUT_CHANNELS, MEASURED_OUTPUTS, output_table

from sysid.problem.measurement import MeasurementError, check_fixed
from sysid.data.inputs import KINDS, kind_name

KEYS = ("rig", "params", "channels")
# The summary `twfbip design` writes beside its `design.csv` carries this mark: it describes
# the designed input, not a test, so it is no sidecar of that file.
DESIGN_MARK = ("written_by", "twfbip design")
MEASUREMENT_KEYS = ("offset", "gain", "delay", "drift")
CHANNEL_KEYS = ("unit", "intersample", "noise", "quantum") + MEASUREMENT_KEYS


class SidecarError(ValueError):
    """A sidecar file cannot be used; the message names the file and the key."""


@dataclass(frozen=True)
class Sidecar:
    """A sidecar's content: `rig` name or None, `params` overrides, per-channel `units`,
    `intersample` of inputs, `noise` sigmas and `quantum` steps of outputs, and fixed
    `measurement` terms `{"gain.strain1": 1.04}`."""

    path: str
    rig: str | None = None
    params: dict[str, Any] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)
    intersample: dict[str, str] = field(default_factory=dict)
    noise: dict[str, float] = field(default_factory=dict)
    quantum: dict[str, float] = field(default_factory=dict)
    measurement: dict[str, float] = field(default_factory=dict)


def sidecar_path(log_path: str | os.PathLike) -> str:
    """`LOG.json` for `LOG.csv` (the log's name with its extension replaced)."""
    return os.path.splitext(os.fspath(log_path))[0] + ".json"


def _channel(path: str, name: str, entry: Any, out: dict) -> None:
    key = f"channels.{name}"
    table = output_table(1)
    if name not in INPUT_CHANNELS + MEASURED_OUTPUTS:
        raise SidecarError(f"{path}: key {key!r}: unknown channel; expected inputs {', '.join(INPUT_CHANNELS)} "
                           f"or outputs {', '.join(MEASURED_OUTPUTS)}")
    if not isinstance(entry, dict):
        raise SidecarError(f"{path}: key {key!r}: expected an object with {', '.join(CHANNEL_KEYS)}")
    for k, v in entry.items():
        if k not in CHANNEL_KEYS:
            raise SidecarError(f"{path}: key '{key}.{k}': unknown; expected {', '.join(CHANNEL_KEYS)}")
    if "unit" in entry:
        unit = table[name].unit
        if entry["unit"] != unit:
            raise SidecarError(f"{path}: key '{key}.unit': {entry['unit']!r}, but column {name} is in {unit!r} "
                               "(SI, docs/log_format.md); convert the log")
        out["units"][name] = unit
    if "intersample" in entry:
        if name not in INPUT_CHANNELS:
            raise SidecarError(f"{path}: key '{key}.intersample': {name} is an output; intersample is for inputs")
        try:
            out["intersample"][name] = kind_name(str(entry["intersample"]))
        except ValueError:
            raise SidecarError(f"{path}: key '{key}.intersample': {entry['intersample']!r}; expected one of "
                               f"{', '.join(KINDS)}") from None
    if "noise" in entry:
        sigma = entry["noise"]
        if name not in MEASURED_OUTPUTS:
            raise SidecarError(f"{path}: key '{key}.noise': {name} is an input; noise is for outputs")
        if isinstance(sigma, bool) or not isinstance(sigma, (int, float)) or not (math.isfinite(sigma) and sigma > 0):
            raise SidecarError(f"{path}: key '{key}.noise': expected a noise standard deviation > 0 in {table[name].unit}, "
                               f"got {sigma!r}")
        out["noise"][name] = float(sigma)
    if "quantum" in entry:
        q = entry["quantum"]
        if name not in MEASURED_OUTPUTS:
            raise SidecarError(f"{path}: key '{key}.quantum': {name} is an input; quantum is for outputs")
        if isinstance(q, bool) or not isinstance(q, (int, float)) or not (math.isfinite(q) and q > 0):
            raise SidecarError(f"{path}: key '{key}.quantum': expected a quantisation step > 0 in {table[name].unit}, "
                               f"got {q!r}")
        out["quantum"][name] = float(q)
    for term in MEASUREMENT_KEYS:
        if term not in entry:
            continue
        if name not in MEASURED_OUTPUTS:
            raise SidecarError(f"{path}: key '{key}.{term}': {name} is an input; measurement terms are for outputs")
        try:
            out["measurement"].update(check_fixed({f"{term}.{name}": entry[term]}, (name,), f"{path}: key '{key}.{term}'"))
        except MeasurementError as e:
            raise SidecarError(str(e)) from None


def load_sidecar(log_path: str | os.PathLike) -> Sidecar | None:
    """The sidecar of `log_path`, or None if there is none."""
    path = sidecar_path(log_path)
    if not os.path.exists(path):
        return None
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except (OSError, UnicodeDecodeError) as e:
        raise SidecarError(f"{path}: cannot read: {getattr(e, 'strerror', None) or e}") from None
    except json.JSONDecodeError as e:
        raise SidecarError(f"{path}: not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})") from None
    if not isinstance(data, dict):
        raise SidecarError(f"{path}: expected a JSON object with keys among {', '.join(KEYS)}")
    if data.get(DESIGN_MARK[0]) == DESIGN_MARK[1]:
        return None
    for key in data:
        if key not in KEYS:
            raise SidecarError(f"{path}: key {key!r}: unknown; expected {', '.join(KEYS)}")
    rig = data.get("rig")
    if rig is not None and rig not in RIGS:
        raise SidecarError(f"{path}: key 'rig': {rig!r}; expected one of {', '.join(RIGS)}")
    params = data.get("params", {})
    if not isinstance(params, dict):
        raise SidecarError(f"{path}: key 'params': expected an object {{name: value}}")
    channels = data.get("channels", {})
    if not isinstance(channels, dict):
        raise SidecarError(f"{path}: key 'channels': expected an object {{column: {{{', '.join(CHANNEL_KEYS)}}}}}")
    out: dict[str, dict] = {"units": {}, "intersample": {}, "noise": {}, "quantum": {}, "measurement": {}}
    for name, entry in channels.items():
        _channel(path, name, entry, out)
    return Sidecar(path=path, rig=rig, params=dict(params), **out)
