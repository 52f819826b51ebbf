"""The free parameters of a fit: which values move, and how they are parametrised.

A free element is one entry of a `Params` field (`zeta[0,1]`, `K_t`, or every
entry of a field named whole), one entry of an experiment's initial state
(`y0.theta1`) or a term of an output's measurement model (`offset.w1_tip`,
`delay.w1_tip[0]`: `sysid.problem.measurement`). The optimiser works on `z`, one real per element:

    u = u0 + scale * z,   value = constraint.from_unconstrained(u)

with the field's own constraint (`Params.constraint(name)`): positive values live
in log space and bounded ones (damping ratios) pass through a logistic, so every
`z` gives an admissible value; `u0` is the initial guess, so `z = 0` starts the fit
there. `scale` is 1 for log and logistic coordinates (steps are relative changes)
and the size of the value for unconstrained ones, so that all coordinates of `z`
move on the same footing. `u0` and `scale` are runtime arrays: a new initial guess
does not recompile.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from twfbip_jax.physics.constraints import AbstractConstraint, Bounded, NonNegative, Positive, Real
from twfbip_jax.structure.coordinates import state_names
from twfbip_jax.physics.params import Params

from twfbip_jax.structure.state import StateError, state_direction

from sysid.problem import measurement
from sysid.problem.experiment import Experiment
from sysid.problem.start_state import logged_start

STATE_PREFIX = "y0."
# Step scale of initial-state elements: rigid coordinates and rates in SI units,
# modal coordinates are ~1e-5 at the lab's voltages.
STATE_SCALE_RIGID = 1e-2
STATE_SCALE_MODAL = 1e-5


class FreeParameterError(ValueError):
    """A free-parameter name, index or initial guess is not acceptable.

    `init`: the initial-guess token the error is about (`"gamma"`), None when it is about
    the free list; the message then starts with "initial guess TOKEN: ".
    """

    def __init__(self, message: str, *, init: str | None = None):
        super().__init__(message if init is None else f"initial guess {init}: {message}")
        self.init, self.detail = init, message


@dataclass(frozen=True)
class FreeElement:
    """One fitted number: `name` is a `Params` field or `y0.<state>`; `index` within the
    field (`()` for scalars); `experiment` the log index for initial-state elements."""

    name: str
    index: tuple[int, ...] = ()
    experiment: int | None = None

    @property
    def is_state(self) -> bool:
        return self.name.startswith(STATE_PREFIX)

    @property
    def state(self) -> str:
        return self.name[len(STATE_PREFIX):]

    @property
    def is_measurement(self) -> bool:
        """A term of an output's measurement model (`offset.w1_tip`); `experiment` None: every log's."""
        return measurement.is_measurement_name(self.name)

    def applies_to(self, k: int) -> bool:
        """Whether this measurement term acts on log `k`."""
        return self.experiment is None or self.experiment == k

    @property
    def label(self) -> str:
        if self.is_state or (self.is_measurement and self.experiment is not None):
            return f"{self.name}[{self.experiment}]"
        if not self.index:
            return self.name
        return f"{self.name}[{','.join(str(i) for i in self.index)}]"

    @property
    def constraint(self) -> AbstractConstraint:
        if self.is_state:
            return Real()
        if self.is_measurement:
            return measurement.TERMS[measurement.split_name(self.name)[0]].constraint
        return Params.constraint(self.name)


def split_names(spec: str | Sequence[str]) -> list[str]:
    """`"zeta[0,1],gamma"` -> `["zeta[0,1]", "gamma"]`: commas inside brackets do not split."""
    if not isinstance(spec, str):
        return [s for item in spec for s in split_names(item)]
    out, depth, cur = [], 0, ""
    for ch in spec:
        if ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        if ch == "," and depth == 0:
            out.append(cur.strip())
            cur = ""
        else:
            cur += ch
    out.append(cur.strip())
    return [s for s in out if s]


_NAME = re.compile(r"^([A-Za-z_][A-Za-z0-9_.]*)\s*(?:\[([^\]]*)\])?$")


def parse_name(token: str, params: Params, n_experiments: int) -> list[FreeElement]:
    """The elements one free-list token names, checked against `params`' shapes."""
    m = _NAME.match(token.strip())
    if not m:
        raise FreeParameterError(f"cannot read free parameter {token!r}; expected NAME or NAME[i] or NAME[i,j]")
    name, index_text = m.group(1), m.group(2)
    if measurement.is_measurement_name(name):
        try:
            measurement.split_name(name)
        except measurement.MeasurementError as e:
            raise FreeParameterError(str(e)) from None
        if index_text is None:
            return [FreeElement(name)]
        try:
            k = int(index_text)
        except ValueError:
            raise FreeParameterError(f"free measurement term {token!r}: index must be a log number 0..{n_experiments - 1}") from None
        if not 0 <= k < n_experiments:
            raise FreeParameterError(f"free measurement term {token!r}: log number {k} out of range 0..{n_experiments - 1}")
        return [FreeElement(name, (), k)]
    if name.startswith(STATE_PREFIX):
        state = name[len(STATE_PREFIX):]
        valid = state_names(params.n_modes)
        if state not in valid:
            raise FreeParameterError(
                f"unknown initial state {token!r}; expected y0.<coordinate> with a coordinate among "
                f"{', '.join(valid[: len(valid) // 2])} (rates add _dot)"
            )
        if index_text is None:
            return [FreeElement(name, (), k) for k in range(n_experiments)]
        try:
            k = int(index_text)
        except ValueError:
            raise FreeParameterError(f"free initial state {token!r}: index must be a log number 0..{n_experiments - 1}") from None
        if not 0 <= k < n_experiments:
            raise FreeParameterError(f"free initial state {token!r}: log number {k} out of range 0..{n_experiments - 1}")
        return [FreeElement(name, (), k)]
    if name not in Params.names():
        raise FreeParameterError(
            f"unknown free parameter {name!r}; expected a parameter name ({', '.join(Params.names())}), "
            "y0.<coordinate> or a measurement term (offset, gain, delay, drift).<output column>"
        )
    shape = np.shape(getattr(params, name))
    if index_text is None:
        return [FreeElement(name, tuple(int(i) for i in idx)) for idx in np.ndindex(*shape)]
    try:
        index = tuple(int(i) for i in index_text.split(","))
    except ValueError:
        raise FreeParameterError(f"free parameter {token!r}: index must be integers, e.g. zeta[0,1]") from None
    if len(index) != len(shape) or any(not 0 <= i < s for i, s in zip(index, shape)):
        ranges = ", ".join(f"0..{s - 1}" for s in shape) if shape else "none (a scalar)"
        raise FreeParameterError(f"free parameter {token!r}: index out of range; {name} has shape {shape}, indices {ranges}")
    return [FreeElement(name, index)]


