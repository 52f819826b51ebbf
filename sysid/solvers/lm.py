"""Levenberg-Marquardt with a statistical stop, in one compiled `while_loop`.

The residual vector and its Jacobian come together from one forward-mode pass
through the ODE solver (`jax.jacfwd` with the simulator's forward-mode adjoint):
with a handful of parameters and thousands of residuals, forward mode costs one
tangent per parameter and no backward pass.

Termination is statistical: stop when the Gauss-Newton step from the current point
is shorter than `tol` standard errors of the parameters (`gauss_newton_distance`).
A test on the change of the cost or of the residuals would not do: an adaptive ODE
solve jitters with its step sequence (measured: relative cost changes of 1e-3 for
parameter changes of 1e-14 at rtol 1e-6), far below the noise but above any useful
tolerance, while its projection on the Jacobian, which moves the estimate, is about
0.01 standard errors. Measured on the clamped six-parameter fit, optimistix's test
on the change of the residuals waits out that jitter for 42 iterations where 4
reach the optimum.

Why not an `optimistix.AbstractLeastSquaresSolver`: its `terminate` could host the
statistical stop, but the acceptance rule could not stay. A step is also accepted
when it shortens the Gauss-Newton step while raising the cost by less than the
jitter (see `_solve`), which needs the trial point's Jacobian inside the search;
optimistix's Levenberg-Marquardt has a trust-region search on the cost alone, no
per-iteration step cap and no "stalled" outcome. Rewriting those as a custom
search and descent would be more code than this loop, for the same iterations.

`solve` is generic (any `linearise(z, args) -> (r, J, aux)`; `ForwardJacobian`
builds one from a residual function); `levenberg_marquardt` is the fit of a
`Problem`. Each is compiled once per problem structure and shape: a new log of
the same shape, new noise, a new initial guess, another `max_steps` or `tol`, and
progress on or off reuse it.
"""

from __future__ import annotations

from typing import Any, Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int, PyTree

from sysid.solvers.multistart import keep_best
from sysid.solvers.progress import Progress, as_progress, lookup
from sysid.problem.residuals import Problem, residuals_and_jacobian
from sysid.solvers.solution import SolverOutput
from sysid.solvers.status import Status

LAMBDA_MIN, LAMBDA_MAX = 1e-10, 1e12
MAX_STEP = 3.0  # largest change of one z per iteration (a factor e^3 for log-parametrised values)
DEAD_COLUMN = 1e-8  # relative column norm of J below which a value is taken not to act at all


def _distance(J, r, cost, n_samples):
    """Gauss-Newton step length in standard errors: sqrt(g^T (J^T J)^+ g) / s, g = J^T r.

    Computed on unit-norm columns (the value does not depend on the scaling, the
    rank cut does not depend on units); directions the data do not see, and values
    the outputs do not depend on, are left out.
    """
    col = jnp.sqrt(jnp.sum(J**2, axis=0))
    alive = col > DEAD_COLUMN * jnp.max(col)
    Jn = jnp.where(alive, J / jnp.where(alive, col, 1.0), 0.0)
    lam, Q = jnp.linalg.eigh(Jn.T @ Jn)
    keep = lam > 1e-14 * jnp.max(lam)
    proj = Q.T @ (Jn.T @ r)
    quad = jnp.sum(jnp.where(keep, proj**2 / jnp.where(keep, lam, 1.0), 0.0))
    variance = 2 * cost / jnp.maximum(n_samples - jnp.sum(keep), 1)
    return jnp.sqrt(quad / jnp.maximum(variance, 1e-300))


def gauss_newton_distance(r: Float[np.ndarray, " M"], J: Float[np.ndarray, "M p"], n_samples: int) -> float:
    """The Gauss-Newton step from `(r, J)` in standard errors: the stop's measure, on the host."""
    cost = 0.5 * float(np.sum(r**2))
    return float(_distance(jnp.asarray(J), jnp.asarray(r), jnp.asarray(cost), n_samples))


