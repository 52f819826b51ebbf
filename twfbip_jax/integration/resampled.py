"""A solver that lets a sampled input take its samples inside one solve (`Resampled`).

A digital controller holds a voltage between its ticks, computed from the state at
the tick. The held value rides in the ODE state with zero rate; what changes it is
not the vector field but a jump at each tick. `Resampled` wraps a diffrax solver and
applies `resample(t0, y0, args)` to the state at the start of every step: it returns
the state unchanged between ticks and with the new sample after one. The step-size
controller is told the ticks as jump times (`ClipStepSizeController`), so every tick
ends a step and the next one starts just after it: the sample is taken at the tick,
from the state there, and no step straddles it.

When `resample` changes the state the step is started afresh (`made_jump`): an FSAL
solver would otherwise reuse the vector field of the value held before. A rejected
step is retried from the same state, so it takes the same sample.
"""

from __future__ import annotations

from typing import Callable

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp


class Resampled(diffrax.AbstractWrappedSolver):
    """`solver`, with `resample(t0, y0, args) -> y0` applied at the start of each step."""

    solver: diffrax.AbstractSolver
    resample: Callable = eqx.field(static=True)

    @property
    def term_structure(self):
        return self.solver.term_structure

    @property
    def interpolation_cls(self):  # pyright: ignore
        return self.solver.interpolation_cls

    @property
    def term_compatible_contr_kwargs(self):
        return self.solver.term_compatible_contr_kwargs

    @property
    def scan_kind(self):
        # diffrax's adjoints set a Runge-Kutta solver's scan kind for forward-mode autodiff
        # (`eqx.tree_at` on this attribute): it reaches the wrapped solver's field.
        return self.solver.scan_kind

    def order(self, terms):
        return self.solver.order(terms)

    def strong_order(self, terms):
        return self.solver.strong_order(terms)

    def error_order(self, terms):
        return self.solver.error_order(terms)

    def init(self, terms, t0, t1, y0, args):
        return self.solver.init(terms, t0, t1, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        y0_new = self.resample(t0, y0, args)
        changed = jnp.any(jnp.stack([jnp.any(a != b) for a, b in zip(jax.tree.leaves(y0_new), jax.tree.leaves(y0))]))
        return self.solver.step(terms, t0, t1, y0_new, args, solver_state, jnp.logical_or(made_jump, changed))

    def func(self, terms, t0, y0, args):
        return self.solver.func(terms, t0, y0, args)