def parse_free(spec: str | Sequence[str], params: Params, n_experiments: int = 1) -> tuple[FreeElement, ...]:
    """All elements named by a free list, in order, without repeats."""
    tokens = split_names(spec)
    if not tokens:
        raise FreeParameterError("no free parameter given; expected a comma list such as zeta,gamma")
    elements: list[FreeElement] = []
    for token in tokens:
        for e in parse_name(token, params, n_experiments):
            if e in elements:
                raise FreeParameterError(f"free parameter {e.label} is named twice in {','.join(tokens)!r}")
            elements.append(e)
    return tuple(elements)


def as_unconstrained(e: FreeElement, value: float) -> float:
    c = e.constraint
    if not np.isfinite(value) or not c.check(np.asarray(value)):
        raise FreeParameterError(f"initial value of {e.label} must be {c.description}, got {value!r}")
    if isinstance(c, (Positive, NonNegative)) and value <= 0:
        raise FreeParameterError(
            f"initial value of {e.label} is {value:g}: a fit in log space must start from a value > 0 (give an initial guess)"
        )
    if isinstance(c, Bounded) and value <= c.lower:
        raise FreeParameterError(
            f"initial value of {e.label} is {value:g}: the logistic transform needs a start above {c.lower:g} (give an initial guess)"
        )
    return float(np.asarray(c.to_unconstrained(jnp.asarray(value))))


