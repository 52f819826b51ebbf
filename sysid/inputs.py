"""A log's input samples as a continuous signal the simulator can evaluate.

The simulator needs `V(t)` between samples. `"pchip"` (default) is the shape-
preserving cubic Hermite interpolant (Fritsch-Carlson slopes): C1, no overshoot at
steps, and smooth enough that the adaptive ODE solver does not stall at every
sample (a piecewise-linear input has a kink at each sample, which roughly doubles
the solver's steps). `"linear"` is the first-order hold of MATLAB's `'foh'`, the
same as the core's `Sampled`. Uniformly sampled logs locate their interval by
arithmetic instead of a search, which keeps each evaluation cheap.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from twfbip_jax.signals import AbstractSignal

INTERPOLATIONS = ("pchip", "linear")


def pchip_slopes(t: Float[np.ndarray, " K"], v: Float[np.ndarray, "K m"]) -> Float[np.ndarray, "K m"]:
    """Fritsch-Carlson slopes: weighted harmonic mean of the secants, zero at extrema."""
    h = np.diff(t)[:, None]
    d = np.diff(v, axis=0) / h
    m = np.zeros_like(v)
    if v.shape[0] > 2:
        w1 = 2 * h[1:] + h[:-1]
        w2 = h[1:] + 2 * h[:-1]
        same_sign = d[:-1] * d[1:] > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            harmonic = (w1 + w2) / (w1 / d[:-1] + w2 / d[1:])
        m[1:-1] = np.where(same_sign, harmonic, 0.0)
    m[0], m[-1] = d[0], d[-1]
    return m


class LogInput(AbstractSignal):
    """Interpolated samples `(t_k, v_k)`, held at the end values outside the log.

    `t` `(K,)` strictly increasing [s], `values` `(K, 2)` [V]; `slopes` are the
    Hermite slopes (zero for linear interpolation).
    """

    t: Float[Array, " K"]
    values: Float[Array, "K 2"]
    slopes: Float[Array, "K 2"]
    kind: str = eqx.field(static=True)
    uniform: bool = eqx.field(static=True)

    @classmethod
    def from_samples(cls, t: Float[np.ndarray, " K"], values: Float[np.ndarray, "K 2"], kind: str = "pchip") -> "LogInput":
        if kind not in INTERPOLATIONS:
            raise ValueError(f"unknown interpolation {kind!r}; expected one of {', '.join(INTERPOLATIONS)}")
        t = np.asarray(t, dtype=float)
        values = np.asarray(values, dtype=float)
        steps = np.diff(t)
        uniform = bool(np.all(np.abs(steps - steps.mean()) <= 1e-9 * steps.mean()))
        slopes = pchip_slopes(t, values) if kind == "pchip" else np.zeros_like(values)
        return cls(t=jnp.asarray(t), values=jnp.asarray(values), slopes=jnp.asarray(slopes), kind=kind, uniform=uniform)

    def __call__(self, t):
        K = self.t.shape[0]
        if self.uniform:
            dt = (self.t[-1] - self.t[0]) / (K - 1)
            k = jnp.clip(jnp.floor((t - self.t[0]) / dt).astype(int), 0, K - 2)
        else:
            k = jnp.clip(jnp.searchsorted(self.t, t, side="right", method="scan_unrolled") - 1, 0, K - 2)
        t0, t1 = self.t[k], self.t[k + 1]
        h = t1 - t0
        s = jnp.clip((t - t0) / h, 0.0, 1.0)
        v0, v1 = self.values[k], self.values[k + 1]
        if self.kind == "linear":
            return v0 + s * (v1 - v0)
        h00 = (1 + 2 * s) * (1 - s) ** 2
        h10 = s * (1 - s) ** 2
        h01 = s**2 * (3 - 2 * s)
        h11 = s**2 * (s - 1)
        return h00 * v0 + h10 * h * self.slopes[k] + h01 * v1 + h11 * h * self.slopes[k + 1]
