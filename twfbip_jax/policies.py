"""Motor voltage policies `V_a = policy(t, q, q_dot, params)`, as pytrees.

A policy sees the full coordinates and rates (whatever the rig) and returns the
armature voltages `(V_a1, V_a2)` in volts.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .params import Params
from .signals import AbstractSignal, Sampled


class AbstractPolicy(eqx.Module):
    @abc.abstractmethod
    def __call__(self, t, q, q_dot, params: Params) -> Float[Array, "2"]:
        ...

    def jump_times(self) -> Float[Array, " J"] | None:
        """Times [s] where the voltages jump in time (a feedback law has none of its own)."""
        return None


class NoMotor(AbstractPolicy):
    """Motors unpowered (`V_a = 0`); the back-EMF still brakes the wheels."""

    def __call__(self, t, q, q_dot, params):
        return jnp.zeros(2) * t


class PaperLaw(AbstractPolicy):
    """The paper's eq 46: `V_aj = k_theta max(theta_j, 0)` with `k_theta` from `params`."""

    def __call__(self, t, q, q_dot, params):
        return params.k_theta * jnp.maximum(q[3:5], 0.0)


class GivenVoltages(AbstractPolicy):
    """Prescribed voltages: any signal, e.g. `Sampled` from a log's `Va1, Va2` columns."""

    signal: AbstractSignal

    def __call__(self, t, q, q_dot, params):
        return self.signal(t)

    def jump_times(self):
        return self.signal.jump_times()

    @classmethod
    def sampled(cls, ts, values, kind="foh") -> "GivenVoltages":
        return cls(Sampled(ts, values, kind))


class LinearFeedback(AbstractPolicy):
    """`V_a = offset - gain @ (y - reference)` on the full state `y = (q, q_dot)`.

    `gain` `(2, 2N)` [V per SI unit of each state], `reference` `(2N,)`, `offset` `(2,)`.
    """

    gain: Float[Array, "2 M"]
    reference: Float[Array, " M"]
    offset: Float[Array, "2"]

    def __init__(self, gain, reference=None, offset=None):
        self.gain = jnp.asarray(gain, dtype=float)
        M = self.gain.shape[-1]
        self.reference = jnp.zeros(M) if reference is None else jnp.asarray(reference, dtype=float)
        self.offset = jnp.zeros(2) if offset is None else jnp.asarray(offset, dtype=float)

    def __call__(self, t, q, q_dot, params):
        y = jnp.concatenate([q, q_dot])
        return self.offset - self.gain @ (y - self.reference)
