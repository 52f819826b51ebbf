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
jitter, which needs the trial point's Jacobian inside the search; optimistix's
Levenberg-Marquardt has a trust-region search on the cost alone, no per-iteration
step cap and no "stalled" outcome. The loop (`sysid.solvers.loop`) borrows its
split instead: a descent that makes the step on the problem's structure (here
`DenseNormal`, the dense normal equations; multiple shooting's block elimination
in `sysid.shooting.block_lm`) and one search with these rules.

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

from twfbip_jax.integration import program_cache

from sysid.solvers import loop
from sysid.solvers.loop import LAMBDA_MAX, LAMBDA_MIN, MAX_STEP, AbstractDescent  # noqa: F401 (re-exported)
from sysid.solvers.multistart import keep_best
from sysid.solvers.progress import Progress, as_progress
from sysid.problem.residuals import Problem, residuals_and_jacobian
from sysid.solvers.solution import SolverOutput
from sysid.solvers.status import Status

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


class DenseNormal(AbstractDescent):
    """The step on the dense normal equations `J^T J` of `linearise(z, args) -> (r, J, aux)`,
    with Marquardt's diagonal scaling (floored, so that a dead column stays solvable)."""

    fn: Callable[[Float[Array, " p"], Any], tuple[Float[Array, " M"], Float[Array, "M p"], PyTree]]

    def linearise(self, z, args):
        r, J, aux = self.fn(z, args)
        return (r, J), aux

    def cost(self, lin):
        return 0.5 * jnp.sum(lin[0] ** 2)

    def normal(self, lin):
        r, J = lin
        return J.T @ J, J.T @ r

    def step(self, H, damping):
        A, g = H
        d = jnp.diag(A)
        d = jnp.maximum(d, 1e-12 * jnp.max(d))
        return -jnp.linalg.solve(A + damping * jnp.diag(d), g)

    def predicted(self, lin, H, dz):
        A, g = H
        return -(g @ dz + 0.5 * dz @ A @ dz)

    def distance(self, lin, H, cost, n_samples):
        r, J = lin
        return _distance(J, r, cost, n_samples)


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


def _advance(linearise, state: loop.LoopState, first, args, n_samples, max_steps, tol) -> loop.LoopState:
    """Levenberg-Marquardt (`sysid.solvers.loop`) on the dense normal equations; every trial
    point costs one call of `linearise`, which gives residuals and Jacobian together."""
    return loop.run(DenseNormal(linearise), state, first, args, n_samples, max_steps, tol)


_advance_one = eqx.filter_jit(_advance)
_advance_many = eqx.filter_jit(eqx.filter_vmap(_advance, in_axes=(None, 0, None, None, None, None, None)))


def solve(
    linearise: Callable[[Float[Array, " p"], Any], tuple[Float[Array, " M"], Float[Array, "M p"], PyTree]],
    z0: Float[Array, "S p"], args: Any = None, *, n_samples: int, max_steps: int = 100, tol: float = 0.1,
    progress: bool | Progress = False, desc: str = "fit (Levenberg-Marquardt)", shapes: PyTree | None = None,
) -> Solution:
    """Levenberg-Marquardt from each row of `z0` (one row: a single start, several: one
    `vmap`ped batch), on `linearise(z, args) -> (residuals, Jacobian, aux)`.

    `n_samples`: how many residuals are data (masked ones excluded), for the
    residual variance of the stop. Converged: the Gauss-Newton step from the final
    point is shorter than `tol` standard errors. `aux` comes back at the final point.
    `shapes`: `jax.ShapeDtypeStruct`s of `((residuals, Jacobian), aux)` when known
    (saves a trace of `linearise`).
    """
    z0 = jnp.atleast_2d(jnp.asarray(z0, dtype=float))
    progress = as_progress(progress)
    descent = DenseNormal(linearise)
    # Runtime arrays, not Python numbers: another limit, tolerance or log does not recompile.
    n, tol_ = jnp.asarray(n_samples), jnp.asarray(tol, dtype=float)
    state, first = loop.initial(descent, z0[0], args, n, tol_, None, shapes)
    if z0.shape[0] == 1:
        def advance(st, f, limit):
            call = (linearise, st, f, args, n, limit, tol_)
            # A stored program (`program_cache`, on in the command line) skips the Python
            # tracing of the residuals' Jacobian in a new process: most of a second fit's time.
            stored = program_cache.cached_call("lm-advance", _advance, call, out_like=st, packages=("sysid",))
            return _advance_one(*call) if stored is None else stored
    else:
        state = jax.tree.map(lambda a: jnp.broadcast_to(a, (z0.shape[0],) + a.shape), state)
        state = eqx.tree_at(lambda st: st.x, state, z0)
        advance = lambda st, f, limit: _advance_many(linearise, st, f, args, n, limit, tol_)
    progress.start(max_steps, desc)
    try:
        s = loop.drive(advance, state, first, max_steps, progress)
    finally:
        progress.close()
    r, J = s.lin
    out = Solution(s.x, s.cost, s.steps, s.status, s.distance, r, J, s.aux)
    if z0.shape[0] == 1:
        out = jax.tree.map(lambda a: a[None], out)
    return out


def linearisation_shapes(problem: Problem) -> PyTree:
    """The shapes of `residuals_and_jacobian`'s `((r, J), simulated outputs)` for `problem`."""
    dtype = problem.experiments[0].measured.dtype
    f = lambda *shape: jax.ShapeDtypeStruct(shape, dtype)
    sims = [f(*d.measured.shape) for d in problem.experiments]
    M = sum(int(np.prod(d.measured.shape)) for d in problem.experiments)
    return (f(M), f(M, len(problem.free))), sims


def levenberg_marquardt(
    problem: Problem, z0: Float[np.ndarray, "S p"], *, max_steps: int = 100, tol: float = 0.1,
    progress: bool | Progress = False,
) -> SolverOutput:
    """The fit of `problem` from each row of `z0`; the best start is kept (`keep_best`)."""
    sol = jax.tree.map(np.asarray, solve(residuals_and_jacobian, z0, problem, n_samples=problem.n_samples,
                                         max_steps=max_steps, tol=tol, progress=progress,
                                         shapes=linearisation_shapes(problem)))
    messages = [
        (st is Status.CONVERGED, st.message(tol=tol, max_steps=max_steps, distance=float(d)))
        for st, d in zip(sol.statuses(), sol.distance)
    ]
    at = lambda k: (sol.r[k], sol.J[k], [x[k] for x in sol.aux])
    return keep_best("lm", sol.z, sol.cost, sol.steps, messages, at, sol.statuses())
