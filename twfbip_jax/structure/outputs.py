"""The outputs of a run by column name: one table of name, unit and how each is computed.

Every place that turns a `Simulation` into named columns reads this table: the CSV
that `twfbip simulate` writes, the columns a test log may hold (`sysid.data.logs`), the
fitter's simulated outputs and the plots' axis units. A new sensor is one new row.

Roles: `time`; `input` (voltages the rig applies: read from a log as inputs);
`output` (what a rig measures: a log's fitted columns, the sensors of
docs/model.md among them); `derived` (computed, not measured: torques, energy, modal
coordinates, the rates no gyro reads).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import jax.numpy as jnp
from jaxtyping import Array, Float

from twfbip_jax.structure.coordinates import coordinate_names

ROLES = ("time", "input", "output", "derived")


@dataclass(frozen=True)
class Output:
    """One column: `compute(sim)` gives its `(K,)` samples from a `Simulation`, in `unit`."""

    name: str
    unit: str
    role: str
    description: str
    compute: Callable[..., Float[Array, " K"]]
    #: The largest magnitude the rig can show [unit]: a logged value beyond it is a
    #: unit or column mistake (a log in mm, counts or garbage), refused before a fit.
    limit: float = math.inf
    #: The optional `Simulation` field it reads (`simulate(..., fields=...)`); None for
    #: the time, coordinates and rates, which every run has.
    field: str | None = None


def _coordinate(name: str):
    return lambda sim: sim.coordinate(name)


def _column(field: str, j: int):
    return lambda sim: getattr(sim, field)[..., j]


def _of_field(name: str, unit: str, role: str, description: str, field: str, j: int | None = None,
              limit: float = math.inf) -> Output:
    """A column read from an optional `Simulation` field (its side `j`, or the whole field)."""
    compute = (lambda sim: getattr(sim, field)) if j is None else _column(field, j)
    return Output(name, unit, role, description, compute, limit, field)


def _unit_of(coordinate: str, rate: bool) -> str:
    # Mode shapes are dimensionless (|W_i(L)| = 2), so modal coordinates are in metres.
    base = {"phi": "rad", "theta1": "rad", "theta2": "rad"}.get(coordinate, "m")
    return f"{base}/s" if rate else base


def _per_side(name: str, unit: str, description: str, field: str | None, limit: float) -> list[Output]:
    """The two sides' columns of one sensor (`{j}` is the side); `field` of `Simulation`, or a rate."""
    return [
        _of_field(name.format(j=j + 1), unit, "output", description.format(j=j + 1), field, j, limit) if field
        else Output(name.format(j=j + 1), unit, "output", description.format(j=j + 1),
                    _coordinate(name.format(j=j + 1)), limit)
        for j in range(2)
    ]


def _fixed_rows() -> list[Output]:
    rows = [Output("t", "s", "time", "sample time", lambda sim: sim.t)]
    rows += [
        Output("X", "m", "output", "base midpoint, forward (ground frame)", _coordinate("X"), 1e5),
        Output("Y", "m", "output", "base midpoint, left (ground frame)", _coordinate("Y"), 1e5),
        Output("phi", "rad", "output", "heading, positive to the left", _coordinate("phi"), 1e5),
        Output("theta1", "rad", "output", "tilt of base 1 (right), positive forward", _coordinate("theta1"), 100.0),
        Output("theta2", "rad", "output", "tilt of base 2 (left), positive forward", _coordinate("theta2"), 100.0),
        _of_field("w1_tip", "m", "output", "tip deflection of beam 1", "tip_deflection", 0, 10.0),
        _of_field("w2_tip", "m", "output", "tip deflection of beam 2", "tip_deflection", 1, 10.0),
        _of_field("Fs", "N", "output", "lateral (no-slip) force on the wheels, positive to the left",
                  "lateral_force", limit=1e6),
        _of_field("V1", "V", "input", "piezo voltage of beam 1", "piezo_voltage", 0, 1e5),
        _of_field("V2", "V", "input", "piezo voltage of beam 2", "piezo_voltage", 1, 1e5),
        _of_field("Va1", "V", "input", "armature voltage of motor 1", "motor_voltage", 0, 1e4),
        _of_field("Va2", "V", "input", "armature voltage of motor 2", "motor_voltage", 1, 1e4),
        _of_field("i1", "A", "output", "armature current of motor 1", "motor_current", 0, 1e4),
        _of_field("i2", "A", "output", "armature current of motor 2", "motor_current", 1, 1e4),
        # The rig's sensors (docs/model.md, Sensors): gyros, encoders, strain gauges, tip accelerometers.
        Output("phi_dot", "rad/s", "output", "yaw rate gyro, positive to the left", _coordinate("phi_dot"), 100.0),
    ]
    rows += _per_side("theta{j}_dot", "rad/s", "tilt rate gyro of base {j}, positive forward", None, 100.0)
    rows += _per_side("enc{j}", "rad", "encoder of wheel {j}: angle relative to base {j} since t = 0, positive rolling "
                      "forward", "encoder", 1e5)
    rows += _per_side("strain{j}", "-", "surface strain of beam {j} at x_gauge, rear face, tension positive", "strain", 0.1)
    rows += _per_side("acc{j}_tip", "m/s^2", "tip accelerometer of beam {j}: specific force along the bending direction",
                      "tip_specific_force", 1e4)
    rows += [
        _of_field("tau1", "N m", "derived", "motor torque on wheel 1", "motor_torque", 0),
        _of_field("tau2", "N m", "derived", "motor torque on wheel 2", "motor_torque", 1),
        _of_field("energy", "J", "derived", "total energy T + U (U up to a constant)", "energy"),
    ]
    return rows


