"""Generalised forces of the non-conservative effects (docs/model.md, virtual work).

Piezo patches, modal damping of the beams and the DC motors. All in full
coordinates; rigs project them with `E^T`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from twfbip_jax.structure.coordinates import modal_slice, n_coordinates
from twfbip_jax.physics.integrals import ModalIntegrals
from twfbip_jax.physics.kinematics import wheel_spin_rate
from twfbip_jax.physics.params import Params


def modal_damping(p: Params, I: ModalIntegrals) -> Float[Array, "2 n"]:
    """`c_ji = 2 zeta_ji sqrt(M_ii K_ii)` from the diagonals of the modal mass and stiffness."""
    M_ii = jnp.diagonal(I.modal_mass)
    K_ii = jnp.diagonal(I.stiffness)
    return 2 * p.zeta * jnp.sqrt(M_ii * K_ii)[None, :]


def motor_current(q, q_dot, p: Params, V_a, motor_reaction: bool) -> Float[Array, "2"]:
    """`i_j = (V_aj - K_B omega_j) / R_a`, omega the rotor speed relative to its stator."""
    alpha_dot = jnp.stack([wheel_spin_rate(q, q_dot, p, j) for j in range(2)])
    omega = alpha_dot - q_dot[3:5] if motor_reaction else alpha_dot
    return (V_a - p.K_B * omega) / p.R_a


def generalized_forces(
    q, q_dot, p: Params, I: ModalIntegrals, V_piezo, V_a, motor_reaction: bool
) -> tuple[Float[Array, " N"], Float[Array, "2"], Float[Array, "2"]]:
    """`(Q, motor_current, motor_torque)` in full coordinates."""
    n = p.n_modes
    N = n_coordinates(n)
    Q = jnp.zeros(N)
    c = modal_damping(p, I)
    for j in range(2):
        sl = modal_slice(j, n)
        # Moment pair at 0 and L_p: virtual work gamma V dw'(L_p), W'(0) = 0.
        Q = Q.at[sl].add(p.gamma[j] * V_piezo[j] * I.slope_at_patch - c[j] * q_dot[sl])
    current = motor_current(q, q_dot, p, V_a, motor_reaction)
    torque = p.K_t * current
    for j in range(2):
        # tau_j d(alpha_j): alpha_dot is linear in q_dot, so its gradient is the lever.
        lever = jax.grad(lambda qd: wheel_spin_rate(q, qd, p, j))(q_dot)
        Q = Q + torque[j] * lever
        if motor_reaction:
            Q = Q.at[3 + j].add(-torque[j])
    return Q, current, torque
