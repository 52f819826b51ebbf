"""The measurement model: what a sensor chain does between the simulated output and the log.

For each output column,

    y_log(t) = gain * y(t - delay) + offset + drift * (t - t0)

with `y` the simulated output and `t0` the log's first sample time. `gain` is a
gauge-factor or calibration error (> 0), `offset` a mounting or bridge offset (in
the column's logged unit, added after the gain: a gauge factor scales the strain, not
the bridge's imbalance), `delay` a sensor or DAQ latency [s] (>= 0, any fraction of a
sample interval), `drift` an offset that grows linearly in time (a gyro's bias
drift, in the column's unit per second). The defaults (gain 1, offset 0, delay 0,
drift 0) are an ideal sensor. Each term is fixed (a calibration the user knows:
`Experiment.measurement`, the sidecar's `channels.COL.offset`...) or free, named in
`--free` as `offset.COL`, `gain.COL`, `delay.COL`, `drift.COL`: shared by every log
that has the column (one sensor chain), or `offset.COL[k]` for log `k` alone (an
offset that changes from run to run).

The delayed output between samples is the cubic Hermite interpolant of the sampled
simulation with Catmull-Rom slopes (central differences, one-sided at the ends):
it passes through every sample, so a delay of exactly `k` sample intervals gives
the output shifted by `k` samples, and it is continuously differentiable in the
query time, so the residual is differentiable in the delay (the forward-mode
Jacobian of the fit sees `-gain * y'(t - delay)`). Its error is fourth order in
the sample interval: at 25 samples per period of the fastest mode, about 1e-5 of
the amplitude, far below a sensor's noise. Before the first sample the output is
held at its first value (the rig at its initial state).

Each term's constraint is declared once, in `TERMS`, with the same constraint types as
`Params`' fields (`twfbip_jax.physics.constraints`), so the fit's unconstrained transform
(`sysid.problem.free`) and the validation of fixed values come from one place.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Mapping, Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from twfbip_jax.physics.constraints import AbstractConstraint, NonNegative, Positive, Real
from twfbip_jax.structure.outputs import MEASURED_OUTPUTS, output_table


class MeasurementError(ValueError):
    """A measurement term's name or value is not acceptable."""


@dataclass(frozen=True)
class Term:
    """One kind of measurement term: its constraint, the ideal sensor's value and its unit
    (`{unit}` is the column's unit)."""

    constraint: AbstractConstraint
    default: float
    unit: str
    description: str


TERMS: dict[str, Term] = {
    "offset": Term(Real(), 0.0, "{unit}", "constant added to the logged column"),
    "gain": Term(Positive(), 1.0, "-", "factor on the simulated output (calibration or gauge-factor error)"),
    "delay": Term(NonNegative(), 0.0, "s", "latency: the log at t shows the output at t - delay"),
    "drift": Term(Real(), 0.0, "{unit}/s", "offset growing linearly in time from the first sample"),
}

_NAME = re.compile(r"^(offset|gain|delay|drift)\.([A-Za-z_][A-Za-z0-9_]*)$")


def is_measurement_name(name: str) -> bool:
    """Whether `name` (without an index) has the form `TERM.COLUMN` of a measurement term."""
    return name.split(".", 1)[0] in TERMS and "." in name


def split_name(name: str) -> tuple[str, str]:
    """`"delay.w1_tip"` -> `("delay", "w1_tip")`; `MeasurementError` if not a measurement term."""
    m = _NAME.match(name.strip())
    if not m:
        raise MeasurementError(
            f"cannot read measurement term {name!r}; expected TERM.COLUMN with TERM one of {', '.join(TERMS)}, "
            "e.g. offset.w1_tip"
        )
    term, column = m.group(1), m.group(2)
    if column not in MEASURED_OUTPUTS:
        raise MeasurementError(
            f"measurement term {name!r}: {column!r} is not an output column; expected one of {', '.join(MEASURED_OUTPUTS)}"
        )
    return term, column


def unit(name: str) -> str:
    """The unit of a measurement term, e.g. `"m/s"` for `drift.w1_tip`."""
    term, column = split_name(name)
    return TERMS[term].unit.format(unit=output_table(1)[column].unit)


