"""Equations of motion from the Lagrangian, and the ODE vector field.

`d/dt(dL/dq_dot) - dL/dq = Q + A(q)^T lambda`, `A(q) q_dot = 0` (no side slip).
The mass matrix and the velocity and gravity terms come from autodiff of
`L = T - U` (`kinematics.py`); the constraint is kept by a multiplier from the
KKT system, with a Baumgarte term that pulls any numerical drift of
`A q_dot` back to zero (it vanishes on exact trajectories).

State layout of `vector_field`: `y = (q_r, q_r_dot)`, where `q_r` are the rig's
free coordinates (`rig.free_names(n)`, `state.reduce_state`); the full coordinates are `q = E q_r`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .forces import generalized_forces
from .integrals import ModalIntegrals, modal_integrals
from .kinematics import kinetic_energy, potential_energy
from .model import Model
from .params import Params
from .policies import AbstractPolicy, NoMotor
from .signals import AbstractSignal, Zero

BAUMGARTE_RATE = 20.0  # 1/s: decay rate imposed on constraint drift


class System(eqx.Module):
    """Everything the vector field needs: model, parameters, their integrals and inputs."""

    model: Model
    params: Params
    integrals: ModalIntegrals
    piezo: AbstractSignal
    motor: AbstractPolicy

    @classmethod
    def build(cls, model: Model, params: Params, piezo=None, motor=None) -> "System":
        return cls(
            model=model,
            params=params,
            integrals=modal_integrals(params, model.basis),
            piezo=Zero() if piezo is None else piezo,
            motor=NoMotor() if motor is None else motor,
        )

    @property
    def embedding(self) -> np.ndarray:
        return self.model.rig.embedding(self.params.n_modes)


def lagrangian(q, q_dot, system: System):
    p, I = system.params, system.integrals
    return kinetic_energy(q, q_dot, p, I) - potential_energy(q, p, I, system.model.self_weight_stiffness)


def total_energy(q, q_dot, system: System):
    """T + U in full coordinates [J] (U up to a constant)."""
    p, I = system.params, system.integrals
    return kinetic_energy(q, q_dot, p, I) + potential_energy(q, p, I, system.model.self_weight_stiffness)


def constraint_row(q) -> Float[Array, " N"]:
    """`A(q) = (sin phi, -cos phi, 0, ...)`: the no-side-slip constraint `A q_dot = 0`."""
    return jnp.zeros_like(q).at[0].set(jnp.sin(q[2])).at[1].set(-jnp.cos(q[2]))


def inputs(t, q, q_dot, system: System):
    """Piezo and motor voltages as the rig applies them."""
    rig = system.model.rig
    # A feedback policy may drive the patches too (active damping): added to the signal.
    V_feedback, V_a = system.motor.voltages(t, q, q_dot, system.params)
    V_piezo = rig.tie_inputs(system.piezo(t) + V_feedback)
    V_a = rig.tie_inputs(V_a)
    return V_piezo, V_a


def accelerations(t, q_r, q_r_dot, system: System):
    """`(q_r_ddot, lambda, extras)` from the KKT system at one instant.

    `lambda` is the multiplier of `A q_dot = 0` (zero on rigs without the constraint);
    `extras` holds the inputs, motor current and torque at that instant.
    """
    E = jnp.asarray(system.embedding)
    L_r = lambda qr, qrd: lagrangian(E @ qr, E @ qrd, system)
    dL_dqd = jax.grad(L_r, argnums=1)
    M = jax.jacfwd(dL_dqd, argnums=1)(q_r, q_r_dot)
    # d/dt(dL/dq_dot) = M q_ddot + (d/dq dL/dq_dot) q_dot
    _, mixed = jax.jvp(lambda qr: dL_dqd(qr, q_r_dot), (q_r,), (q_r_dot,))
    dL_dq = jax.grad(L_r, argnums=0)(q_r, q_r_dot)

    q, q_dot = E @ q_r, E @ q_r_dot
    V_piezo, V_a = inputs(t, q, q_dot, system)
    Q, current, torque = generalized_forces(
        q, q_dot, system.params, system.integrals, V_piezo, V_a, system.model.motor_reaction
    )
    rhs = E.T @ Q + dL_dq - mixed
    chol = jax.scipy.linalg.cho_factor(M)
    q_ddot_free = jax.scipy.linalg.cho_solve(chol, rhs)
    if system.model.rig.nonholonomic:
        A_full = constraint_row(q)
        A = E.T @ A_full
        # d/dt(A) q_dot for A = (sin phi, -cos phi): phi_dot (cos phi X_dot + sin phi Y_dot)
        A_dot_qd = q_dot[2] * (jnp.cos(q[2]) * q_dot[0] + jnp.sin(q[2]) * q_dot[1])
        drift = A @ q_r_dot
        Minv_A = jax.scipy.linalg.cho_solve(chol, A)
        lam = -(A @ q_ddot_free + A_dot_qd + 2 * BAUMGARTE_RATE * drift) / (A @ Minv_A)
        q_r_ddot = q_ddot_free + Minv_A * lam
    else:
        lam = jnp.zeros(())
        q_r_ddot = q_ddot_free
    extras = dict(piezo_voltage=V_piezo, motor_voltage=V_a, motor_current=current, motor_torque=torque)
    return q_r_ddot, lam, extras


def vector_field(t, y: Float[Array, " S"], system: System) -> Float[Array, " S"]:
    """`dy/dt` for `y = (q_r, q_r_dot)` (see the module docstring)."""
    k = y.shape[0] // 2
    q_r, q_r_dot = y[:k], y[k:]
    q_r_ddot, _, _ = accelerations(t, q_r, q_r_dot, system)
    return jnp.concatenate([q_r_dot, q_r_ddot])
