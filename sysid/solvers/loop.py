"""The Levenberg-Marquardt loop, written once: acceptance, damping, termination and progress.

What differs between problems is how a step is made on their structure: the dense
normal equations of single shooting (`sysid.solvers.lm.DenseNormal`) or the
block-eliminated ones of multiple shooting (`sysid.shooting.block_lm.BlockElimination`).
As optimistix splits a least-squares solver into a descent and a search, an
`AbstractDescent` makes the step and measures it; `run` is the search: one
compiled `while_loop` that tries the damped step, accepts or rejects it, updates
the damping and stops. The rules (why each is so: `sysid.solvers.lm`'s docstring):

- the step is Marquardt's (damping times the normal matrix's diagonal), capped so
  that no unknown moves by more than `MAX_STEP` per iteration;
- a step is accepted when the cost falls by more than 1e-4 of the predicted
  decrease, or when it shortens the Gauss-Newton step while raising the cost by
  less than half a residual variance (the ODE solve's jitter near the optimum);
- the damping follows Nielsen's update;
- converged: the Gauss-Newton step is below `tol` standard errors; stalled: a
  rejected step at the damping's upper limit; `MAX_STEPS`; `FAILED` when the start
  point does not evaluate.

The start point is evaluated inside the loop, by a first pass that takes no step and
counts none: `linearise` is traced once (an evaluation before the loop would compile
the Jacobian through the ODE solver a second time). A caller that already holds the
start point's linearisation (a continuation round) passes it as `start` and the
first pass is skipped: a runtime flag, so both share one compile.

The compiled loop holds no host callback, so that the persistent compilation cache
can store it (JAX does not store a program that calls back to the host) and a second
process fits without compiling. Progress is shown from the host instead: `drive`
calls the compiled loop with a step limit one above the steps taken, shows the
figures, and calls it again with the state it returned, until the loop stops for a
reason of its own or the caller's `max_steps`. A call costs a dispatch (well under a
millisecond); an iteration costs a Jacobian through the simulator.
"""

from __future__ import annotations

import abc
from typing import Any, Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int, PyTree

from sysid.solvers.progress import Progress
from sysid.solvers.status import Status

LAMBDA_MIN, LAMBDA_MAX = 1e-10, 1e12
INITIAL_DAMPING = 1e-3
MAX_STEP = 3.0  # largest change of one unknown per iteration (a factor e^3 for log-parametrised values)


class AbstractDescent(eqx.Module):
    """How a problem is linearised and a damped Gauss-Newton step made on its structure.

    `x` (the unknowns) and the step are pytrees of the same structure; `lin` is what
    `linearise` returns besides `aux` (residuals and Jacobian, in whatever layout),
    `H` the normal equations in that layout.
    """

    @abc.abstractmethod
    def linearise(self, x: PyTree, args: Any) -> tuple[PyTree, PyTree]:
        """`(lin, aux)` at `x`: the residuals and Jacobian, and what else the caller wants there."""

    @abc.abstractmethod
    def cost(self, lin: PyTree) -> Float[Array, ""]:
        """`0.5 |r|^2`."""

    @abc.abstractmethod
    def normal(self, lin: PyTree) -> PyTree:
        """`J^T J` and `J^T r`."""

    @abc.abstractmethod
    def step(self, H: PyTree, damping: Float[Array, ""]) -> PyTree:
        """The damped step solving `(J^T J + damping diag(J^T J)) dx = -J^T r`."""

    @abc.abstractmethod
    def predicted(self, lin: PyTree, H: PyTree, dx: PyTree) -> Float[Array, ""]:
        """The decrease of the cost the linear model predicts for `dx`."""

    @abc.abstractmethod
    def distance(self, lin: PyTree, H: PyTree, cost: Float[Array, ""], n_samples: Int[Array, ""]) -> Float[Array, ""]:
        """The Gauss-Newton step in standard errors: the stop's measure."""


class LoopState(eqx.Module):
    x: PyTree
    lin: PyTree
    aux: PyTree
    cost: Float[Array, ""]
    distance: Float[Array, ""]
    damping: Float[Array, ""]  # lambda
    growth: Float[Array, ""]  # Nielsen's nu: how fast lambda grows over rejected steps
    steps: Int[Array, ""]
    status: Int[Array, ""]


def _size(x: PyTree) -> int:
    return sum(int(np.size(leaf)) for leaf in jax.tree.leaves(x))


def _initial(descent: AbstractDescent, x0: PyTree, args: Any, n_samples, tol,
             start: tuple[PyTree, PyTree, Any] | None = None, shapes: PyTree | None = None,
             damping=INITIAL_DAMPING) -> tuple[LoopState, Any]:
    """The loop's state before its first pass at `x0`, and the `first` flag for `run`.

    `start`: `(lin, aux, given)` at `x0` when known (`given` a runtime flag); None
    builds a placeholder and the first pass evaluates the start point. `shapes`: the
    `jax.ShapeDtypeStruct`s of `descent.linearise`'s `(lin, aux)` when the caller knows
    them (else they are traced: for an ODE model, seconds of Python). `damping`: the first
    step's; pass it as an array to vary it without another compile."""
    if start is None:
        shapes = jax.eval_shape(descent.linearise, x0, args) if shapes is None else shapes
        lin0, aux0 = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
        given = jnp.asarray(False)
    else:
        lin0, aux0, given = start
        given = jnp.asarray(given)
    cost0 = jnp.where(given, descent.cost(lin0), jnp.inf)
    dist0 = jnp.where(given, descent.distance(lin0, descent.normal(lin0), cost0, n_samples), jnp.inf)
    status0 = jnp.where(given & (dist0 < tol), Status.CONVERGED, Status.RUNNING)
    # Strong dtypes, as the loop returns them: a weakly typed scalar in the first call's
    # state would compile the loop a second time for the calls after it.
    real = jnp.result_type(float)
    state = LoopState(x0, lin0, aux0, cost0, dist0, jnp.asarray(damping, real), jnp.asarray(2.0, real),
                      jnp.asarray(0, jnp.result_type(int)), jnp.asarray(status0, jnp.result_type(int)))
    return state, ~given