def check_fixed(values: Mapping[str, float], outputs: Sequence[str], where: str) -> dict[str, float]:
    """Validate fixed terms `{"gain.strain1": 1.02}` of a log with `outputs`; `where` names
    the source (file, option) in the one-line error."""
    out = {}
    for name, value in values.items():
        try:
            term, column = split_name(name)
        except MeasurementError as e:
            raise MeasurementError(f"{where}: {e}") from None
        if column not in outputs:
            raise MeasurementError(
                f"{where}: measurement term {name!r}: {column!r} is not a fitted output of this log "
                f"({', '.join(outputs)})"
            )
        c = TERMS[term].constraint
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) \
                or not c.check(np.asarray(float(value))):
            raise MeasurementError(f"{where}: measurement term {name!r} must be {c.description} "
                                   f"(a finite number in {unit(name)}), got {value!r}")
        out[name] = float(value)
    return out


def catmull_rom_slopes(t: Float[Array, " K"], y: Float[Array, "K m"]) -> Float[Array, "K m"]:
    """dy/dt at the samples: central differences over the two neighbours, one-sided at the ends."""
    dt = (t[2:] - t[:-2])[:, None]
    inner = (y[2:] - y[:-2]) / dt
    first = (y[1:2] - y[:1]) / (t[1] - t[0])
    last = (y[-1:] - y[-2:-1]) / (t[-1] - t[-2])
    return jnp.concatenate([first, inner, last], axis=0)


def delayed(t: Float[Array, " K"], y: Float[Array, "K m"], delay: Float[Array, " m"]) -> Float[Array, "K m"]:
    """`y(t - delay)` for each column, from its samples at `t`: the cubic Hermite interpolant
    with Catmull-Rom slopes, held at the first sample before `t[0]`. Exact at the samples;
    differentiable in `delay`."""
    m = y.shape[1]
    slopes = catmull_rom_slopes(t, y)
    query = jnp.clip(t[:, None] - delay[None, :], t[0], t[-1])  # (K, m)
    # The interval of each query time; the index is piecewise constant in the delay, the
    # position inside it carries the derivative.
    i = jnp.clip(jnp.searchsorted(t, query, side="right") - 1, 0, t.shape[0] - 2)
    h = t[i + 1] - t[i]
    s = (query - t[i]) / h
    cols = jnp.arange(m)[None, :]
    y0, y1 = y[i, cols], y[i + 1, cols]
    m0, m1 = slopes[i, cols] * h, slopes[i + 1, cols] * h
    s2, s3 = s * s, s * s * s
    return (2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * y1 + (s3 - s2) * m1


class Measurement(eqx.Module):
    """The terms of every output column of one log, one entry per column (runtime arrays)."""

    offset: Float[Array, " m"]
    gain: Float[Array, " m"]
    delay: Float[Array, " m"]
    drift: Float[Array, " m"]

    @classmethod
    def build(cls, outputs: Sequence[str], fixed: Mapping[str, float] | None = None) -> "Measurement":
        """Ideal sensors on `outputs`, with the `fixed` terms (`{"offset.w1_tip": 1e-5}`) set."""
        fixed = dict(fixed or {})
        arrays = {k: np.full(len(outputs), term.default) for k, term in TERMS.items()}
        for name, value in fixed.items():
            term, column = split_name(name)
            arrays[term][list(outputs).index(column)] = value
        return cls(**{k: jnp.asarray(v) for k, v in arrays.items()})

    def set(self, term: str, j: int, value) -> "Measurement":
        """These terms with `term` of column `j` set to `value` (traceable)."""
        return eqx.tree_at(lambda s: getattr(s, term), self, getattr(self, term).at[j].set(value))

    def __call__(self, t: Float[Array, " K"], y: Float[Array, "K m"]) -> Float[Array, "K m"]:
        """The logged output of the simulated `y` at sample times `t`."""
        # Without a delay the interpolation is the identity; the fit's delays are traced,
        # so the interpolant is always applied (it returns the samples at delay 0).
        shifted = delayed(t, y, self.delay)
        return self.gain * shifted + self.offset + self.drift * (t - t[0])[:, None]

    def inverse(self, t: Float[Array, " K"], y_log: Float[Array, "K m"]) -> Float[Array, "K m"]:
        """The sensor's input without gain, offset and drift (the delay stays): for plots in
        the simulated output's terms."""
        return (y_log - self.offset - self.drift * (t - t[0])[:, None]) / self.gain
