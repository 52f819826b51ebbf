"""Parameter constraints, declared once on each field of `Params`.

A constraint does two jobs from one declaration: it validates a concrete value
(`check`) and it maps the value to and from an unconstrained space for
gradient-based fitting (`to_unconstrained` / `from_unconstrained`). Fields carry
their constraint in `equinox.field(metadata=...)`, as dynax does with
`non_negative_field`, so that validation and the fit's transforms cannot drift apart.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import equinox as eqx
import jax.numpy as jnp
import numpy as np


class AbstractConstraint(abc.ABC):
    """The set of admissible values of a parameter."""

    description: str

    @abc.abstractmethod
    def admits(self, value):
        """Elementwise: which elements of `value` are admissible (numpy or traced jax arrays)."""

    def check(self, value: np.ndarray) -> bool:
        """True when every element of a concrete `value` is admissible."""
        return bool(np.all(self.admits(np.asarray(value))))

    @abc.abstractmethod
    def to_unconstrained(self, value):
        """Map an admissible value to R (elementwise)."""

    @abc.abstractmethod
    def from_unconstrained(self, z):
        """Inverse of `to_unconstrained`: any real maps to an admissible value."""


@dataclass(frozen=True)
class Real(AbstractConstraint):
    description: str = "a finite real number"

    def admits(self, value):
        return value == value  # finite values are checked separately; NaN is not admitted

    def to_unconstrained(self, value):
        return value

    def from_unconstrained(self, z):
        return z


@dataclass(frozen=True)
class Positive(AbstractConstraint):
    """Strictly positive; fitted in log space."""

    description: str = "> 0"

    def admits(self, value):
        return value > 0

    def to_unconstrained(self, value):
        return jnp.log(value)

    def from_unconstrained(self, z):
        return jnp.exp(z)


@dataclass(frozen=True)
class NonNegative(AbstractConstraint):
    """Zero allowed (e.g. no damping, no gravity); fitted in log space, so a fit
    must start from a strictly positive value."""

    description: str = ">= 0"

    def admits(self, value):
        return value >= 0

    def to_unconstrained(self, value):
        return jnp.log(value)

    def from_unconstrained(self, z):
        return jnp.exp(z)


@dataclass(frozen=True)
class Bounded(AbstractConstraint):
    """In `[lower, upper)`; fitted through a logistic transform."""

    lower: float = 0.0
    upper: float = 1.0
    description: str = ""

    def __post_init__(self):
        if not self.description:
            object.__setattr__(self, "description", f"in [{self.lower}, {self.upper})")

    def admits(self, value):
        return (value >= self.lower) & (value < self.upper)

    def to_unconstrained(self, value):
        u = (value - self.lower) / (self.upper - self.lower)
        return jnp.log(u) - jnp.log1p(-u)

    def from_unconstrained(self, z):
        return self.lower + (self.upper - self.lower) * (1.0 / (1.0 + jnp.exp(-z)))


def constrained_field(constraint: AbstractConstraint, unit: str, **kwargs):
    """An `equinox.field` carrying its constraint and unit as metadata."""
    return eqx.field(metadata={"constraint": constraint, "unit": unit}, **kwargs)


def positive_field(unit: str, **kwargs):
    return constrained_field(Positive(), unit, **kwargs)


def non_negative_field(unit: str, **kwargs):
    return constrained_field(NonNegative(), unit, **kwargs)


def bounded_field(lower: float, upper: float, unit: str, **kwargs):
    return constrained_field(Bounded(lower, upper), unit, **kwargs)


def real_field(unit: str, **kwargs):
    return constrained_field(Real(), unit, **kwargs)
