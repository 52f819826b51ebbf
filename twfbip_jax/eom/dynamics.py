"""Equations of motion from the Lagrangian, and the ODE vector field.

`d/dt(dL/dq_dot) - dL/dq = Q + A(q)^T lambda`, `A(q) q_dot = 0` (no side slip).
One fast path and one reference, tested against each other to 1e-12 on every rig
(tests/test_fast_dynamics.py). The fast path writes the mass matrix entry by entry in
the heading frame (`body_frame.py`), with the velocity terms by one `grad` of `L` and
one `jvp` of the momentum; on the rolling robot it solves the KKT system by block
elimination in the heading frame (`constrained_solve.py`), elsewhere by a pure-XLA
Cholesky factor of `M` (`small_linalg`) and the multiplier from its Schur complement.
Neither makes a LAPACK call: LAPACK's batched Cholesky and triangular solves have
deadlocked on CPU under `shard_map` over host devices and in vmapped Jacobians
(tests/test_ensemble_no_hang.py). The reference (`accelerations(..., reference=True)`)
takes `M` and the velocity terms from `L = T - U` as a whole by `jacfwd` of `grad`
(`kinematics.py`'s `T`) and factors the full system with LAPACK's Cholesky. A
Baumgarte term pulls any numerical drift of `A q_dot` back to zero (it vanishes on
exact trajectories).

State layout of `vector_field`: `y = (q_r, q_r_dot)`, where `q_r` are the rig's
free coordinates (`rig.free_names(n)`, `state.reduce_state`); the full coordinates are `q = E q_r`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg
import numpy as np
from jaxtyping import Array, Float

from twfbip_jax.physics.forces import generalized_forces
from twfbip_jax.physics.integrals import ModalIntegrals, modal_integrals
from twfbip_jax.physics import body_frame
from twfbip_jax.eom import constrained_solve, small_linalg
from twfbip_jax.physics.kinematics import kinetic_energy, potential_energy
from twfbip_jax.structure.model import Model
from twfbip_jax.physics.params import Params
from twfbip_jax.inputs.policies import AbstractPolicy, NoMotor
from twfbip_jax.inputs.signals import AbstractSignal, Zero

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


# Jitted, as `_terms_autodiff` below: the reference differentiates `L` several ways (`grad`,
# `jacfwd` of `grad`, `jvp` of `grad`), and a jitted function is traced from Python once per
# argument shapes, each transform then working on that trace; XLA inlines the call. The
# fast-path-against-reference tests (tests/test_fast_dynamics.py) take 17 % less CPU.
@eqx.filter_jit
def lagrangian(q, q_dot, system: System):
    """`L = T - U` [J] in full coordinates (U up to a constant)."""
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


@eqx.filter_jit
def _terms_autodiff(q_r, q_r_dot, system: System):
    """`(M, dL/dq - (d/dq dL/dq_dot) q_dot)` by autodiff of `L` as a whole (the reference).

    `M = d^2 L / dq_dot^2` by `jacfwd` of `grad`: `N` forward-over-reverse passes.
    """
    E = jnp.asarray(system.embedding)
    L_r = lambda qr, qrd: lagrangian(E @ qr, E @ qrd, system)
    dL_dqd = jax.grad(L_r, argnums=1)
    M = jax.jacfwd(dL_dqd, argnums=1)(q_r, q_r_dot)
    # d/dt(dL/dq_dot) = M q_ddot + (d/dq dL/dq_dot) q_dot
    _, mixed = jax.jvp(lambda qr: dL_dqd(qr, q_r_dot), (q_r,), (q_r_dot,))
    dL_dq = jax.grad(L_r, argnums=0)(q_r, q_r_dot)
    return M, dL_dq - mixed


def _embedded(system: System):
    """`E` as a constant, or None when the rig frees every coordinate (no product needed)."""
    E = system.embedding
    return None if E.shape[0] == E.shape[1] and np.array_equal(E, np.eye(E.shape[0])) else jnp.asarray(E)


def _terms_body_frame(q_r, q_r_dot, system: System):
    """The same `(M, dL/dq - (d/dq dL/dq_dot) q_dot)` from `M(q)` written entry by entry.

    `M(q)` comes from `body_frame.mass_matrix` (no derivative); the velocity terms from
    `_velocity_terms`. Both in full coordinates, then projected on the rig's.
    """
    E = _embedded(system)
    p, I = system.params, system.integrals
    q, q_dot = (q_r, q_r_dot) if E is None else (E @ q_r, E @ q_r_dot)
    M = body_frame.mass_matrix(q, p, I)
    conservative = jnp.stack(_velocity_terms(body_frame.unpack(q), body_frame.unpack(q_dot), system))
    if E is None:
        return M, conservative
    return E.T @ M @ E, E.T @ conservative


def _velocity_terms(q, q_dot, system: System):
    """`dL/dq - (d/dq dL/dq_dot) q_dot` on tuples of scalars (`body_frame`): one reverse
    pass through `L` and one `jvp` of the momentum `M(q) q_dot` along `q_dot`."""
    p, I = system.params, system.integrals
    L = lambda q_: body_frame.kinetic_energy_s(q_, q_dot, p, I) - potential_energy(
        q_, p, I, system.model.self_weight_stiffness
    )
    _, mixed = jax.jvp(lambda q_: body_frame.momentum_s(q_, q_dot, p, I), (q,), (q_dot,))
    return tuple(a - b for a, b in zip(jax.grad(L)(q), mixed))


# Jitted: a run traces the accelerations in the solver's field and again in the outputs
# evaluated at the samples (lateral force, accelerometers, motor current); the second use
# reuses the first's trace. On a first clamped and robot simulation with their Jacobians
# (four programs) the tracing took 20 % less and the whole 8-11 % less; XLA inlines the call.
@eqx.filter_jit
def accelerations(t, q_r, q_r_dot, system: System, *, reference: bool = False):
    """`(q_r_ddot, lambda, extras)` from the KKT system at one instant.

    `lambda` is the multiplier of `A q_dot = 0` (zero on rigs without the constraint);
    `extras` holds the inputs, motor current and torque at that instant. `reference`:
    the autodiff-of-`L` terms and LAPACK's Cholesky on the full system (for tests),
    in place of the fast path. A Python number `t` is a static argument of the jitted
    call (one compile per value); an array `t` is not.
    """
    model = system.model
    E = _embedded(system)
    q, q_dot = (q_r, q_r_dot) if E is None else (E @ q_r, E @ q_r_dot)
    V_piezo, V_a = inputs(t, q, q_dot, system)
    Q, current, torque = generalized_forces(
        q, q_dot, system.params, system.integrals, V_piezo, V_a, model.motor_reaction
    )
    if not reference and _eliminates(system):
        q_r_ddot, lam = _rolling(q, q_dot, Q, system)
    else:
        q_r_ddot, lam = _kkt(q_r, q_r_dot, Q, system, reference)
    extras = dict(piezo_voltage=V_piezo, motor_voltage=V_a, motor_current=current, motor_torque=torque)
    return q_r_ddot, lam, extras


def _eliminates(system: System) -> bool:
    """Whether the block elimination applies: the rolling robot, every coordinate free."""
    return system.model.rig.nonholonomic and _embedded(system) is None


def _rolling(q, q_dot, Q, system: System):
    """`(q_ddot, lambda)` by block elimination in the heading frame (`constrained_solve`)."""
    p, I = system.params, system.integrals
    qs, q_dots = body_frame.unpack(q), body_frame.unpack(q_dot)
    r = tuple(a + b for a, b in zip(body_frame.unpack(Q), _velocity_terms(qs, q_dots, system)))
    phi = qs[2]
    u, v = body_frame.to_quasi(phi, q_dots[:2])
    # The lateral acceleration the constraint imposes: A_dot q_dot + 2 beta A q_dot, A q_dot = -v.
    lateral = q_dots[2] * u - 2 * BAUMGARTE_RATE * v
    q_ddot, lam = constrained_solve.solve_rolling(body_frame.entries(qs, p, I), phi, r, lateral)
    return jnp.stack(q_ddot), lam


def _kkt(q_r, q_r_dot, Q, system: System, reference: bool):
    """`(q_r_ddot, lambda)` from `M` and the velocity terms in the rig's coordinates, by
    a Cholesky factor of `M` and, with the constraint, the multiplier's Schur complement."""
    model = system.model
    E = jnp.asarray(system.embedding)
    M, conservative = (_terms_autodiff if reference else _terms_body_frame)(q_r, q_r_dot, system)
    q, q_dot = E @ q_r, E @ q_r_dot
    rhs = E.T @ Q + conservative
    if reference:
        factor, cho_solve = jax.scipy.linalg.cho_factor, jax.scipy.linalg.cho_solve
    else:  # pure XLA; one small graph for every N (`small_linalg`)
        factor, cho_solve = small_linalg.cholesky, small_linalg.cho_solve
    chol = factor(M)
    solve = lambda B: cho_solve(chol, B)
    if model.rig.nonholonomic:
        A = E.T @ constraint_row(q)
        # d/dt(A) q_dot for A = (sin phi, -cos phi): phi_dot (cos phi X_dot + sin phi Y_dot)
        A_dot_qd = q_dot[2] * (jnp.cos(q[2]) * q_dot[0] + jnp.sin(q[2]) * q_dot[1])
        drift = A @ q_r_dot
        # One factorisation, both right-hand sides at once.
        q_ddot_free, Minv_A = solve(jnp.stack([rhs, A], axis=1)).T
        lam = -(A @ q_ddot_free + A_dot_qd + 2 * BAUMGARTE_RATE * drift) / (A @ Minv_A)
        return q_ddot_free + Minv_A * lam, lam
    return solve(rhs[:, None])[:, 0], jnp.zeros(())


def vector_field(t, y: Float[Array, " S"], system: System) -> Float[Array, " S"]:
    """`dy/dt` for `y = (q_r, q_r_dot)` (see the module docstring)."""
    k = y.shape[0] // 2
    q_r, q_r_dot = y[:k], y[k:]
    q_r_ddot, _, _ = accelerations(t, q_r, q_r_dot, system)
    return jnp.concatenate([q_r_dot, q_r_ddot])