class ForwardJacobian(eqx.Module):
    """`linearise` for `solve` from a residual function `fn(z, args) -> r`, by forward mode.

    A module rather than a closure: two of them around the same `fn` compare equal,
    so `solve` compiles once for both.
    """

    fn: Callable[[Float[Array, " p"], Any], Float[Array, " M"]]

    def __call__(self, z: Float[Array, " p"], args: Any):
        def value(zz):
            r = self.fn(zz, args)
            return r, r  # the residuals a second time, as aux: no extra pass for them

        J, r = jax.jacfwd(value, has_aux=True)(z)
        return r, J, None


class _State(eqx.Module):
    z: Float[Array, " p"]
    r: Float[Array, " M"]
    J: Float[Array, "M p"]
    aux: PyTree
    cost: Float[Array, ""]
    distance: Float[Array, ""]
    damping: Float[Array, ""]  # lambda
    growth: Float[Array, ""]  # Nielsen's nu: how fast lambda grows over rejected steps
    steps: Int[Array, ""]
    status: Int[Array, ""]


class Solution(eqx.Module):
    """The loop's final state, one row per start; `status` as `Status` values."""

    z: Float[Array, "S p"]
    cost: Float[Array, " S"]
    steps: Int[Array, " S"]
    status: Int[Array, " S"]
    distance: Float[Array, " S"]
    r: Float[Array, "S M"]
    J: Float[Array, "S M p"]
    aux: PyTree

    def statuses(self) -> list[Status]:
        return [Status(int(s)) for s in np.asarray(self.status)]

    def converged(self) -> Bool[np.ndarray, " S"]:
        return np.asarray(self.status) == Status.CONVERGED


def _report(key, step, cost, distance):
    # Host side of the progress callback; under vmap (multi-start) it may see one
    # start's values or all of them, so take the furthest step and the best figures.
    progress = lookup(key)
    if progress is not None:
        progress.show(int(np.max(step)), f"cost {float(np.min(cost)):.6g}, Gauss-Newton step "
                                         f"{float(np.min(distance)):.3g} stderr")


def _solve(linearise, z0, args, n_samples, max_steps, tol, progress_key) -> Solution:
    """Levenberg-Marquardt with Marquardt's diagonal scaling and Nielsen's damping update.

    Every trial point costs one call of `linearise`, which gives residuals and
    Jacobian together.
    """

    def evaluate(z):
        r, J, aux = linearise(z, args)
        cost = 0.5 * jnp.sum(r**2)
        ok = jnp.isfinite(cost) & jnp.all(jnp.isfinite(J))
        return r, J, aux, jnp.where(ok, cost, jnp.inf)

    r, J, aux, cost = evaluate(z0)
    dist = _distance(J, r, cost, n_samples)
    status = jnp.where(jnp.isfinite(cost), jnp.where(dist < tol, Status.CONVERGED, Status.RUNNING), Status.FAILED)
    init = _State(z0, r, J, aux, cost, dist, jnp.asarray(1e-3), jnp.asarray(2.0), jnp.asarray(0), status)

    def body(s: _State) -> _State:
        A = s.J.T @ s.J
        g = s.J.T @ s.r
        d = jnp.diag(A)
        d = jnp.maximum(d, 1e-12 * jnp.max(d))
        step = -jnp.linalg.solve(A + s.damping * jnp.diag(d), g)
        # A value the outputs barely depend on (a damping ratio before anything
        # moves) would get an unbounded step and saturate its transform for good.
        step = step * jnp.minimum(1.0, MAX_STEP / jnp.max(jnp.abs(step)))
        z_new = s.z + step
        r_new, J_new, aux_new, cost_new = evaluate(z_new)
        dist_new = _distance(J_new, r_new, cost_new, n_samples)
        predicted = -(g @ step + 0.5 * step @ A @ step)
        rho = (s.cost - cost_new) / jnp.maximum(predicted, 1e-300)
        # Near the optimum the predicted decrease falls below the cost's jitter and
        # rho is noise; a step that shortens the Gauss-Newton step while raising the
        # cost by less than what one standard error would (s^2 / 2) is taken too.
        variance = 2 * s.cost / jnp.maximum(n_samples - s.z.shape[0], 1)
        closer = (dist_new < s.distance) & (cost_new < s.cost + 0.5 * variance)
        accept = jnp.isfinite(cost_new) & ((rho > 1e-4) | closer)
        damping = jnp.where(accept, s.damping * jnp.maximum(1 / 3, 1 - (2 * rho - 1) ** 3), s.damping * s.growth)
        damping = jnp.clip(damping, LAMBDA_MIN, LAMBDA_MAX)
        growth = jnp.where(accept, 2.0, 2 * s.growth)
        z, r, J, aux, cost, dist = jax.tree.map(
            lambda new, old: jnp.where(accept, new, old),
            (z_new, r_new, J_new, aux_new, cost_new, dist_new), (s.z, s.r, s.J, s.aux, s.cost, s.distance),
        )
        steps = s.steps + 1
        jax.debug.callback(_report, progress_key, steps, cost, dist)
        status = jnp.where(
            dist < tol, Status.CONVERGED,
            jnp.where(steps >= max_steps, Status.MAX_STEPS,
                      jnp.where(~accept & (s.damping >= LAMBDA_MAX), Status.STALLED, Status.RUNNING)),
        )
        return _State(z, r, J, aux, cost, dist, damping, growth, steps, status)

    s = jax.lax.while_loop(lambda s: s.status == Status.RUNNING, body, init)
    return Solution(s.z, s.cost, s.steps, s.status, s.distance, s.r, s.J, s.aux)


