"""Adam (optax) on the sum of squares, gradients by reverse mode through the ODE solver.

For problems with many free elements, where a dense forward-mode Jacobian per
iteration is too dear. The loop runs in compiled chunks of steps (`lax.scan`) with
a host check between them: stop when the chunk's mean iterate stops moving. Whether
it converged is then judged as for Levenberg-Marquardt, by the Gauss-Newton step
from the final point in standard errors (one Jacobian, needed for the uncertainties
anyway). Several starts run as one `vmap`ped batch; `keep_best` picks one.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float, PyTree

from sysid.solvers.lm import gauss_newton_distance
from sysid.solvers.multistart import keep_best
from sysid.solvers.progress import Progress, as_progress
from sysid.problem.residuals import Problem, residual_jacobian
from sysid.solvers.solution import SolverOutput
from sysid.solvers.status import Status


def _cost(z: Float[Array, " p"], problem: Problem) -> Float[Array, ""]:
    # A gradient: reverse mode through the ODE solver.
    r = problem.residuals(z, diffrax.RecursiveCheckpointAdjoint())
    return 0.5 * jnp.sum(r**2)


def _chunk(
    z: Float[Array, " p"], opt_state: PyTree, t: Float[Array, ""], problem: Problem,
    learning_rate: Float[Array, ""], total_steps: Float[Array, ""], n_steps: int,
) -> tuple[Float[Array, " p"], PyTree, Float[Array, ""], Float[Array, " p"], Float[Array, " n"]]:
    """`n_steps` Adam steps from `z`: the last iterate, the state, the step count, the
    chunk's mean iterate and the cost at every step."""
    # Adam with unit rate, scaled by an exponential decay to 1 % of `learning_rate`
    # over `total_steps`: the iterate settles instead of hovering at the rate's scale.
    optimizer = optax.adam(1.0)

    def body(carry, _):
        z, state, t, z_sum = carry
        c, g = jax.value_and_grad(_cost)(z, problem)
        g = jnp.where(jnp.isfinite(g), g, 0.0)
        updates, state = optimizer.update(g, state, z)
        rate = learning_rate * 0.01 ** (t / total_steps)
        z = z + rate * updates
        return (z, state, t + 1, z_sum + z), c

    (z, opt_state, t, z_sum), costs = jax.lax.scan(body, (z, opt_state, t, jnp.zeros_like(z)), None, length=n_steps)
    # The chunk's mean iterate (Polyak averaging) is the estimate: the cost itself
    # jitters with the ODE steps and cannot pick the best iterate.
    return z, opt_state, t, z_sum / n_steps, costs


_chunks = eqx.filter_jit(eqx.filter_vmap(_chunk, in_axes=(0, 0, 0, None, None, None, None)))


def adam(
    problem: Problem, z0: Float[np.ndarray, "S p"], *, learning_rate: float = 0.02, max_steps: int = 1000,
    atol: float = 1e-4, chunk: int = 50, tol: float = 0.1, progress: bool | Progress = False,
) -> SolverOutput:
    """Adam from each row of `z0`.

    Runs in chunks of `chunk` steps; stops when the mean iterate of a chunk moves by
    less than `atol` (rms, in `z`) from the previous chunk's, or after `max_steps`.
    Converged: the mean iterate settled and the Gauss-Newton step from it is below
    `tol` standard errors.
    """
    z = jnp.atleast_2d(jnp.asarray(z0, dtype=float))
    S = z.shape[0]
    state = jax.vmap(optax.adam(1.0).init)(z)
    t = jnp.zeros(S)
    n_chunks = max(1, -(-int(max_steps) // chunk))
    total = jnp.asarray(float(n_chunks * chunk))
    previous = None
    moved = np.full(S, np.inf)
    progress = as_progress(progress)
    progress.start(n_chunks * chunk, "fit (Adam)")
    try:
        for i in range(n_chunks):
            z, state, t, mean, costs = _chunks(z, state, t, problem, jnp.asarray(learning_rate), total, int(chunk))
            mean = np.asarray(mean)
            if previous is not None:
                moved = np.sqrt(np.mean((mean - previous) ** 2, axis=1))
            previous = mean
            progress.show((i + 1) * chunk, f"cost {float(np.min(np.asarray(costs)[:, -1])):.6g}")
            if np.all(moved < atol):
                break
    finally:
        progress.close()
    steps = int(np.asarray(t)[0])
    m = problem.n_samples
    evaluated = [jax.tree.map(np.asarray, residual_jacobian(jnp.asarray(previous[k]), problem)) for k in range(S)]
    cost = np.array([0.5 * float(np.sum(e[0] ** 2)) for e in evaluated])
    distances = [gauss_newton_distance(evaluated[k][0], evaluated[k][1], m) for k in range(S)]
    messages = [_message(moved[k] < atol, distances[k], tol, steps) for k in range(S)]
    statuses = [_status(moved[k] < atol, distances[k], tol, cost[k]) for k in range(S)]
    return keep_best("adam", previous, cost, np.full(S, steps), messages, lambda k: evaluated[k], statuses)


def _status(settled: bool, distance: float, tol: float, cost: float) -> Status:
    """Adam's outcome in `Status` terms: settled away from the optimum is a stall."""
    if not np.isfinite(cost):
        return Status.FAILED
    if settled:
        return Status.CONVERGED if distance < tol else Status.STALLED
    return Status.MAX_STEPS


def _message(settled: bool, distance: float, tol: float, steps: int) -> tuple[bool, str]:
    """(converged, why Adam stopped)."""
    if settled and distance < tol:
        return True, f"converged: the mean iterate settled and the Gauss-Newton step is {distance:.2g} standard errors"
    if settled:
        return False, (f"Adam settled {distance:.3g} standard errors from the Gauss-Newton optimum (limit {tol:g}); "
                       "use the Levenberg-Marquardt solver or more steps")
    return False, f"max_steps = {steps} reached before the iterate settled (Gauss-Newton step {distance:.3g} standard errors)"
