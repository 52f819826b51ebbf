"""Positions and velocities of the robot's bodies, and its energies (docs/model.md).

This is the one place where the physics is written down. The kinetic energy is
kept in the form `T = 1/2 sum tr(V^T W V)`: body velocities `V` linear in `q_dot`
(`velocity_blocks`, forward-mode derivatives of the positions) weighed by constant
inertias `W` (`inertia_blocks`). Everything else (mass matrix, Coriolis and gravity
terms) follows from these and `potential_energy` by automatic differentiation in
`dynamics.py`, either of `L = T - U` as a whole (the reference) or of the blocks.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from twfbip_jax.structure.coordinates import SIDES, modal_slice
from twfbip_jax.physics.integrals import ModalIntegrals
from twfbip_jax.physics.params import Params
from twfbip_jax.eom.scalars import dot, quadratic_form, unpack


def heading_frame(phi):
    """Forward `e_f = (cos phi, sin phi, 0)` and right `e_r = (sin phi, -cos phi, 0)`."""
    c, s = jnp.cos(phi), jnp.sin(phi)
    zero = jnp.zeros_like(phi)
    return jnp.stack([c, s, zero]), jnp.stack([s, -c, zero])


def pivot_position(q, p: Params, j: int, offset: float = 1.0):
    """Base j pivot (offset 1) or wheel j centre (offset 2), without the constant r_w."""
    _, e_r = heading_frame(q[2])
    return jnp.stack([q[0], q[1], 0.0 * q[0]]) + offset * SIDES[j] * p.a * e_r


def tilted_frame(q, j: int) -> tuple[Float[Array, "3"], Float[Array, "3"]]:
    """Beam j's undeformed axis `sin(theta) e_f + cos(theta) e_Z` and its bending
    direction `cos(theta) e_f - sin(theta) e_Z` (where `w_j > 0` points)."""
    e_f, _ = heading_frame(q[2])
    e_z = jnp.array([0.0, 0.0, 1.0])
    theta = q[3 + j]
    along = jnp.sin(theta) * e_f + jnp.cos(theta) * e_z
    across = jnp.cos(theta) * e_f - jnp.sin(theta) * e_z
    return along, across


def beam_frame(q, n: int, j: int) -> Float[Array, "n1 3"]:
    """Rows `R_k(q)` such that beam j's point at x is `pivot_j + sum_k Phi_k(x) R_k`.

    With `Phi = (x, W_1..W_n)`: `R_0 = sin(theta) e_f + cos(theta) e_Z` carries the
    rigid tilt and `R_i = q_i (cos(theta) e_f - sin(theta) e_Z)` the bending (eqs 1-2).
    """
    along, across = tilted_frame(q, j)
    modal = q[modal_slice(j, n)]
    return jnp.concatenate([along[None, :], modal[:, None] * across[None, :]], axis=0)


def tip_position(q, p: Params, I: ModalIntegrals, j: int) -> Float[Array, "3"]:
    """Beam j's tip `r_j(L)` in the ground frame (above the wheel axle; the constant r_w left out)."""
    Phi_tip = jnp.concatenate([p.L[None], I.tip])
    return pivot_position(q, p, j, 1.0) + Phi_tip @ beam_frame(q, p.n_modes, j)


def forward_speed(q, q_dot):
    """`X_dot cos phi + Y_dot sin phi`: the base midpoint's speed along its heading [m/s]."""
    phi = q[2]
    return q_dot[0] * jnp.cos(phi) + q_dot[1] * jnp.sin(phi)


def wheel_spin_rate(q, q_dot, p: Params, j: int):
    """alpha_dot_j = (X_dot cos phi + Y_dot sin phi + 2 s_j a phi_dot) / r_w (eqs 8-9)."""
    return (forward_speed(q, q_dot) + 2 * SIDES[j] * p.a * q_dot[2]) / p.r_w