def _scale(e: FreeElement, value: float, size: float = 1.0) -> float:
    """`size`: the typical magnitude of an unconstrained measurement term (its column's spread)."""
    if isinstance(e.constraint, (Positive, NonNegative, Bounded)):
        return 1.0
    if e.is_measurement:
        return size
    if e.is_state:
        modal = e.state.startswith("q")
        return STATE_SCALE_MODAL if modal else STATE_SCALE_RIGID
    return abs(value) if value != 0 else 1.0


class FreeParameters(eqx.Module):
    """The free elements (static) and their parametrisation `u = u0 + scale z` (runtime)."""

    elements: tuple[FreeElement, ...] = eqx.field(static=True)
    u0: Float[Array, " p"]
    scale: Float[Array, " p"]

    @property
    def labels(self) -> list[str]:
        return [e.label for e in self.elements]

    def __len__(self) -> int:
        return len(self.elements)

    def values(self, z: Float[Array, " p"]) -> Float[Array, " p"]:
        """Physical values of the free elements at `z`."""
        u = self.u0 + self.scale * z
        return jnp.stack([e.constraint.from_unconstrained(u[i]) for i, e in enumerate(self.elements)])

    def params(self, base: Params, values: Float[Array, " p"]) -> Params:
        """`base` with the free parameter elements set to `values`."""
        fields: dict[str, Any] = {}
        for i, e in enumerate(self.elements):
            if e.is_state or e.is_measurement:
                continue
            arr = fields.get(e.name, jnp.asarray(getattr(base, e.name)))
            fields[e.name] = arr.at[e.index].set(values[i])
        if not fields:
            return base
        names = tuple(fields)
        return eqx.tree_at(lambda p: tuple(getattr(p, n) for n in names), base, tuple(fields[n] for n in names))

    def state_matrix(self, experiment: Experiment, k: int) -> Float[np.ndarray, "p S"]:
        """Rows: the full-state change per unit of each free element, for log `k`."""
        n = experiment.params.n_modes
        D = np.zeros((len(self.elements), 2 * (2 * n + 5)))
        for i, e in enumerate(self.elements):
            if e.is_state and e.experiment == k:
                D[i] = state_direction(experiment.model.rig, n, e.state)
        return D

    def initial_state(self, experiment: Experiment, k: int, values) -> Float[np.ndarray, " S"]:
        """Log `k`'s full initial state with its free elements at `values` (on the host)."""
        D = self.state_matrix(experiment, k)
        return experiment.initial_state() + D.T @ np.where(np.any(D != 0, axis=1), np.asarray(values), 0.0)


