"""The clamped rig's equations of motion as matrices, one beam at a time.

With the bases locked (`X = Y = phi = theta_j = 0`), the Lagrangian of docs/model.md
leaves each beam's modal coordinates `q_j` on their own, linear with constant
coefficients:

    S q_j'' + C_j q_j' + K q_j = gamma_j W'(L_p) V_j(t),

with `S` the modal mass (the kinetic energy's `q_dot_j q_dot_j` block, `body_frame.entries`),
`K` the bending stiffness, less the softening of the beam's own weight `g int (int_x^L mu) W' W'^T`
when the model has it (`kinematics.potential_energy` at `theta = 0`, where its linear term
`g sin(theta) int mu W` vanishes), `C_j` the modal damping (`forces.modal_damping`) and on the
right the patch's moment pair (`forces.generalized_forces`). The two beams do not couple:
the bases that would carry a beam's reaction are locked, and the motors act on locked
coordinates only. A motor policy that adds patch voltages is not covered (the caller
refuses it).

This is `dynamics.vector_field` on the rig, written as the few matrices it reduces to:
tests/test_exact.py holds the two equal to round-off on both bases and with the
self-weight. The exact solution (`integration.exact`) is built on it; the field itself,
with its mass matrix of the whole robot, its velocity terms and its Cholesky factor,
is a program several times larger to compile.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from twfbip_jax.physics.forces import modal_damping
from twfbip_jax.physics.integrals import ModalIntegrals
from twfbip_jax.physics.params import Params


class BeamEquations(eqx.Module):
    """`S q_j'' + C_j q_j' + K q_j = b_j V_j(t)` for both beams `j`: `S, K` shared, `(n, n)`;
    `damping` the diagonals of `C_j`, `(2, n)`; `b` the voltages' gains, `(2, n)` [N per V]."""

    mass: Float[Array, "n n"]
    stiffness: Float[Array, "n n"]
    damping: Float[Array, "2 n"]
    b: Float[Array, "2 n"]


def beam_equations(params: Params, integrals: ModalIntegrals, self_weight_stiffness: bool) -> BeamEquations:
    """The clamped rig's modal equations (the module docstring)."""
    I = integrals
    K = I.stiffness - params.g * I.geometric if self_weight_stiffness else I.stiffness
    b = params.gamma[:, None] * I.slope_at_patch[None, :]
    return BeamEquations(I.modal_mass, K, modal_damping(params, I), b)
