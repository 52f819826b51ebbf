"""Fixed steps that meet input jumps without a step across them (`StepToJumps`).

`options.step_grid` puts every jump time `t_j` of a held input on the grid twice: the
float just below it, so that the step ending there sees the value before the jump,
and `t_j` itself, where the next step starts with the value after it. Stepped to
with `diffrax.StepTo`, the one-ulp interval between the two is a step of its own:
a full solver step (six vector-field evaluations for Tsit5) that moves the state by
nothing. On a balancing log (a 200 Hz controller logged at 1 kHz) that is 99 of 599
steps per 0.5 s segment, 14 % of a multiple-shooting fit's work.

`StepToJumps` steps to the same times but jumps over such a one-ulp interval, as
`diffrax.ClipStepSizeController` does for adaptive steps: the step ends just below
`t_j`, the next starts at `t_j`, and `made_jump` tells the solver to evaluate its
first stage afresh (one evaluation instead of a step; FSAL would carry the
pre-jump value otherwise). The state is carried across the ulp unchanged, an error
of order `ulp * |dy/dt|`, round-off.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Real

# Two grid times this close (relative to the time) are one jump: the grid's float below
# the jump and the jump itself. Some ulps of slack for grids shifted by a start time.
JUMP_GAP_ULPS = 16


class StepToJumps(diffrax.AbstractStepSizeController):
    """`diffrax.StepTo(ts)`, skipping the one-ulp steps that `step_grid` leaves at jumps.

    Not a subclass of `StepTo`: diffrax counts a `StepTo`'s steps (`len(ts) - 1`) to
    decide when it is done, and this controller takes fewer.
    """

    ts: Real[Array, " times"] = eqx.field(converter=jnp.asarray)

    def wrap(self, direction):
        return type(self)(ts=diffrax.StepTo(ts=self.ts).wrap(direction).ts)

    def init(self, terms, t0, t1, y0, dt0, args, func, error_order):
        # StepTo's checks (dt0 None, ts from t0 to t1) and its first step.
        return diffrax.StepTo(ts=self.ts).init(terms, t0, t1, y0, dt0, args, func, error_order)

    def _is_jump(self, t_end, index):
        t_next = self.ts[jnp.minimum(index, self.ts.shape[0] - 1)]
        gap = JUMP_GAP_ULPS * jnp.finfo(self.ts.dtype).eps * jnp.maximum(jnp.abs(t_end), 1.0)
        return (index < self.ts.shape[0] - 1) & (t_next - t_end <= gap)

    def adapt_step_size(self, t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state):
        del t0, y0, y1_candidate, args, y_error, error_order
        index = controller_state  # of the next grid time after t1
        jump = self._is_jump(t1, index)
        next_t0 = jnp.where(jump, self.ts[index], t1)
        index = jnp.where(jump, index + 1, index)
        return True, next_t0, self.ts[jnp.minimum(index, self.ts.shape[0] - 1)], jump, index + 1, diffrax.RESULTS.successful
