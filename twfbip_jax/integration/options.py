"""How a simulation is integrated: solver, tolerances, step limit, fall event, adjoint.

`SolverOptions` is the one form these settings take, from the command line through
`sysid` and `experiments` down to `diffrax.diffeqsolve`. It holds objects (a diffrax
solver and adjoint), not names: the names are resolved once, at the command line
(`SOLVERS`, `ADJOINTS`). The tolerances and the tilt limit are runtime values inside
the compiled solve (`runtime_values`), so changing them does not recompile; the
solver, adjoint, `max_steps` and whether the fall is located are structure.

Steps are adaptive (a PID controller, told where the inputs jump) unless
`step_ts` fixes them: then the solver steps exactly from one of these times to
the next (`step_grid` builds them from the sample times and the jumps), so the
solution is a smooth function of the parameters, with no accept/reject decisions
that make a fit's cost jitter. `exact` replaces the solver altogether on a linear
rig (the clamped one) driven by logged inputs: the exact solution from one sample
to the next (`integration.exact`).
"""

from __future__ import annotations

import functools
import math

import diffrax
import equinox as eqx
import numpy as np
from jaxtyping import Array, Float

from twfbip_jax.integration.exponential import ExponentialRK
from twfbip_jax.integration.modal_split import AffineChord, split_solver
from twfbip_jax.integration.solver_choice import Automatic

# Names the command line offers; the library takes the objects.
SOLVERS = {
    "auto": Automatic,  # dopri8, or the split when the modes are stiff for the tolerance
    "split": split_solver,  # KenCarp5 on the beams' modal split (`modal_split`)
    "exponential": ExponentialRK,  # ETDRK4, the beams' linear part exact (`exponential`)
    "tsit5": diffrax.Tsit5,
    "dopri5": diffrax.Dopri5,
    "dopri8": diffrax.Dopri8,
    "kvaerno5": diffrax.Kvaerno5,
    "kencarp4": functools.partial(split_solver, 4),  # the split at order 4
}
# "recursive": reverse mode (jax.grad), checkpointed; "forward": forward mode
# (jax.jvp / jax.jacfwd), cheaper when parameters are few, as in a fit's Jacobian.
ADJOINTS = {"recursive": diffrax.RecursiveCheckpointAdjoint, "forward": diffrax.ForwardMode}
DEFAULT_SOLVER = "dopri8"  # measured: fewest steps and least time at n = 2 and n = 8 (BENCHMARKS.md)
DEFAULT_TILT_LIMIT = math.pi / 2  # rad: the beam lies on the ground


class OptionsError(ValueError):
    """A solver option is out of its range; the message names the option."""


def _positive_finite(name: str, value) -> None:
    # Only concrete Python numbers are checked: traced values come from code that
    # built them from checked ones.
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return
    if not (math.isfinite(value) and value > 0):
        raise OptionsError(f"{name} must be a finite number > 0, got {value!r}")