def velocity_blocks(q, q_dot, p: Params) -> list[Float[Array, "k c"]]:
    """The bodies' velocities, each linear in `q_dot`, grouped by the inertia that weighs them.

    Per side j: base and beam, rows `(v_pivot, R_dot_0, ..., R_dot_n)`, `(n+2, 3)` (a beam
    point moves at `v_pivot + sum_k Phi_k(x) R_dot_k`); the wheel centre, `(1, 3)`; the
    rates `(alpha_dot_j, theta_dot_j, phi_dot)`, `(3, 1)`. With the weights `W` of
    `inertia_blocks`, `T = 1/2 sum tr(V^T W V)`: so `M(q) = sum J^T W J`, `J = dV/dq_dot`.
    The velocities are `jvp`s of the positions: none is typed in by hand.
    """
    n = p.n_modes
    blocks = []
    for j in range(2):
        _, v_wheel = jax.jvp(lambda q_: pivot_position(q_, p, j, 2.0), (q,), (q_dot,))
        _, v_pivot = jax.jvp(lambda q_: pivot_position(q_, p, j, 1.0), (q,), (q_dot,))
        _, R_dot = jax.jvp(lambda q_: beam_frame(q_, n, j), (q,), (q_dot,))
        rates = jnp.stack([wheel_spin_rate(q, q_dot, p, j), q_dot[3 + j], q_dot[2]])
        blocks += [jnp.concatenate([v_pivot[None, :], R_dot], axis=0), v_wheel[None, :], rates[:, None]]
    return blocks


def inertia_blocks(p: Params, I: ModalIntegrals) -> list[Float[Array, "k k"]]:
    """The weights of `velocity_blocks`, same order: the model's T (paper eq 14).

    Base and beam: `int mu |r_dot|^2 + m_b |v_pivot|^2 = m |v_pivot|^2 + 2 v_pivot . (first^T
    R_dot) + tr(R_dot^T second R_dot) + m_b |v_pivot|^2`, i.e. the Gram matrix
    `[[m + m_b, first^T], [first, second]]`; wheel: `m_w`; rates: `I_wy`, `I_by`, `I_wz + I_bz`.
    """
    gram = jnp.concatenate(
        [jnp.concatenate([(I.mass + p.m_b)[None], I.first])[None, :],
         jnp.concatenate([I.first[:, None], I.second], axis=1)],
        axis=0,
    )
    wheel = jnp.reshape(p.m_w, (1, 1))
    rates = jnp.diag(jnp.stack([p.I_wy, p.I_by, p.I_wz + p.I_bz]))
    return [gram, wheel, rates] * 2


def kinetic_energy(q, q_dot, p: Params, I: ModalIntegrals) -> Float[Array, ""]:
    """T of docs/model.md (paper eq 14): wheels, bases and beams of both sides, `1/2 sum tr(V^T W V)`."""
    V, W = velocity_blocks(q, q_dot, p), inertia_blocks(p, I)
    return 0.5 * sum(jnp.sum(v * (w @ v)) for v, w in zip(V, W))


def potential_energy(q, p: Params, I: ModalIntegrals, self_weight_stiffness: bool = False):
    """U of docs/model.md (paper eq 16): bending strain energy and the beams' weight.

    `q` is an array or a tuple of scalars (`scalars.py`): the sums are unrolled so that
    the fast vector field can call it on scalars. With `self_weight_stiffness`, adds the
    work of the beam's own weight through the foreshortening of the bent beam,
    `-1/2 g cos(theta) int (int_x^L mu) (w')^2 dx` (softening when upright; see
    docs/model.md for the sign).
    """
    n = p.n_modes
    rows = lambda A: [unpack(A[i]) for i in range(n)]
    f = unpack(I.first[1:])
    U = 0.0
    for j in range(2):
        theta = q[3 + j]
        modal = q[modal_slice(j, n)]
        # int mu z dx with z = x cos(theta) - w sin(theta); first = (int mu x, int mu W).
        height = I.first[0] * jnp.cos(theta) - jnp.sin(theta) * dot(f, modal)
        U = U + 0.5 * quadratic_form(rows(I.stiffness), modal) + p.g * height
        if self_weight_stiffness:
            U = U - 0.5 * p.g * jnp.cos(theta) * quadratic_form(rows(I.geometric), modal)
    return U


def tip_deflection(q, p: Params, I: ModalIntegrals) -> Float[Array, "2"]:
    """w_j(L): the bending deflection at the beam tips, in the tilted frame [m]."""
    n = p.n_modes
    return jnp.stack([I.tip @ q[modal_slice(j, n)] for j in range(2)])