_solve_one = eqx.filter_jit(_solve)
_solve_many = eqx.filter_jit(eqx.filter_vmap(_solve, in_axes=(None, 0, None, None, None, None, None)))


def solve(
    linearise: Callable[[Float[Array, " p"], Any], tuple[Float[Array, " M"], Float[Array, "M p"], PyTree]],
    z0: Float[Array, "S p"], args: Any = None, *, n_samples: int, max_steps: int = 100, tol: float = 0.1,
    progress: bool | Progress = False, desc: str = "fit (Levenberg-Marquardt)",
) -> Solution:
    """Levenberg-Marquardt from each row of `z0` (one row: a single start, several: one
    `vmap`ped batch), on `linearise(z, args) -> (residuals, Jacobian, aux)`.

    `n_samples`: how many residuals are data (masked ones excluded), for the
    residual variance of the stop. Converged: the Gauss-Newton step from the final
    point is shorter than `tol` standard errors. `aux` comes back at the final point.
    """
    z0 = jnp.atleast_2d(jnp.asarray(z0, dtype=float))
    progress = as_progress(progress)
    progress.start(max_steps, desc)
    try:
        # Runtime arrays, not Python numbers: another limit, tolerance or progress
        # object does not recompile.
        run = _solve_one if z0.shape[0] == 1 else _solve_many
        z_in = z0[0] if z0.shape[0] == 1 else z0
        out = run(linearise, z_in, args, jnp.asarray(n_samples), jnp.asarray(max_steps), jnp.asarray(tol, dtype=float),
                  progress.key)
        out = jax.block_until_ready(out)
    finally:
        progress.close()
    if z0.shape[0] == 1:
        out = jax.tree.map(lambda a: a[None], out)
    return out


def levenberg_marquardt(
    problem: Problem, z0: Float[np.ndarray, "S p"], *, max_steps: int = 100, tol: float = 0.1,
    progress: bool | Progress = False,
) -> SolverOutput:
    """The fit of `problem` from each row of `z0`; the best start is kept (`keep_best`)."""
    sol = jax.tree.map(np.asarray, solve(residuals_and_jacobian, z0, problem, n_samples=problem.n_samples,
                                         max_steps=max_steps, tol=tol, progress=progress))
    messages = [
        (st is Status.CONVERGED, st.message(tol=tol, max_steps=max_steps, distance=float(d)))
        for st, d in zip(sol.statuses(), sol.distance)
    ]
    at = lambda k: (sol.r[k], sol.J[k], [x[k] for x in sol.aux])
    return keep_best("lm", sol.z, sol.cost, sol.steps, messages, at, sol.statuses())