class SolverOptions(eqx.Module):
    """Integration settings of `simulate` (defaults: Dopri8, rtol 1e-8, atol 1e-10).

    solver: a diffrax solver instance, or `Automatic()`: Dopri8, or KenCarp5 on the
    beams' modal split when the modes are stiff for the tolerance (`solver_choice`).
    An IMEX solver (`modal_split.split_solver()`, `diffrax.KenCarp5`) always gets the
    split (`modal_split`). rtol, atol: tolerances of the PID step-size
    controller (atol is small because beam coordinates are ~1e-5 m). dt0: first
    step [s] (None: the controller chooses). max_steps: step limit of one solve.
    tilt_limit: stop when `|theta_j|` reaches it [rad] (`Simulation.fell`); None
    never stops (rigs that cannot fall ignore it). locate_fall: find the fall time
    by root finding; False stops at the end of the step that crossed the limit
    (cheaper; needed inside `shard_map`). adjoint: `diffrax.RecursiveCheckpointAdjoint()`
    for `jax.grad`, `diffrax.ForwardMode()` for `jax.jacfwd`/`jvp`. step_ts: fixed
    step times from 0 to t1 (`step_grid`), None for adaptive steps (rtol, atol).
    exact: on a linear rig, the exact solution at the sample times (which must run
    from 0 to t1, with the inputs cubic or lower between samples: logged samples)
    instead of the solver (`integration.exact`); solver, tolerances and steps unused.
    """

    solver: diffrax.AbstractSolver | Automatic = eqx.field(static=True, default_factory=diffrax.Dopri8)
    rtol: float = 1e-8
    atol: float = 1e-10
    dt0: float | None = None
    max_steps: int = eqx.field(static=True, default=200_000)
    tilt_limit: float | None = DEFAULT_TILT_LIMIT
    locate_fall: bool = eqx.field(static=True, default=True)
    adjoint: diffrax.AbstractAdjoint = eqx.field(static=True, default_factory=diffrax.RecursiveCheckpointAdjoint)
    step_ts: Float[Array, " G"] | None = None
    exact: bool = eqx.field(static=True, default=False)

    def __check_init__(self):
        if not isinstance(self.solver, (diffrax.AbstractSolver, Automatic)):
            raise OptionsError(f"solver must be a diffrax solver instance (e.g. diffrax.Dopri8()) or "
                               f"Automatic(), got {self.solver!r}")
        if not isinstance(self.adjoint, diffrax.AbstractAdjoint):
            raise OptionsError(f"adjoint must be a diffrax adjoint instance, got {self.adjoint!r}")
        _positive_finite("rtol", self.rtol)
        _positive_finite("atol", self.atol)
        if self.dt0 is not None:
            _positive_finite("dt0", self.dt0)
        if self.tilt_limit is not None:
            _positive_finite("tilt_limit", self.tilt_limit)
        if isinstance(self.max_steps, bool) or not isinstance(self.max_steps, int) or self.max_steps < 1:
            raise OptionsError(f"max_steps must be an integer >= 1, got {self.max_steps!r}")

    @classmethod
    def from_names(cls, solver: str = DEFAULT_SOLVER, adjoint: str = "recursive", **kwargs) -> "SolverOptions":
        """Options with the solver and adjoint given by name (`SOLVERS`, `ADJOINTS`): for command lines."""
        if solver not in SOLVERS:
            raise OptionsError(f"unknown solver {solver!r}; expected one of {', '.join(SOLVERS)}")
        if adjoint not in ADJOINTS:
            raise OptionsError(f"unknown adjoint {adjoint!r}; expected one of {', '.join(ADJOINTS)}")
        return cls(solver=SOLVERS[solver](), adjoint=ADJOINTS[adjoint](), **kwargs)

    @property
    def solver_name(self) -> str:
        """The solver's name as the command line spells it (its class name otherwise)."""
        if isinstance(getattr(self.solver, "root_finder", None), AffineChord):
            return "kencarp4" if isinstance(self.solver, diffrax.KenCarp4) else "split"
        for name, kind in SOLVERS.items():
            if type(self.solver) is kind:
                return name
        return type(self.solver).__name__

    def describe(self) -> str:
        if self.exact:
            return "exact solution of the linear rig at the samples"
        if self.step_ts is not None:
            return f"{self.solver_name}, {np.shape(self.step_ts)[0] - 1} fixed steps"
        return f"{self.solver_name}, rtol = {self.rtol:g}, atol = {self.atol:g}"


def step_grid(
    ts: Float[np.ndarray, " K"], substeps: int, jumps: Float[np.ndarray, " J"] | None = None,
) -> Float[np.ndarray, " G"]:
    """Fixed step times: [0, ts] with each interval cut into `substeps` equal steps,
    and each jump time `t_j` in (0, t_end) stepped to from just below (the float
    before it), so that no step straddles a jump and a step ending at a jump sees
    the value before it (a zero-order hold is exact). `fixed_steps.StepToJumps`, which
    `simulate` uses for these grids, starts the next step at `t_j` itself rather than
    taking the one-ulp interval as a step."""
    ts = np.asarray(ts, dtype=float)
    nodes = np.unique(np.concatenate([[0.0], ts]))
    frac = np.arange(substeps) / substeps
    grid = (nodes[:-1, None] + np.diff(nodes)[:, None] * frac[None, :]).ravel()
    grid = [grid, nodes[-1:]]
    if jumps is not None:
        j = np.asarray(jumps, dtype=float).ravel()
        j = j[(j > 0) & (j < nodes[-1])]
        grid += [j, np.nextafter(j, -np.inf)]
    return np.unique(np.concatenate(grid))
