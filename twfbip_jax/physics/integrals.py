"""Spatial integrals of the assumed-modes beam, computed once per parameter set.

The vector field never integrates over the beam: everything it needs reduces to
the integrals below, taken by Gauss-Legendre quadrature on `[0, L_p]` and
`[L_p, L]` separately (the integrands jump at the patch end), with the mode
shapes evaluated by `vmap` over the nodes. All are differentiable in the parameters.

`Phi = (x, W_1, ..., W_n)` is the extended shape vector: a beam point sits at
`pivot + sum_k Phi_k(x) R_k(q)` (see `kinematics.py`), so the beam's kinetic
energy needs only `m`, `first = int mu Phi` and `second = int mu Phi Phi^T`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from twfbip_jax.physics.basis import AbstractBasis
from twfbip_jax.physics.params import Params, beam_EI, beam_mu, patch_EI, patch_mu

N_QUAD = 48  # nodes per segment: exact for polynomials of degree 95; mode 8 needs far less


class ModalIntegrals(eqx.Module):
    """Integrals over one beam (both beams are alike), SI units.

    mass: `int mu dx` [kg]; first: `int mu Phi dx`, `(n+1,)`; second:
    `int mu Phi Phi^T dx`, `(n+1, n+1)`; stiffness: `int EI W'' W''^T dx`, `(n, n)`;
    geometric: `int (int_x^L mu ds) W' W'^T dx`, `(n, n)` (self-weight stiffness per
    unit `g cos theta`); slope_at_patch: `W'(L_p)`, `(n,)`; tip: `W(L)`, `(n,)`;
    tip_slope: `W'(L)`, `(n,)`; gauge_curvature: `W''(x_gauge)` on the bare beam, `(n,)`
    (the last two feed the sensors, `sensors.py`).
    """

    mass: Float[Array, ""]
    first: Float[Array, " n1"]
    second: Float[Array, "n1 n1"]
    stiffness: Float[Array, "n n"]
    geometric: Float[Array, "n n"]
    slope_at_patch: Float[Array, " n"]
    tip: Float[Array, " n"]
    tip_slope: Float[Array, " n"]
    gauge_curvature: Float[Array, " n"]

    @property
    def modal_mass(self) -> Float[Array, "n n"]:
        return self.second[1:, 1:]


def _gauss_legendre(a, b, n: int):
    nodes, weights = np.polynomial.legendre.leggauss(n)
    half = (b - a) / 2
    return a + half * (jnp.asarray(nodes) + 1), half * jnp.asarray(weights)


@eqx.filter_jit
def modal_integrals(params: Params, basis: AbstractBasis, n_quad: int = N_QUAD) -> ModalIntegrals:
    """The integrals of `ModalIntegrals` for `params.n_modes` modes of `basis`."""
    n = params.n_modes
    x_in, w_in = _gauss_legendre(0.0, params.L_p, n_quad)
    x_out, w_out = _gauss_legendre(params.L_p, params.L, n_quad)
    x = jnp.concatenate([x_in, x_out])
    w = jnp.concatenate([w_in, w_out])
    on_patch = jnp.concatenate([jnp.ones(n_quad), jnp.zeros(n_quad)])
    mu = beam_mu(params) + patch_mu(params) * on_patch
    EI = beam_EI(params) + patch_EI(params) * on_patch
    # Weight of the beam above x per unit g: int_x^L mu ds.
    mu_above = beam_mu(params) * (params.L - x) + patch_mu(params) * jnp.maximum(params.L_p - x, 0.0)

    # One vmap over the nodes and the three points needed (L_p, L, x_gauge): a basis whose
    # shapes need a root solve (the stepped one) traces it once, not four times.
    points = jnp.concatenate([x, jnp.stack([params.L_p, params.L, params.x_gauge])])
    W_all, dW_all, ddW_all = jax.vmap(lambda xi: basis.shapes(params, n, xi))(points)
    W, dW, ddW = W_all[:-3], dW_all[:-3], ddW_all[:-3]  # (Q, n) each
    dW_Lp, W_L, dW_L, ddW_gauge = dW_all[-3], W_all[-2], dW_all[-2], ddW_all[-1]
    Phi = jnp.concatenate([x[:, None], W], axis=1)  # (Q, n+1)

    wmu = w * mu
    return ModalIntegrals(
        mass=jnp.sum(wmu),
        first=Phi.T @ wmu,
        second=(Phi * wmu[:, None]).T @ Phi,
        stiffness=(ddW * (w * EI)[:, None]).T @ ddW,
        geometric=(dW * (w * mu_above)[:, None]).T @ dW,
        slope_at_patch=dW_Lp,
        tip=W_L,
        tip_slope=dW_L,
        gauge_curvature=ddW_gauge,
    )
