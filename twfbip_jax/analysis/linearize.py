"""Linearisation about upright rest, and the natural frequencies it implies.

`linearize` differentiates the full vector field (damping, back-EMF and the
constraint included) with respect to state and inputs `u = (V1, V2, Va1, Va2)`.
`natural_frequencies` uses the conservative part only (mass matrix and the
Hessian of `U` at rest, on the velocities the constraint allows): the undamped
modes, as a modal test would name them.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from twfbip_jax.eom.dynamics import System, vector_field
from twfbip_jax.physics.kinematics import kinetic_energy, potential_energy
from twfbip_jax.structure.model import Model
from twfbip_jax.physics.params import Params
from twfbip_jax.inputs.policies import GivenVoltages
from twfbip_jax.structure.rigs import Clamped
from twfbip_jax.inputs.signals import Step

CLAMPED = Model(rig=Clamped())


def linearize(params: Params, model: Model = Model()) -> tuple[Float[Array, "S S"], Float[Array, "S 4"]]:
    """`(A, B)` of `dy/dt = A y + B u` about `y = 0`, `u = (V1, V2, Va1, Va2) = 0`.

    `y` is the rig's state `(q_r, q_r_dot)` (`model.rig.free_names(n)`, then rates).
    Concrete parameters are validated first (`Params.validate`).
    """
    params.validate()
    return _linearize(params, model)


@eqx.filter_jit
def _linearize(params: Params, model: Model):
    k = model.rig.embedding(params.n_modes).shape[1]

    def f(y, u):
        # Constant inputs: a step that switched on before t = 0.
        system = System.build(model, params, Step(u[:2], t0=-1.0), GivenVoltages(Step(u[2:], t0=-1.0)))
        return vector_field(0.0, y, system)

    y0, u0 = jnp.zeros(2 * k), jnp.zeros(4)
    return jax.jacfwd(f, argnums=0)(y0, u0), jax.jacfwd(f, argnums=1)(y0, u0)


def modal_pencil(params: Params, model: Model = Model()):
    """`(M, K)` at upright rest on the constraint-admissible free coordinates (parameters validated)."""
    params.validate()
    return _modal_pencil(params, model)


@eqx.filter_jit
def _modal_pencil(params: Params, model: Model):
    system = System.build(model, params)
    E = jnp.asarray(system.embedding)
    k = E.shape[1]
    zero = jnp.zeros(k)
    T = lambda qd: kinetic_energy(E @ zero, E @ qd, params, system.integrals)
    U = lambda qr: potential_energy(E @ qr, params, system.integrals, model.self_weight_stiffness)
    M = jax.hessian(T)(zero)
    K = jax.hessian(U)(zero)
    if model.rig.nonholonomic:
        # Velocities with A q_dot = 0 at rest (phi = 0): a null-space basis of A E.
        # A(q) at phi = 0 is (0, -1, 0, ...): a constant, so numpy can take its null space.
        A_full = np.zeros(E.shape[0])
        A_full[1] = -1.0
        A = np.asarray(system.embedding).T @ A_full
        _, _, vt = np.linalg.svd(A[None, :])
        Z = jnp.asarray(vt[1:].T)
        M, K = Z.T @ M @ Z, Z.T @ K @ Z
    return M, K


def _omega_squared(params: Params, model: Model) -> Float[Array, " m"]:
    """Eigenvalues `omega^2` of the pencil `(K, M)`, ascending (negative: unstable)."""
    params.validate()
    return _pencil_eigenvalues(params, model)


# One program with the pencil: op by op, the factor and the eigenvalues compiled some ten
# small programs per number of modes.
@eqx.filter_jit
def _pencil_eigenvalues(params: Params, model: Model) -> Float[Array, " m"]:
    M, K = _modal_pencil(params, model)
    Lc = jnp.linalg.cholesky(M)
    Linv = jax.scipy.linalg.solve_triangular(Lc, jnp.eye(M.shape[0]), lower=True)
    return jnp.linalg.eigvalsh(Linv @ K @ Linv.T)


def natural_frequencies(params: Params, model: Model = CLAMPED, *, rel_tol: float = 1e-9) -> dict:
    """Undamped modes about upright rest.

    Returns `freq_hz` (oscillatory modes, ascending), `growth_rate_per_s` (unstable
    modes: the falling inverted pendulum, `exp(rate t)`), and `n_rigid` (zero
    eigenvalues: free travel and heading).
    """
    lam_np = np.asarray(_omega_squared(params, model))
    scale = max(np.max(np.abs(lam_np)), 1e-300)
    pos = lam_np > rel_tol * scale
    neg = lam_np < -rel_tol * scale
    return {
        "freq_hz": np.sqrt(lam_np[pos]) / (2 * math.pi),
        "growth_rate_per_s": np.sort(np.sqrt(-lam_np[neg]))[::-1],
        "n_rigid": int(np.sum(~pos & ~neg)),
    }


def natural_frequencies_hz(params: Params, model: Model = CLAMPED) -> Float[Array, " m"]:
    """Differentiable `sqrt(eig(K, M)) / 2 pi` of all modes (NaN for unstable ones)."""
    return jnp.sqrt(_omega_squared(params, model)) / (2 * jnp.pi)
