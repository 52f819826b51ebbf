"""The abstract base of a modal basis."""

from __future__ import annotations

import abc

import equinox as eqx
from jaxtyping import Array, Float

from twfbip_jax.physics.params import Params


class AbstractBasis(eqx.Module):
    """Clamped-free shape functions `W_i(x)`, `i = 1..n`, of a beam of length `L`.

    `shapes` returns `W_i`, `W_i'` and `W_i''` at one point `x`; callers `vmap` it over
    quadrature nodes. Normalisation is free (outputs are physical), but must be
    a smooth function of the parameters so that gradients pass through.
    """

    @abc.abstractmethod
    def shapes(
        self, params: Params, n: int, x: Float[Array, ""]
    ) -> tuple[Float[Array, " n"], Float[Array, " n"], Float[Array, " n"]]:
        """`(W, W', W'')` of modes 1..n at `x` in [0, L]."""
