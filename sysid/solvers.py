"""Solvers of the fit: Levenberg-Marquardt (default), Adam, and multi-start batches.

Levenberg-Marquardt works on the residual vector with its Jacobian by forward-mode
autodiff through the ODE solver (`jax.jacfwd` with the simulator's forward-mode
adjoint): with a handful of parameters and thousands of residuals, forward mode
costs one tangent per parameter and no backward pass. It is written here, in JAX
(one compiled `while_loop`), rather than taken from optimistix, because its
termination must be statistical (see `_lm_core`): optimistix's test on the change
of the residuals waits out the jitter of an adaptive ODE solve (measured on the
clamped six-parameter fit: 42 iterations where 4 reach the optimum). Adam (optax)
minimises the sum of squares with reverse-mode gradients, for problems with many
free elements where a dense Jacobian is too dear. Multi-start runs several initial
guesses as one `vmap`ped batch through the same compiled solver and keeps the best.

Each solver function is compiled once per problem structure and shape; a new log of
the same shape, new noise or a new initial guess reuses it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float
from tqdm.auto import tqdm

from .residuals import Problem, residual_jacobian, residuals_and_jacobian

SOLVERS = ("lm", "adam")


@dataclass(frozen=True, eq=False)
class SolverOutput:
    """Where a solver stopped: `z` (the optimiser's coordinates), `cost = 0.5 sum r^2`,
    `iterations`, `converged` and why it stopped (`message`); the residuals `r`, their
    Jacobian `J` in `z` and the simulated outputs there (one `(K, m)` array per log);
    `start_costs`: the final cost of every start of a multi-start run, `best_start`
    the one kept."""

    solver: str
    z: Float[np.ndarray, " p"]
    cost: float
    iterations: int
    converged: bool
    message: str
    r: Float[np.ndarray, " M"]
    J: Float[np.ndarray, "M p"]
    simulated: list
    start_costs: list[float] = field(default_factory=list)
    best_start: int = 0


# --- progress: a host callback from inside the compiled solver ------------------------

_BAR: list = []


def _report(step, cost, distance):
    # Always compiled in; a no-op unless a progress bar is open, so that progress on
    # or off does not compile twice. Under vmap (multi-start) values come batched.
    if _BAR:
        bar = _BAR[-1]
        bar.n = int(np.max(step))
        bar.set_postfix_str(f"cost {float(np.min(cost)):.6g}, Gauss-Newton step {float(np.min(distance)):.3g} stderr", refresh=False)
        bar.refresh()


# --- Levenberg-Marquardt ----------------------------------------------------------------

RUNNING, CONVERGED, MAX_STEPS, STALLED, FAILED = 0, 1, 2, 3, 4
LM_MESSAGES = {
    CONVERGED: "converged: the Gauss-Newton step from the estimate is below {tol:g} standard errors",
    MAX_STEPS: "max_steps = {max_steps} reached before converging",
    STALLED: "stalled: no step lowers the cost (damping at its limit) while the Gauss-Newton step is still "
             "above {tol:g} standard errors",
    FAILED: "the simulation fails at the initial guess (non-finite outputs): check the inputs, --set values and --init",
}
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


def _lm_core(z0, problem: Problem, max_steps, tol):
    """Levenberg-Marquardt with Marquardt's diagonal scaling and Nielsen's damping update.

    Every trial point costs one forward-mode pass that gives residuals and Jacobian
    together. Termination is statistical: stop when the Gauss-Newton step from the
    current point is shorter than `tol` standard errors of the parameters. A test on
    the change of the cost or of the residuals would not do: an adaptive ODE solve
    jitters with its step sequence (measured: relative cost changes of 1e-3 for
    parameter changes of 1e-14 at rtol 1e-6), far below the noise but above any
    useful tolerance, while its projection on the Jacobian, which moves the
    estimate, is about 0.01 standard errors.
    """
    n_samples = sum(jnp.sum(d.mask) for d in problem.experiments)

    def evaluate(z):
        r, J, _ = residuals_and_jacobian(z, problem)
        cost = 0.5 * jnp.sum(r**2)
        ok = jnp.isfinite(cost) & jnp.all(jnp.isfinite(J))
        return r, J, jnp.where(ok, cost, jnp.inf)

    r, J, cost = evaluate(z0)
    dist = _distance(J, r, cost, n_samples)
    status = jnp.where(jnp.isfinite(cost), jnp.where(dist < tol, CONVERGED, RUNNING), FAILED)
    init = (z0, r, J, cost, dist, jnp.asarray(1e-3), jnp.asarray(2.0), jnp.asarray(0), status)

    def cond(state):
        return state[-1] == RUNNING

    def body(state):
        z, r, J, cost, dist, lam, nu, it, _ = state
        A = J.T @ J
        g = J.T @ r
        d = jnp.diag(A)
        d = jnp.maximum(d, 1e-12 * jnp.max(d))
        step = -jnp.linalg.solve(A + lam * jnp.diag(d), g)
        # A value the outputs barely depend on (a damping ratio before anything
        # moves) would get an unbounded step and saturate its transform for good.
        step = step * jnp.minimum(1.0, MAX_STEP / jnp.max(jnp.abs(step)))
        z_new = z + step
        r_new, J_new, cost_new = evaluate(z_new)
        dist_new = _distance(J_new, r_new, cost_new, n_samples)
        predicted = -(g @ step + 0.5 * step @ A @ step)
        rho = (cost - cost_new) / jnp.maximum(predicted, 1e-300)
        # Near the optimum the predicted decrease falls below the cost's jitter and
        # rho is noise; a step that shortens the Gauss-Newton step while raising the
        # cost by less than what one standard error would (s^2 / 2) is taken too.
        variance = 2 * cost / jnp.maximum(n_samples - z.shape[0], 1)
        closer = (dist_new < dist) & (cost_new < cost + 0.5 * variance)
        accept = jnp.isfinite(cost_new) & ((rho > 1e-4) | closer)
        lam_new = jnp.where(accept, lam * jnp.maximum(1 / 3, 1 - (2 * rho - 1) ** 3), lam * nu)
        lam_new = jnp.clip(lam_new, LAMBDA_MIN, LAMBDA_MAX)
        nu_new = jnp.where(accept, 2.0, 2 * nu)
        pick = lambda a, b: jnp.where(accept, a, b)
        z, r, J, cost = pick(z_new, z), pick(r_new, r), pick(J_new, J), pick(cost_new, cost)
        dist = jnp.where(accept, dist_new, dist)
        it = it + 1
        jax.debug.callback(_report, it, cost, dist)
        status = jnp.where(
            dist < tol, CONVERGED,
            jnp.where(it >= max_steps, MAX_STEPS, jnp.where(~accept & (lam >= LAMBDA_MAX), STALLED, RUNNING)),
        )
        return (z, r, J, cost, dist, lam_new, nu_new, it, status)

    z, r, J, cost, dist, _, _, it, status = jax.lax.while_loop(cond, body, init)
    sims = problem.simulate_outputs(z, "forward")
    return z, cost, it, status, dist, r, J, sims


_lm_single = eqx.filter_jit(_lm_core)
_lm_batch = eqx.filter_jit(eqx.filter_vmap(_lm_core, in_axes=(0, None, None, None)))


def levenberg_marquardt(
    problem: Problem, z0: Float[np.ndarray, "S p"], *, max_steps: int = 100, tol: float = 0.1,
    progress: bool = False,
) -> SolverOutput:
    """Levenberg-Marquardt from each row of `z0` (one row: a single start).

    Converged: the Gauss-Newton step from the final point is shorter than `tol`
    standard errors (the estimate is that close to the optimum of the local model).
    """
    z0 = jnp.atleast_2d(jnp.asarray(z0, dtype=float))
    # Runtime arrays, not Python numbers: another limit or tolerance does not recompile.
    args = (problem, jnp.asarray(max_steps), jnp.asarray(tol, dtype=float))
    if z0.shape[0] == 1:
        if progress:
            _BAR.append(tqdm(total=max_steps, desc="fit (Levenberg-Marquardt)", unit="step", leave=False))
        try:
            out = jax.block_until_ready(_lm_single(z0[0], *args))
        finally:
            if progress:
                _BAR.pop().close()
        out = jax.tree_util.tree_map(lambda a: np.asarray(a)[None], out)
    else:
        out = jax.tree_util.tree_map(np.asarray, _lm_batch(z0, *args))
    z, cost, steps, status, dist, r, J, sims = out
    messages = []
    for st, d in zip(status, dist):
        text = LM_MESSAGES[int(st)].format(tol=tol, max_steps=max_steps)
        if int(st) in (MAX_STEPS, STALLED):
            text += f" (Gauss-Newton step {float(d):.3g} standard errors)"
        elif int(st) == CONVERGED:
            text += f" ({float(d):.2g})"
        messages.append((int(st) == CONVERGED, text))
    at = lambda k: (r[k], J[k], [x[k] for x in sims])
    return _pick("lm", z, cost, steps, messages, at)


# --- Adam on the sum of squares, reverse mode -------------------------------------------

def _cost(z, problem: Problem):
    r = problem.residuals(z, "recursive")
    return 0.5 * jnp.sum(r**2)


def _adam_chunk_core(z, opt_state, t, problem: Problem, learning_rate, total_steps, n_steps: int):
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


_adam_batch = eqx.filter_jit(eqx.filter_vmap(_adam_chunk_core, in_axes=(0, 0, 0, None, None, None, None)))


def adam(
    problem: Problem, z0: Float[np.ndarray, "S p"], *, learning_rate: float = 0.02, max_steps: int = 1000,
    atol: float = 1e-4, chunk: int = 50, tol: float = 0.1, progress: bool = False,
) -> SolverOutput:
    """Adam from each row of `z0`, gradients by reverse mode through the ODE solver.

    Runs in chunks of `chunk` steps; stops when the mean iterate of a chunk moves by
    less than `atol` (rms, in `z`) from the previous chunk's, or after `max_steps`.
    As for Levenberg-Marquardt, converged means the Gauss-Newton step from the
    final point (computed once, for the uncertainties) is below `tol` standard errors.
    """
    z = jnp.atleast_2d(jnp.asarray(z0, dtype=float))
    S = z.shape[0]
    state = jax.vmap(optax.adam(1.0).init)(z)
    t = jnp.zeros(S)
    n_chunks = max(1, -(-int(max_steps) // chunk))
    total = jnp.asarray(float(n_chunks * chunk))
    previous = None
    moved = np.full(S, np.inf)
    bar = tqdm(total=n_chunks * chunk, desc="fit (Adam)", unit="step", leave=False, disable=not progress)
    try:
        for _ in range(n_chunks):
            z, state, t, mean, costs = _adam_batch(z, state, t, problem, jnp.asarray(learning_rate), total, int(chunk))
            mean = np.asarray(mean)
            if previous is not None:
                moved = np.sqrt(np.mean((mean - previous) ** 2, axis=1))
            previous = mean
            bar.update(chunk)
            bar.set_postfix_str(f"cost {float(np.min(np.asarray(costs)[:, -1])):.6g}")
            if np.all(moved < atol):
                break
    finally:
        bar.close()
    steps = int(np.asarray(t)[0])
    m = problem.n_samples
    evaluated = [jax.tree_util.tree_map(np.asarray, residual_jacobian(jnp.asarray(previous[k]), problem)) for k in range(S)]
    cost = np.array([0.5 * float(np.sum(e[0] ** 2)) for e in evaluated])
    messages = []
    for k in range(S):
        d = gauss_newton_distance(evaluated[k][0], evaluated[k][1], m)
        settled = moved[k] < atol
        if settled and d < tol:
            messages.append((True, f"converged: the mean iterate settled and the Gauss-Newton step is {d:.2g} standard errors"))
        elif settled:
            messages.append((False, f"Adam settled {d:.3g} standard errors from the Gauss-Newton optimum (limit {tol:g}); "
                                    "use the Levenberg-Marquardt solver or more steps"))
        else:
            messages.append((False, f"max_steps = {steps} reached before the iterate settled (Gauss-Newton step {d:.3g} standard errors)"))
    return _pick("adam", previous, cost, np.full(S, steps), messages, lambda k: evaluated[k])


def gauss_newton_distance(r: Float[np.ndarray, " M"], J: Float[np.ndarray, "M p"], n_samples: int) -> float:
    """`_distance` in numpy: the Gauss-Newton step from (r, J) in standard errors."""
    cost = 0.5 * float(np.sum(r**2))
    return float(_distance(jnp.asarray(J), jnp.asarray(r), jnp.asarray(cost), n_samples))


def _best_index(cost, ok) -> int:
    cost = np.where(np.isfinite(cost), cost, np.inf)
    # Best converged start; if none converged, the lowest cost (reported as not converged).
    return int(np.argmin(np.where(ok, cost, np.inf))) if ok.any() else int(np.argmin(cost))


def _pick(solver, z, cost, steps, messages, at) -> SolverOutput:
    """The best start, with residuals, Jacobian and simulated outputs from `at(k)`."""
    ok = np.array([m[0] for m in messages])
    k = _best_index(cost, ok)
    r, J, sims = jax.tree_util.tree_map(np.asarray, at(k))
    return SolverOutput(
        solver=solver, z=np.asarray(z[k]), cost=float(cost[k]), iterations=int(steps[k]),
        converged=bool(ok[k]) and bool(np.isfinite(cost[k])), message=messages[k][1],
        r=r, J=J, simulated=list(sims),
        start_costs=[float(c) for c in cost], best_start=k,
    )


def start_points(p: int, n_starts: int = 1, *, spread: float = 0.5, seed: int = 0) -> Float[np.ndarray, "S p"]:
    """Initial guesses in `z`: the given guess first, then random ones around it.

    `spread` is the standard deviation in `z`: for log- and logistic-parametrised
    values 0.5 means factors of about e^(+-0.5).
    """
    if n_starts < 1:
        raise ValueError(f"number of starts must be >= 1, got {n_starts}")
    rng = np.random.default_rng(seed)
    z = rng.normal(0.0, spread, size=(n_starts, p))
    z[0] = 0.0
    return z


def run_solver(problem: Problem, z0, solver: str = "lm", **kwargs) -> SolverOutput:
    if solver == "lm":
        return levenberg_marquardt(problem, z0, **kwargs)
    if solver == "adam":
        return adam(problem, z0, **kwargs)
    raise ValueError(f"unknown solver {solver!r}; expected one of {', '.join(SOLVERS)}")