def output_table(n: int) -> dict[str, Output]:
    """Every column of a run with `n` modes per beam, in the CSV's order.

    The contract's first columns (`t, X, Y, phi, theta1, theta2, w1_tip, w2_tip, Fs`),
    then inputs, currents, the sensors (gyro rates, encoders, strains, tip
    accelerometers), torques and energy, then the modal coordinates (`q1_1`:
    beam 1, mode 1, in metres: the mode shapes are dimensionless with
    `|W_i(L)| = 2`, so `q1_1 = 1e-3` alone bends tip 1 by 2 mm; docs/model.md) and
    the other rates (`_dot`; the gyro rates come with the sensors).
    """
    rows = _fixed_rows()
    measured = {row.name for row in rows}
    names = coordinate_names(n)
    rows += [Output(c, "m", "derived", f"modal coordinate {c}", _coordinate(c)) for c in names[5:]]
    rows += [
        Output(f"{c}_dot", _unit_of(c, True), "derived", f"rate of {c}", _coordinate(f"{c}_dot"))
        for c in names
        if f"{c}_dot" not in measured
    ]
    return {row.name: row for row in rows}


_FIXED = {row.name: row for row in _fixed_rows()}
#: Columns a rig measures, in table order (n-independent).
MEASURED_OUTPUTS: tuple[str, ...] = tuple(k for k, v in _FIXED.items() if v.role == "output")
#: The physical range of each fixed column (`Output.limit`).
LIMITS: dict[str, float] = {k: v.limit for k, v in _FIXED.items()}
#: Voltage inputs, in the order `(V1, V2, Va1, Va2)` of `linearize`'s `u`.
INPUT_CHANNELS: tuple[str, ...] = tuple(k for k, v in _FIXED.items() if v.role == "input")


def unit(name: str, n: int = 8) -> str:
    """The SI unit of a column (`-` for dimensionless); KeyError names the valid columns."""
    table = output_table(n)
    if name not in table:
        raise KeyError(f"unknown column {name!r}; expected one of {', '.join(table)}")
    return table[name].unit


def fields_for(names: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """The optional `Simulation` fields the named columns read (`simulate(..., fields=...)`).

    Only the fixed columns read optional fields; a modal coordinate or rate reads `q` or
    `q_dot`, which every run has, and a name of no column is refused by `output_columns`."""
    return tuple(dict.fromkeys(_FIXED[name].field for name in names if name in _FIXED and _FIXED[name].field))


def output_columns(sim, names: tuple[str, ...] | list[str]) -> Float[Array, "K m"]:
    """The named columns of a `Simulation`, stacked in the order of `names`."""
    n = (sim.q.shape[-1] - 5) // 2
    table = output_table(n)
    unknown = [name for name in names if name not in table]
    if unknown:
        raise KeyError(f"unknown output(s) {', '.join(unknown)}; expected among {', '.join(table)}")
    missing = [name for name in names if table[name].field and getattr(sim, table[name].field) is None]
    if missing:
        raise ValueError(f"output(s) {', '.join(missing)} need the Simulation field(s) "
                         f"{', '.join(dict.fromkeys(table[m].field for m in missing))}, which this run did not "
                         "compute: simulate(..., fields=fields_for(names)) computes them")
    return jnp.stack([table[name].compute(sim) for name in names], axis=-1)


def output_bytes(n: int, n_samples: int) -> int:
    """Memory [bytes] the outputs of one run of `n_samples` take on their way to a file.

    Every column of `output_table(n)` in float64, three times over: the device
    arrays, their host copy and the stacked table the CSV writer formats from.
    The solve itself and the output evaluation (in chunks of samples) add a bounded amount.
    """
    return 3 * 8 * len(output_table(n)) * int(n_samples)
