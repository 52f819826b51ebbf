"""Motor voltage policies `V_a = policy(t, q, q_dot, params)`, as pytrees.

A policy sees the full coordinates and rates (whatever the rig) and returns the
armature voltages `(V_a1, V_a2)` in volts. A policy may also drive the piezo
patches (active beam damping): `voltages` returns `(V_piezo, V_a)`, the piezo
part added to the scenario's piezo signal; by default it is zero. Policies are
continuous-time functions of the state, so that a sampled (digital) wrapper can
hold one and call it at its own rate.

A sampled policy (`control.digital.DigitalController`) holds a value between its
ticks: `sample` takes a new one at a tick, `holding` is the policy that applies it,
`bind` places the ticks on a run's samples and `jump_times` tells the solver where
they are. The integrator carries the held value as part of the state. The defaults
here are those of a continuous policy, which holds nothing (`None`).
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float, PyTree

from twfbip_jax.physics.params import Params
from twfbip_jax.inputs.signals import AbstractSignal, Sampled


class AbstractPolicy(eqx.Module):
    #: Whether the voltages depend on the state (a feedback law); open-loop policies
    #: depend on time alone, so that a linear rig driven by them stays linear.
    feedback: ClassVar[bool] = False
    #: Whether the policy holds a value between ticks that the integrator carries (`sample`).
    holds_samples: ClassVar[bool] = False

    @property
    def drives_patches(self) -> bool:
        """Whether the policy adds piezo voltages (`voltages`' first part) besides the motors'."""
        return False

    @abc.abstractmethod
    def __call__(self, t, q, q_dot, params: Params) -> Float[Array, "2"]:
        ...

    def voltages(self, t, q, q_dot, params: Params) -> tuple[Float[Array, "2"], Float[Array, "2"]]:
        """`(V_piezo, V_a)`: the piezo voltages this policy adds (none by default) and the motor voltages."""
        V_a = self(t, q, q_dot, params)
        return jnp.zeros_like(V_a), V_a

    def jump_times(self) -> Float[Array, " J"] | None:
        """Times [s] where the voltages jump in time (a feedback law has none of its own)."""
        return None

    def bind(self, ts, t1=None) -> "AbstractPolicy":
        """This policy for a run from t = 0 to `t1` (default the last of `ts`) sampled at `ts`:
        a sampled policy places its ticks there."""
        return self

    def sample(self, t, held: PyTree, q, q_dot, params: Params) -> PyTree:
        """The value held from `t` on, given the one held before (None at the start of a run):
        a sampled policy takes a new sample when `t` is past its next tick."""
        return None

    def holding(self, held: PyTree) -> "AbstractPolicy":
        """The policy that applies the value `held` (from `sample`) between ticks."""
        return self


class NoMotor(AbstractPolicy):
    """Motors unpowered (`V_a = 0`); the back-EMF still brakes the wheels."""

    def __call__(self, t, q, q_dot, params):
        return jnp.zeros(2) * t


class PaperLaw(AbstractPolicy):
    """The paper's eq 46: `V_aj = k_theta max(theta_j, 0)` with `k_theta` from `params`."""

    feedback: ClassVar[bool] = True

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


# The input channels a linear feedback may drive, in the order of `linearize`'s `B`.
INPUTS = ("V1", "V2", "Va1", "Va2")
MOTOR_INPUTS = ("Va1", "Va2")


def saturate(u, limits, smooth: bool):
    """`u` clipped to `[-limits, limits]`: hard (`clip`), or smooth (`limit tanh(u / limit)`, C-infinity for gradients)."""
    if smooth:
        finite = jnp.isfinite(limits)
        safe = jnp.where(finite, limits, 1.0)
        return jnp.where(finite, safe * jnp.tanh(u / safe), u)
    return jnp.clip(u, -limits, limits)


class LinearFeedback(AbstractPolicy):
    """`u = sat(offset - gain @ (y - reference))` on the full state `y = (q, q_dot)`.

    `inputs` names the rows of `u` (a subset of `INPUTS`, in that order): the motor
    voltages `("Va1", "Va2")` (default), or the piezo and motor voltages together
    `("V1", "V2", "Va1", "Va2")`. `gain` `(m, 2N)` [V per SI unit of each state],
    `reference` `(2N,)`, `offset` `(m,)`, `limits` `(m,)` [V] (inf: none), `smooth`:
    a `tanh` saturation instead of a hard clip (differentiable everywhere).
    """

    gain: Float[Array, "m M"]
    reference: Float[Array, " M"]
    offset: Float[Array, " m"]
    limits: Float[Array, " m"]
    inputs: tuple[str, ...] = eqx.field(static=True)
    smooth: bool = eqx.field(static=True)
    feedback: ClassVar[bool] = True

    def __init__(self, gain, reference=None, offset=None, *, inputs=MOTOR_INPUTS, limits=None, smooth=False):
        self.gain = jnp.asarray(gain, dtype=float)
        m, M = self.gain.shape[-2:]
        inputs = tuple(inputs)
        if inputs not in (MOTOR_INPUTS, INPUTS):
            raise ValueError(f"inputs must be {MOTOR_INPUTS} or {INPUTS}, got {inputs}")
        if len(inputs) != m:
            raise ValueError(f"gain has {m} rows but {len(inputs)} inputs {inputs}")
        self.inputs = inputs
        self.reference = jnp.zeros(M) if reference is None else jnp.asarray(reference, dtype=float)
        self.offset = jnp.zeros(m) if offset is None else jnp.asarray(offset, dtype=float)
        self.limits = jnp.full(m, jnp.inf) if limits is None else jnp.broadcast_to(jnp.asarray(limits, dtype=float), (m,))
        self.smooth = bool(smooth)

    @property
    def drives_patches(self) -> bool:
        return len(self.inputs) == 4

    def control(self, y, reference):
        """All `m` inputs for the state `y` and a reference state (saturated)."""
        return saturate(self.offset - self.gain @ (y - reference), self.limits, self.smooth)

    def voltages(self, t, q, q_dot, params):
        u = self.control(jnp.concatenate([q, q_dot]), self.reference)
        return (u[:2], u[2:]) if len(self.inputs) == 4 else (jnp.zeros(2), u)

    def __call__(self, t, q, q_dot, params):
        return self.voltages(t, q, q_dot, params)[1]
