"""The beams' linear modal stiffness taken implicitly: an IMEX split of the vector field.

The highest modal frequency grows as the square of the mode number (about 880 Hz for
mode 8 of the paper's beam), and an explicit solver's step is held under its stability
limit by it long after the mode's own motion has decayed to nothing: 134 steps at
n = 1, 3,498 at n = 8 on the straight run. The stiffness is linear with constant
coefficients, so the field splits exactly as

    f(t, y) = (f(t, y) - A y) + A y,

with `A` the Jacobian of the field at rest, without inputs, in the beams' columns
(their modal displacements and rates: stiffness, modal damping, and the mass coupling
as the bases see it at rest). An implicit-explicit Runge-Kutta method
(`diffrax.KenCarp5`) takes `A y` implicitly and the rest explicitly; the split changes
nothing in the model, only which part each stage treats how. Because the implicit
part is linear, each stage's Newton (chord) iteration is exact at its first step, and
its Jacobian is the constant `A`: one small LU per step, no Jacobian of the
nonlinear field. On the clamped rig the remainder is the forcing alone.

A solver whose `term_structure` is a pair of terms (diffrax's IMEX solvers) gets the
split (`terms`); every other solver the plain field. `choose_solver` picks between the
explicit default and the split from the highest modal frequency, the horizon and the
tolerance (`SolverOptions(solver=Automatic())`, docs/architecture.md).
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Callable

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PyTree

from twfbip_jax.eom.dynamics import System, vector_field
from twfbip_jax.inputs.policies import NoMotor
from twfbip_jax.inputs.signals import Zero


def beam_columns(system: System) -> Float[np.ndarray, " R"]:
    """1 on the state entries `(q_r, q_r_dot)` that are modal coordinates or their rates, 0 elsewhere."""
    E = np.asarray(system.embedding)
    modal = ~np.any(E[:5] != 0, axis=0)  # the first five full coordinates are the bases'
    return np.concatenate([modal, modal]).astype(float)


def stiff_part(system: System) -> Float[Array, "R R"]:
    """`A`: the Jacobian of the vector field at rest with no inputs, in the beams' columns only."""
    rest = dataclasses.replace(system, piezo=Zero(), motor=NoMotor())
    R = 2 * system.embedding.shape[1]
    y0 = jnp.zeros(R)
    J = jax.jacfwd(lambda y: vector_field(jnp.zeros(()), y, rest))(y0)
    # The linearisation point is fixed: no gradient flows through it into the
    # parameters other than through A's values, which the split cancels exactly.
    return J * jnp.asarray(beam_columns(system))[None, :]


class _Linear(eqx.Module):
    """`A y_r` on the state `(y_r, travel, held)`; the other parts have no linear term."""

    A: Float[Array, "R R"]

    def __call__(self, t, y, args):
        y_r, travel, held = y
        return self.A @ y_r, jnp.zeros_like(travel), jax.tree.map(jnp.zeros_like, held)


class _Remainder(eqx.Module):
    """`field(t, y, args) - A y_r`: the explicit part."""

    field: Callable = eqx.field(static=True)
    A: Float[Array, "R R"]

    def __call__(self, t, y, args):
        d_r, d_travel, d_held = self.field(t, y, args)
        return d_r - self.A @ y[0], d_travel, d_held


class AffineChord(diffrax.VeryChord):
    """diffrax's chord iteration, stopped after its first step: exact for an affine relation.

    The implicit stage relation of the split is affine in the unknown (the implicit term
    is `A y`), so the first chord step from any guess is its root, to round-off. The
    stock test of convergence needs a second step to see that, and on an affine relation
    the ratio of the two corrections it judges by is round-off over round-off: it
    reports divergence at random and the controller rejects the step (measured: a
    lightly damped oscillator stalled at over 40,000 steps per second).
    """

    def terminate(self, fn, y, args, options, state, tags):
        del fn, y, args, options, tags
        return state.step >= 1, state.result


def split_solver(order: int = 5) -> diffrax.KenCarp5 | diffrax.KenCarp4:
    """KenCarp5 (or KenCarp4, `order=4`) with the affine stage solve (`AffineChord`): the
    split's solver. diffrax's own chord stalls on the affine stage equation."""
    kinds = {5: diffrax.KenCarp5, 4: diffrax.KenCarp4}
    if order not in kinds:
        raise ValueError(f"order must be 4 or 5 (KenCarp4, KenCarp5), got {order!r}")
    # The tolerances only scale the chord's (unused) size of the correction.
    return kinds[order](root_finder=AffineChord(rtol=1.0, atol=1.0))


def wants_split(solver: diffrax.AbstractSolver) -> bool:
    """True when `solver` integrates a pair of terms (explicit, implicit): an IMEX solver."""
    structure = solver.term_structure
    return (typing.get_origin(structure) or structure) is diffrax.MultiTerm


def terms(field: Callable, system: System, solver: diffrax.AbstractSolver) -> diffrax.AbstractTerm:
    """The terms `solver` integrates: the split `(f - A y, A y)` for an IMEX solver, else `f`."""
    if not wants_split(solver):
        return diffrax.ODETerm(field)
    A = stiff_part(system)
    return diffrax.MultiTerm(diffrax.ODETerm(_Remainder(field, A)), diffrax.ODETerm(_Linear(A)))