# Compiled (a small program), so that the placeholder's shapes are traced once per structure.
initial = eqx.filter_jit(_initial)


def run(descent: AbstractDescent, state: LoopState, first, args: Any, n_samples, max_steps, tol) -> LoopState:
    """Levenberg-Marquardt from `state` (traceable; the callers compile it) until it converges,
    stalls, fails or has taken `max_steps` steps in all. `first`: whether the first pass
    evaluates the start point (`initial`'s flag) rather than taking a step."""
    dof = n_samples - _size(state.x)

    def evaluate(x):
        lin, aux = descent.linearise(x, args)
        cost = descent.cost(lin)
        finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree.leaves(lin)]))
        return lin, aux, jnp.where(jnp.isfinite(cost) & finite, cost, jnp.inf)

    def body(carry):
        st, first = carry
        H = descent.normal(st.lin)
        dx = descent.step(H, st.damping)
        big = jnp.max(jnp.stack([jnp.max(jnp.abs(leaf)) for leaf in jax.tree.leaves(dx)]))
        # A value the outputs barely depend on (a damping ratio before anything
        # moves) would get an unbounded step and saturate its transform for good.
        cap = jnp.minimum(1.0, MAX_STEP / big)
        dx = jax.tree.map(lambda d: jnp.where(first, 0.0, d * cap), dx)
        x_new = jax.tree.map(jnp.add, st.x, dx)
        lin_new, aux_new, cost_new = evaluate(x_new)
        dist_new = descent.distance(lin_new, descent.normal(lin_new), cost_new, n_samples)
        rho = (st.cost - cost_new) / jnp.maximum(descent.predicted(st.lin, H, dx), 1e-300)
        # Near the optimum the predicted decrease falls below the cost's jitter and
        # rho is noise; a step that shortens the Gauss-Newton step while raising the
        # cost by less than what one standard error would (s^2 / 2) is taken too.
        variance = 2 * st.cost / jnp.maximum(dof, 1)
        closer = (dist_new < st.distance) & (cost_new < st.cost + 0.5 * variance)
        accept = first | (jnp.isfinite(cost_new) & ((rho > 1e-4) | closer))
        damping = jnp.where(accept, st.damping * jnp.maximum(1 / 3, 1 - (2 * rho - 1) ** 3), st.damping * st.growth)
        damping = jnp.where(first, st.damping, jnp.clip(damping, LAMBDA_MIN, LAMBDA_MAX))
        growth = jnp.where(first, st.growth, jnp.where(accept, 2.0, 2 * st.growth))
        x, lin, aux, cost, dist = jax.tree.map(
            lambda new, old: jnp.where(accept, new, old),
            (x_new, lin_new, aux_new, cost_new, dist_new), (st.x, st.lin, st.aux, st.cost, st.distance),
        )
        steps = st.steps + jnp.where(first, 0, 1)
        start_status = jnp.where(jnp.isfinite(cost), jnp.where(dist < tol, Status.CONVERGED, Status.RUNNING),
                                 Status.FAILED)
        status = jnp.where(
            dist < tol, Status.CONVERGED,
            jnp.where(steps >= max_steps, Status.MAX_STEPS,
                      jnp.where(~accept & (st.damping >= LAMBDA_MAX), Status.STALLED, Status.RUNNING)),
        )
        status = jnp.where(first, start_status, status)
        return LoopState(x, lin, aux, cost, dist, damping, growth, steps, status), jnp.asarray(False)

    st, _ = jax.lax.while_loop(lambda c: c[0].status == Status.RUNNING, body, (state, jnp.asarray(first)))
    return st


def drive(advance: Callable[[LoopState, Any, Any], LoopState], state: LoopState, first, max_steps: int,
          progress: Progress) -> LoopState:
    """Run the compiled `advance(state, first, limit) -> state` (`run` under `jit`, one row
    per start under `vmap`) one step at a time to `max_steps`, showing each step's figures.

    Between calls, a start that stopped only at the limit of the call goes on; one that
    converged, stalled or failed stays as it is (the compiled loop leaves it)."""
    while True:
        limit = min(int(np.max(np.asarray(state.steps))) + 1, max_steps)
        state = jax.block_until_ready(advance(state, first, jnp.asarray(limit)))
        first = jnp.asarray(False)  # an array, as the first call's flag: the same compiled call
        steps, status = np.asarray(state.steps), np.asarray(state.status)
        if int(np.max(steps)) > 0:
            progress.show(int(np.max(steps)), f"cost {float(np.min(np.asarray(state.cost))):.6g}, Gauss-Newton step "
                                              f"{float(np.min(np.asarray(state.distance))):.3g} stderr")
        paused = (status == Status.MAX_STEPS) & (steps < max_steps)
        if not np.any(paused):
            return state
        state = eqx.tree_at(lambda s: s.status, state, jnp.asarray(np.where(paused, Status.RUNNING, status), status.dtype))
