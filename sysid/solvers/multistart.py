"""Multi-start: initial guesses around the given one, and the choice of the best run.

The solvers run all starts as one `vmap`ped batch through the same compiled loop
(one compile, one device call) and hand the final points here; `keep_best` keeps
the best converged start, or the lowest cost if none converged, and builds the
`SolverOutput` from that start alone.
"""

from __future__ import annotations

from typing import Callable, Sequence

import jax
import numpy as np
from jaxtyping import Bool, Float, Int

from sysid.solvers.solution import SolverOutput
from sysid.solvers.status import Status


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


def best_index(cost: Float[np.ndarray, " S"], converged: Bool[np.ndarray, " S"]) -> int:
    """The start to keep: the lowest cost among the converged ones, else the lowest cost."""
    cost = np.where(np.isfinite(cost), cost, np.inf)
    # A start that did not converge is reported as not converged even when it is kept.
    return int(np.argmin(np.where(converged, cost, np.inf))) if converged.any() else int(np.argmin(cost))


def keep_best(
    solver: str, z: Float[np.ndarray, "S p"], cost: Float[np.ndarray, " S"], steps: Int[np.ndarray, " S"],
    messages: Sequence[tuple[bool, str]], at: Callable[[int], tuple], statuses: Sequence[Status] | None = None,
) -> SolverOutput:
    """The best start as a `SolverOutput`; `messages[k]`: (converged, why start k stopped);
    `at(k)`: residuals, Jacobian and simulated outputs of start k; `statuses[k]`: its `Status`."""
    ok = np.array([m[0] for m in messages])
    k = best_index(np.asarray(cost), ok)
    r, J, sims = jax.tree.map(np.asarray, at(k))
    return SolverOutput(
        solver=solver, z=np.asarray(z[k]), cost=float(cost[k]), iterations=int(steps[k]),
        converged=bool(ok[k]) and bool(np.isfinite(cost[k])), message=messages[k][1],
        r=r, J=J, simulated=list(sims),
        start_costs=[float(c) for c in cost], best_start=k, status=None if statuses is None else statuses[k],
    )
