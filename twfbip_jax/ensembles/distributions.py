"""Parameter draws for Monte Carlo: distributions per parameter element, or from a fit.

A `Vary` says which elements of a `Params` field move (the whole array, or one
element `zeta[0,1]`) and by which distribution (`Normal`, `LogNormal`, `Uniform`).
`draw_params` makes `n` draws on the host with one numpy generator seeded once,
in a fixed order, so the draws are the same whatever the number of devices or
processes that later run them. `FitDraws` draws from a fit's estimates and
covariance on the fit's own scale (log for positive parameters, logit for bounded
ones: the scale the fit's Gauss-Newton covariance is closest to normal on).
"""

from __future__ import annotations

import abc
import re
from dataclasses import dataclass
from typing import Sequence

import jax.numpy as jnp
import numpy as np

from twfbip_jax.physics.constraints import Bounded, NonNegative, Positive
from twfbip_jax.physics.params import ParameterError, Params


class AbstractDistribution(abc.ABC):
    """A scalar distribution; `sample` draws an array of independent values."""

    @abc.abstractmethod
    def sample(self, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        ...


@dataclass(frozen=True)
class Normal(AbstractDistribution):
    """`normal(mean, sd)`."""

    mean: float
    sd: float

    def __post_init__(self):
        if not (np.isfinite(self.mean) and np.isfinite(self.sd) and self.sd >= 0):
            raise ValueError(f"normal(mean, sd) needs a finite mean and sd >= 0, got normal({self.mean}, {self.sd})")

    def sample(self, rng, shape):
        return self.mean + self.sd * rng.standard_normal(shape)


@dataclass(frozen=True)
class LogNormal(AbstractDistribution):
    """`lognormal(median, factor)`: `log` of the value is normal with mean `log(median)` and
    sd `log(factor)`, so about 68 % of draws lie within `[median / factor, median * factor]`."""

    median: float
    factor: float

    def __post_init__(self):
        if not (self.median > 0 and self.factor >= 1 and np.isfinite(self.median) and np.isfinite(self.factor)):
            raise ValueError(
                f"lognormal(median, factor) needs median > 0 and factor >= 1, got lognormal({self.median}, {self.factor})"
            )

    def sample(self, rng, shape):
        return self.median * np.exp(np.log(self.factor) * rng.standard_normal(shape))


@dataclass(frozen=True)
class Uniform(AbstractDistribution):
    """`uniform(lo, hi)`."""

    lo: float
    hi: float

    def __post_init__(self):
        if not (np.isfinite(self.lo) and np.isfinite(self.hi) and self.lo < self.hi):
            raise ValueError(f"uniform(lo, hi) needs finite lo < hi, got uniform({self.lo}, {self.hi})")

    def sample(self, rng, shape):
        return rng.uniform(self.lo, self.hi, shape)


DISTRIBUTIONS = {"normal": Normal, "lognormal": LogNormal, "uniform": Uniform}
_SPEC = re.compile(r"^\s*([A-Za-z_]\w*)(?:\[(\d+(?:\s*,\s*\d+)*)\])?\s*~\s*(\w+)\s*\(([^()]*)\)\s*$")


@dataclass(frozen=True)
class Vary:
    """Which elements of `name` move and how: `index` None for the whole array."""

    name: str
    index: tuple[int, ...] | None
    distribution: AbstractDistribution

    @property
    def label(self) -> str:
        return self.name if self.index is None else f"{self.name}[{','.join(map(str, self.index))}]"

    @classmethod
    def parse(cls, text: str) -> "Vary":
        """`'NAME~DIST(a,b)'` or `'NAME[i,j]~DIST(a,b)'` (`DIST` in `DISTRIBUTIONS`)."""
        m = _SPEC.match(text)
        if not m:
            raise ValueError(f"cannot read {text!r}; expected NAME~DIST(a,b) or NAME[i,j]~DIST(a,b), "
                             f"DIST one of {', '.join(DISTRIBUTIONS)}")
        name, index, kind, args = m.groups()
        if kind not in DISTRIBUTIONS:
            raise ValueError(f"{text!r}: unknown distribution {kind!r}; expected one of {', '.join(DISTRIBUTIONS)}")
        try:
            values = [float(a) for a in args.split(",")]
        except ValueError:
            raise ValueError(f"{text!r}: the distribution's arguments must be numbers") from None
        if len(values) != 2:
            raise ValueError(f"{text!r}: {kind} takes two numbers, got {len(values)}")
        idx = None if index is None else tuple(int(i) for i in index.split(","))
        return cls(name, idx, DISTRIBUTIONS[kind](*values))


def _tiled(base: Params, n: int) -> dict[str, np.ndarray]:
    """`base`'s fields as `(n, ...)` arrays; a `base` already stacked `n` times is copied."""
    out = {}
    for name in Params.names():
        value = np.asarray(getattr(base, name), dtype=float)
        shape = np.shape(getattr(Params.paper(base.n_modes), name))
        out[name] = value.copy() if value.shape == (n,) + shape else np.broadcast_to(value, (n,) + shape).copy()
    return out


def draw_params(base: Params, varies: Sequence[Vary], n: int, seed: int = 0) -> tuple[Params, dict[str, np.ndarray]]:
    """`n` draws of `base` with the `varies` applied, stacked on a leading axis.

    `base` is one parameter set, or `n` stacked ones (e.g. draws from a fit) that
    the `varies` then overwrite. Returns the stacked `Params` (validated: a draw
    that leaves a parameter's constraint is an error naming it) and the drawn
    values per label `(n,)` (a whole-array spec gives one label per element).
    """
    if n < 1:
        raise ValueError(f"number of draws must be >= 1, got {n}")
    rng = np.random.default_rng(seed)
    fields = _tiled(base, n)
    drawn: dict[str, np.ndarray] = {}
    for v in varies:
        if v.name not in fields:
            raise ParameterError(f"unknown parameter {v.name!r}; valid names: {', '.join(Params.names())}")
        shape = fields[v.name].shape[1:]
        indices = list(np.ndindex(*shape)) if v.index is None else [v.index]
        for idx in indices:
            if len(idx) != len(shape) or any(not 0 <= i < s for i, s in zip(idx, shape)):
                raise ParameterError(f"{v.label}: index {idx} out of range for {v.name!r} of shape {shape}")
            values = v.distribution.sample(rng, (n,))
            fields[v.name][(slice(None),) + idx] = values
            label = v.name if not shape else f"{v.name}[{','.join(map(str, idx))}]"
            drawn[label] = values
    try:
        stacked = Params(**{k: jnp.asarray(a) for k, a in fields.items()})
    except ParameterError as e:
        raise ParameterError(f"a draw leaves the admissible range: {e} (narrow the distribution)") from None
    return stacked, drawn


def _scale(constraint):
    """`(to, back)`: the fit's scale for a parameter with this constraint."""
    if isinstance(constraint, (Positive, NonNegative)):
        return np.log, np.exp
    if isinstance(constraint, Bounded):
        lo, hi = constraint.lower, constraint.upper
        return (lambda v: np.log((v - lo) / (hi - v))), (lambda z: lo + (hi - lo) / (1 + np.exp(-z)))
    return (lambda v: v), (lambda z: z)


_LABEL = re.compile(r"^([A-Za-z_]\w*)(?:\[(\d+(?:,\d+)*)\])?$")


def draw_from_fit(base: Params, labels: Sequence[str], estimates: Sequence[float], stderr: Sequence[float],
                  correlation: Sequence[Sequence[float]], n: int, seed: int = 0) -> tuple[Params, dict[str, np.ndarray]]:
    """`n` draws from a fit (its `free` labels, estimates, standard errors, correlation matrix).

    Each value is mapped to the fit's scale (log, logit or none, from the constraint
    on its `Params` field), where the covariance is `D C D` with `D` the delta-method
    standard errors on that scale; draws are multivariate normal there, mapped back.
    """
    values = np.asarray(estimates, dtype=float)
    se = np.asarray(stderr, dtype=float)
    C = np.asarray(correlation, dtype=float)
    if not (values.shape == se.shape == (len(labels),) and C.shape == (len(labels), len(labels))):
        raise ValueError("the fit's labels, estimates, stderr and correlation do not match in size")
    if not (np.all(np.isfinite(se)) and np.all(np.isfinite(C))):
        raise ValueError("the fit has parameters without a standard error (not identifiable): "
                         "fix them or refit before drawing from it")
    parsed, to_z, from_z, z0, dz = [], [], [], [], []
    for label, v, s in zip(labels, values, se):
        m = _LABEL.match(label)
        if not m or m.group(1) not in Params.names():
            raise ValueError(f"fit label {label!r} is not a parameter element (initial states cannot be drawn)")
        name = m.group(1)
        idx = () if m.group(2) is None else tuple(int(i) for i in m.group(2).split(","))
        to, back = _scale(Params.constraint(name))
        h = 1e-6 * max(abs(v), 1e-12)
        slope = (to(v + h) - to(v - h)) / (2 * h)  # delta method: sd on the fit's scale
        parsed.append((name, idx))
        from_z.append(back)
        z0.append(to(v))
        dz.append(abs(slope) * s)
    dz = np.asarray(dz)
    cov = dz[:, None] * C * dz[None, :]
    rng = np.random.default_rng(seed)
    z = rng.multivariate_normal(np.asarray(z0), cov, size=n, method="eigh")
    fields = _tiled(base, n)
    drawn = {}
    for k, ((name, idx), back) in enumerate(zip(parsed, from_z)):
        fields[name][(slice(None),) + idx] = back(z[:, k])
        drawn[labels[k]] = fields[name][(slice(None),) + idx]
    return Params(**{k: jnp.asarray(a) for k, a in fields.items()}), drawn
