"""The solvers of a fit by name: Levenberg-Marquardt (default) and Adam.

Levenberg-Marquardt (`sysid.solvers.lm`) uses forward-mode Jacobians and a statistical
stop, for the usual fit of a handful of parameters to thousands of samples; Adam
(`sysid.solvers.adam`) uses reverse-mode gradients, for many free elements. Both take
several starts at once (`sysid.solvers.multistart`) and report progress through a
`sysid.solvers.progress.Progress` (or `True`/`False`).
"""

from __future__ import annotations

from types import MappingProxyType

from sysid.solvers.adam import adam
from sysid.solvers.lm import levenberg_marquardt
from sysid.solvers.multistart import start_points
from sysid.solvers.progress import Progress
from sysid.problem.residuals import Problem
from sysid.solvers.solution import SolverOutput

# Read-only: iterating gives the names ("lm", "adam"), as the tuple it replaces did.
SOLVERS = MappingProxyType({"lm": levenberg_marquardt, "adam": adam})

__all__ = ["SOLVERS", "SolverOutput", "adam", "levenberg_marquardt", "run_solver", "start_points"]


def run_solver(problem: Problem, z0, solver: str = "lm", *, progress: bool | Progress = False, **options) -> SolverOutput:
    """Fit `problem` from the rows of `z0` with the solver named `solver`; `options`
    (`max_steps`, `tol`, ...) go to it."""
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; expected one of {', '.join(SOLVERS)}")
    return SOLVERS[solver](problem, z0, progress=progress, **options)
