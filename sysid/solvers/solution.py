"""What every solver returns: the point it stopped at, why, and the data there."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from jaxtyping import Float

from sysid.solvers.status import Status


@dataclass(frozen=True, eq=False)
class SolverOutput:
    """Where a solver stopped: `z` (the optimiser's coordinates), `cost = 0.5 sum r^2`,
    `iterations`, `converged` and why it stopped (`message`); the residuals `r`, their
    Jacobian `J` in `z` and the simulated outputs there (one `(K, m)` array per log);
    `start_costs`: the final cost of every start of a multi-start run, `best_start`
    the one kept; `status` why that start stopped."""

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
    status: Status | None = None  # why the kept start stopped
