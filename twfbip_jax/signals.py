"""Piezo voltage signals `V(t)`, one voltage per beam, as pytrees.

Every signal maps a time to a `(2,)` array `(V_1, V_2)` in volts. Amplitudes are
arrays, so signals can be batched with `vmap` and differentiated.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float


def _pair(x) -> Float[Array, "2"]:
    x = jnp.asarray(x, dtype=float)
    return jnp.broadcast_to(x, (2,)) if x.ndim == 0 else x


class AbstractSignal(eqx.Module):
    """A voltage pair as a function of time."""

    @abc.abstractmethod
    def __call__(self, t: Float[Array, ""]) -> Float[Array, "2"]:
        ...

    def __add__(self, other: "AbstractSignal") -> "SumSignal":
        return SumSignal((self, other))


class Zero(AbstractSignal):
    """No voltage."""

    def __call__(self, t):
        return jnp.zeros(2) * t


class Step(AbstractSignal):
    """`amplitude * H(t - t0)` (H(0) = 1: a step at t0 = 0 is on from the start)."""

    amplitude: Float[Array, "2"]
    t0: Float[Array, ""]

    def __init__(self, amplitude, t0=0.0):
        self.amplitude = _pair(amplitude)
        self.t0 = jnp.asarray(t0, dtype=float)

    def __call__(self, t):
        return jnp.where(t >= self.t0, self.amplitude, 0.0)


class Ramp(AbstractSignal):
    """`amplitude * clip((t - t0) / duration, 0, 1)`: a ramp from 0 at t0 that holds at `amplitude`."""

    amplitude: Float[Array, "2"]
    t0: Float[Array, ""]
    duration: Float[Array, ""]

    def __init__(self, amplitude, t0=0.0, duration=1.0):
        self.amplitude = _pair(amplitude)
        self.t0, self.duration = (jnp.asarray(v, dtype=float) for v in (t0, duration))

    def __call__(self, t):
        return self.amplitude * jnp.clip((t - self.t0) / self.duration, 0.0, 1.0)


class _AbstractChirp(AbstractSignal):
    """A sweep from `f0` to `f1` [Hz] over `duration` T [s] starting at `t0`; zero outside."""

    amplitude: Float[Array, "2"]
    f0: Float[Array, ""]
    f1: Float[Array, ""]
    duration: Float[Array, ""]
    t0: Float[Array, ""]

    def __init__(self, amplitude, f0, f1, duration, t0=0.0):
        self.amplitude = _pair(amplitude)
        self.f0, self.f1, self.duration, self.t0 = (jnp.asarray(v, dtype=float) for v in (f0, f1, duration, t0))

    @abc.abstractmethod
    def phase(self, tau):
        """Phase [rad] at `tau = t - t0` in [0, T]."""

    def __call__(self, t):
        tau = t - self.t0
        on = (tau >= 0) & (tau <= self.duration)
        return jnp.where(on, self.amplitude * jnp.sin(self.phase(tau)), 0.0)


class LinearChirp(_AbstractChirp):
    """`amplitude sin(2 pi (f0 tau + (f1 - f0) tau^2 / (2 T)))`: frequency rising linearly."""

    def phase(self, tau):
        return 2 * jnp.pi * (self.f0 * tau + (self.f1 - self.f0) * tau**2 / (2 * self.duration))


class Sampled(AbstractSignal):
    """Linear interpolation of logged samples; held at the end values outside the log.

    `ts` `(K,)` strictly increasing [s]; `values` `(K, 2)` [V].
    """

    ts: Float[Array, " K"]
    values: Float[Array, "K 2"]

    def __init__(self, ts, values):
        if isinstance(ts, jax.core.Tracer) or isinstance(values, jax.core.Tracer):
            self.ts, self.values = ts, values  # checked where the concrete arrays came in
            return
        ts_np, v_np = np.asarray(ts, dtype=float), np.asarray(values, dtype=float)
        if ts_np.ndim != 1 or ts_np.size < 2:
            raise ValueError(f"sampled signal: ts must be 1-D with at least 2 samples, got shape {ts_np.shape}")
        if v_np.ndim == 1:
            v_np = np.stack([v_np, v_np], axis=1)
        if v_np.shape != (ts_np.size, 2):
            raise ValueError(f"sampled signal: values must have shape ({ts_np.size}, 2), got {v_np.shape}")
        if not np.all(np.diff(ts_np) > 0):
            raise ValueError("sampled signal: ts must be strictly increasing")
        if not np.all(np.isfinite(v_np)):
            raise ValueError("sampled signal: values must be finite")
        self.ts = jnp.asarray(ts_np)
        self.values = jnp.asarray(v_np)

    def __call__(self, t):
        return jnp.stack([jnp.interp(t, self.ts, self.values[:, j]) for j in range(2)])


class SumSignal(AbstractSignal):
    """The sum of several signals."""

    terms: tuple[AbstractSignal, ...]

    def __call__(self, t):
        return sum((s(t) for s in self.terms), jnp.zeros(2))
