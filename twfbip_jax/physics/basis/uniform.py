"""Modes of the uniform clamped-free Euler-Bernoulli beam (the paper's basis, docs/model.md).

`W_i(x) = cosh(b x) - cos(b x) - sigma_i (sinh(b x) - sin(b x))`, `b = beta_i`, with
`beta_i L` the roots of `1 + cos z cosh z = 0`. Written naively, `cosh - sigma sinh`
cancels catastrophically at high modes (`cosh(23.6) ~ 1e10` at mode 8), so the
hyperbolic part is evaluated as `((1 - sigma) e^{bx} + (1 + sigma) e^{-bx}) / 2` with
`1 - sigma` computed in closed form, and every exponential scaled by `e^{-bL}`.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from twfbip_jax.physics.params import Params
from twfbip_jax.physics.basis._base import AbstractBasis


@functools.lru_cache(maxsize=None)
def uniform_beta_L(n: int) -> tuple[float, ...]:
    """The first `n` roots of `1 + cos z cosh z = 0` (1.8751, 4.6941, 7.8548, ...).

    Newton on `cos z + 1/cosh z`, which has the same roots and stays O(1) for all z.
    """
    roots = []
    for i in range(1, n + 1):
        z = (i - 0.5) * math.pi
        for _ in range(100):
            f = math.cos(z) + 1.0 / math.cosh(z)
            df = -math.sin(z) - math.tanh(z) / math.cosh(z)
            step = f / df
            z -= step
            if abs(step) < 1e-15 * z:
                break
        roots.append(z)
    return tuple(roots)


def _uniform_mode(z: Float[Array, ""], xi: Float[Array, ""]) -> Float[Array, ""]:
    """W at normalised position `xi = x / L` for root `z = beta L`, evaluated stably."""
    # sigma = (cosh z + cos z) / (sinh z + sin z), so
    # 1 - sigma = (sin z - cos z - e^{-z}) / (sinh z + sin z), of order e^{-z}.
    # A = (1 - sigma) e^{z} is O(1) and exact to rounding.
    em = jnp.exp(-z)
    sinh_plus_sin_scaled = 0.5 * (1 - em * em) + jnp.sin(z) * em  # (sinh z + sin z) e^{-z}
    A = (jnp.sin(z) - jnp.cos(z) - em) / sinh_plus_sin_scaled
    sigma = 1 - A * em
    one_plus_sigma = 2 - A * em
    zx = z * xi
    hyper = 0.5 * (A * jnp.exp(zx - z) + one_plus_sigma * jnp.exp(-zx))
    return hyper - jnp.cos(zx) + sigma * jnp.sin(zx)


class UniformBasis(AbstractBasis):
    """The uniform-beam clamped-free modes (bare-beam properties), as in the paper."""

    def shapes(self, params: Params, n: int, x):
        z = jnp.asarray(uniform_beta_L(n))
        xi = x / params.L

        def w_of_xi(xi_):
            return jax.vmap(lambda zi: _uniform_mode(zi, xi_))(z)

        W, dW_dxi = jax.jvp(w_of_xi, (xi,), (jnp.ones_like(xi),))
        d2W_dxi2 = jax.jvp(lambda s: jax.jvp(w_of_xi, (s,), (jnp.ones_like(s),))[1], (xi,), (jnp.ones_like(xi),))[1]
        return W, dW_dxi / params.L, d2W_dxi2 / params.L**2
