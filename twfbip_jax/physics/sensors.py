"""What the rig's sensors read, computed from the state (docs/model.md, Sensors).

Strain gauges on the bare beam, accelerometers at the beam tips and the wheel
encoders; the gyros read state rates (`phi_dot`, `theta_j_dot`) and the motor
currents come from `forces.motor_current`, so neither needs a function here.
Each function takes one instant; `simulate` maps them over the samples.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from twfbip_jax.structure.coordinates import SIDES, modal_slice
from twfbip_jax.physics.integrals import ModalIntegrals
from twfbip_jax.physics.kinematics import tilted_frame, tip_position
from twfbip_jax.physics.params import Params


def gauge_strain(q, p: Params, I: ModalIntegrals) -> Float[Array, "2"]:
    """Surface strain of each beam at `x_gauge`, on the rear face, tension positive [-].

    `epsilon = (t_b / 2) w''(x_gauge)`: the bare section bends about its mid-plane, and
    bending forward (`w'' > 0` near the root when the tip goes forward) stretches the
    rear face (the one facing away from `w > 0`). A gauge on the front face reads the
    negative.
    """
    n = p.n_modes
    return jnp.stack([0.5 * p.t_b * (I.gauge_curvature @ q[modal_slice(j, n)]) for j in range(2)])


def tip_specific_force(q, q_dot, q_ddot, p: Params, I: ModalIntegrals) -> Float[Array, "2"]:
    """What an accelerometer fixed at each beam tip reads along the bending direction [m/s^2].

    The specific force `a_tip - g_vec = a_tip + g e_Z` (a resting accelerometer reads
    +g upwards), with `a_tip` the tip point's acceleration in the ground frame,
    projected on the sensitive axis: the beam's normal at the tip, `w > 0` positive,
    turned by the tip slope `w'(L)` from the undeformed bending direction. The slope
    matters: `g w'(L)` is a few percent of the bending acceleration at the first mode.
    """
    n = p.n_modes
    readings = []
    for j in range(2):
        position = lambda q_: tip_position(q_, p, I, j)
        velocity = lambda q_, qd_: jax.jvp(position, (q_,), (qd_,))[1]
        # d/dt v(q, q_dot) along (q_dot, q_ddot): J q_ddot + (dJ/dt) q_dot.
        _, a_tip = jax.jvp(velocity, (q, q_dot), (q_dot, q_ddot))
        specific = a_tip + p.g * jnp.array([0.0, 0.0, 1.0])
        along, across = tilted_frame(q, j)
        slope = I.tip_slope @ q[modal_slice(j, n)]
        axis = (across - slope * along) / jnp.sqrt(1.0 + slope**2)
        readings.append(axis @ specific)
    return jnp.stack(readings)


def encoder_angles(q, q0, travel, p: Params) -> Float[Array, "2"]:
    """Each wheel's angle relative to its base since the start of the run [rad].

    `enc_j = (alpha_j - alpha_j(0)) - (theta_j - theta_j(0))`, positive when the wheel
    rolls forward, with `alpha_j - alpha_j(0) = (travel + 2 s_j a (phi - phi(0))) / r_w`
    (eqs 8-9 integrated): only `travel`, the distance rolled along the heading, is not
    a function of the configuration (the no-slip constraint is nonholonomic), so it is
    integrated with the state (`simulate`).
    """
    turned = q[2] - q0[2]
    alpha = jnp.stack([(travel + 2 * SIDES[j] * p.a * turned) / p.r_w for j in range(2)])
    return alpha - (q[3:5] - q0[3:5])