def build_free(
    spec: str | Sequence[str],
    experiments: Sequence[Experiment],
    init: Mapping[str, Any] | None = None,
) -> FreeParameters:
    """Free elements from a free list (`"zeta,gamma"`), starting from the first experiment's values
    (a free initial state that the log measures: from its first samples,
    `start_state.logged_start`), overridden by `init` (initial guesses `{token: value}`)."""
    params = experiments[0].params
    elements = parse_free(spec, params, len(experiments))
    for e in elements:
        if e.is_measurement:
            column = measurement.split_name(e.name)[1]
            logs = [k for k, exp in enumerate(experiments) if e.applies_to(k) and column in exp.log.outputs]
            if not logs:
                where = f"log {e.experiment}" if e.experiment is not None else "any log"
                raise FreeParameterError(f"free measurement term {e.label}: {column!r} is not a fitted output of {where}")
            for k in logs:
                if e.name in experiments[k].measurement:
                    raise FreeParameterError(f"free measurement term {e.label}: log {k} fixes it "
                                             f"({experiments[k].log.path}: {experiments[k].measurement[e.name]:g}); "
                                             "free it or fix it, not both")
        elif e.is_state:
            exp = experiments[e.experiment]
            try:
                state_direction(exp.model.rig, exp.params.n_modes, e.state)
            except StateError as err:
                raise FreeParameterError(f"free initial state {e.label}: {err}") from None
        else:
            for k, exp in enumerate(experiments[1:], start=1):
                if np.shape(getattr(exp.params, e.name)) != np.shape(getattr(params, e.name)):
                    raise FreeParameterError(f"free parameter {e.label}: log {k} has another shape of {e.name!r}")
    start, size = {}, {}
    for e in elements:
        if e.is_measurement:
            start[e], size[e] = _measurement_start(e, experiments)
        elif e.is_state:
            exp = experiments[e.experiment]
            y = exp.initial_state()
            d = state_direction(exp.model.rig, params.n_modes, e.state)
            start[e] = float(y[np.flatnonzero(d)[0]])
            # A free start that the log measures starts from the log (docs/shooting.md's rule
            # for segment starts): from rest, a tilted balancing log's replay departs at once.
            if e.state in exp.log.outputs and e.state not in exp.y0:
                logged = logged_start(exp.times, np.asarray(exp.log.outputs[e.state], float))
                if np.isfinite(logged):
                    start[e] = logged
        else:
            start[e] = float(np.asarray(getattr(params, e.name))[e.index])
    for token, value in (init or {}).items():
        named = parse_name(token, params, len(experiments))
        missing = [e.label for e in named if e not in elements]
        if missing:
            raise FreeParameterError(
                f"{missing[0]} is not free; only free parameters take an initial guess (fix the others' values)",
                init=token,
            )
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise FreeParameterError(f"expected a number or an array of numbers, got {value!r}", init=token) from None
        if arr.ndim == 0:
            arr = np.full(len(named), float(arr))
        elif len(named) > 1 and arr.shape == np.shape(getattr(params, named[0].name)):
            arr = np.array([arr[e.index] for e in named])
        else:
            arr = arr.reshape(-1)
        if arr.size != len(named):
            raise FreeParameterError(
                f"expected a number or an array of shape {np.shape(getattr(params, named[0].name))}, "
                f"got shape {np.shape(value)}", init=token,
            )
        for e, v in zip(named, arr):
            start[e] = float(v)
    u0 = np.array([as_unconstrained(e, start[e]) for e in elements])
    scale = np.array([_scale(e, start[e], size.get(e, 1.0)) for e in elements])
    return FreeParameters(elements=elements, u0=jnp.asarray(u0), scale=jnp.asarray(scale))


def _measurement_start(e: FreeElement, experiments: Sequence[Experiment]) -> tuple[float, float]:
    """The start of a free measurement term and its step scale, from the logs it acts on.

    The ideal sensor's value, except a delay: its log-space coordinate needs a start
    above zero, one sample interval; `sensor_starts` then moves it to the lag the data
    put it before the fit (`--init` gives another start, not searched).
    The step scale of an offset is its column's spread, of a drift the spread per
    duration of the log.
    """
    term, column = measurement.split_name(e.name)
    logs = [exp.log for k, exp in enumerate(experiments) if e.applies_to(k) and column in exp.log.outputs]
    values = np.concatenate([log.outputs[column][np.isfinite(log.outputs[column])] for log in logs])
    spread = float(np.std(values)) or float(np.max(np.abs(values))) or 1.0
    duration = max(float(log.t[-1] - log.t[0]) for log in logs)
    if term == "delay":
        return float(np.median(np.concatenate([np.diff(log.t) for log in logs]))), 1.0
    return measurement.TERMS[term].default, spread / duration if term == "drift" else spread
