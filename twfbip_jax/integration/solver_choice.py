"""The automatic solver: explicit Dopri8, or the IMEX modal split when the modes are stiff.

An explicit solver's step on this model is limited either by accuracy (the motion it
must follow) or by stability (the highest modal frequency `omega_max`, whose motion
has long decayed): the stability-limited step count is `t1 omega_max / S`, with `S`
Dopri8's reach along the imaginary axis, and grows as the square of the number of
modes. The split (`modal_split`, KenCarp5) takes the stiffness implicitly and only
ever steps for accuracy, but at order 5 with 8 stages and a small linear solve
per stage it needs more steps, and more work per step, than Dopri8 for the same
tolerance. Both step counts are proportional to the horizon, which cancels: the
split pays when `omega_max` exceeds a crossover frequency that depends on the
tolerance alone. Its accuracy-limited step count grows as `rtol^(-1/5)` against
Dopri8's stability limit, which does not depend on the tolerance, so

    split  if  omega_max > OMEGA_CROSSOVER * (rtol / 1e-8)^(-1/5),

with `OMEGA_CROSSOVER` set from the straight run's measurements (BENCHMARKS.md, "Solver
choice"): they put it above every supported number of modes, so that today `Automatic`
keeps Dopri8 for n <= 8 at rtol 1e-8 .. 1e-5.

The exponential integrator (`exponential`, `SOLVERS["exponential"]`: ETDRK4 with the
beams' linear part exact) is not among the choices: it steps for accuracy alone, and at
the same tolerance it is the cheapest at n = 8, but its error there is orders of
magnitude above Dopri8's (the remainder `f - A y` moves at the modal frequencies once
the bases tilt, which A, fixed at rest, does not follow), and at equal accuracy it loses
at n = 2 and n = 8 alike (BENCHMARKS.md, "The exponential integrator"). It is
there by name for runs that accept its accuracy.

The choice is structure (a different solver compiles a different program), so it is
made from static information: the rig, the basis and the number of modes, through
`omega_max` of the paper's beams (`Params.paper(n)`), and the tolerance of
`SolverOptions`. A beam far stiffer than the paper's can name its solver.
"""

from __future__ import annotations

import concurrent.futures
import functools

import diffrax
import equinox as eqx
import jax
import numpy as np

from twfbip_jax.integration.modal_split import split_solver
from twfbip_jax.physics.integrals import modal_integrals
from twfbip_jax.physics.params import Params
from twfbip_jax.structure.model import Model

# rad/s at rtol 1e-8. Measured on the straight run (BENCHMARKS.md, "Solver choice"):
# at n = 8 (omega_max 5,857 rad/s) the split is slower than Dopri8 at rtol 1e-8, and
# where it is cheaper (rtol 1e-5, 1e-6: 3-7x fewer steps) its error is 400-500x
# Dopri8's, so at equal accuracy Dopri8 wins at every n up to MAX_MODES = 8. The
# crossover is set at four times the n = 8 frequency: from the stability limit's growth
# (as omega_max) against the split's step count (3.1x from n = 2 to 8 while omega_max
# grew 21.7x), an extrapolation that no supported number of modes reaches at
# rtol 1e-8 .. 1e-5.
OMEGA_CROSSOVER = 24_000.0
REFERENCE_RTOL = 1e-8
SPLIT_ORDER = 5  # KenCarp5: its step count grows as rtol^(-1/5)


def _highest_frequency_now(model: Model, n_modes: int) -> float:
    I = modal_integrals(Params.paper(n_modes), model.basis)
    omega_sq = np.linalg.eigvals(np.linalg.solve(np.asarray(I.modal_mass), np.asarray(I.stiffness)))
    return float(np.sqrt(np.max(omega_sq.real)))


@functools.lru_cache(maxsize=64)
def highest_frequency(model: Model, n_modes: int) -> float:
    """`omega_max` [rad/s]: the highest undamped modal frequency of the paper's beam at
    `n_modes` modes in `model`'s basis, clamped (`sqrt` of the largest eigenvalue of the
    pencil (stiffness, modal mass)). The bases' coupling moves it by under 0.1 % on the
    robot (measured: 5,859 against 5,857 rad/s at n = 8)."""
    # The choice is made while `simulate`'s solve is traced, where every JAX value is
    # traced too; JAX's tracing state is per thread, so a fresh thread computes these
    # constants concretely (once per process and structure).
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
        return pool.submit(_highest_frequency_now, model, n_modes).result()


def crossover_frequency(rtol: float) -> float:
    """The `omega_max` [rad/s] above which the split is cheaper at relative tolerance `rtol`."""
    return OMEGA_CROSSOVER * (rtol / REFERENCE_RTOL) ** (-1.0 / SPLIT_ORDER)


class Automatic(eqx.Module):
    """`explicit` or `split`, whichever is cheaper for the model and tolerance (module docstring).

    `SolverOptions`' default solver; `choose` resolves it to a diffrax solver.
    """

    explicit: diffrax.AbstractSolver = eqx.field(static=True, default_factory=diffrax.Dopri8)
    split: diffrax.AbstractSolver = eqx.field(static=True, default_factory=split_solver)

    def choose(self, model: Model, n_modes: int, rtol) -> diffrax.AbstractSolver:
        """The solver for `model` at `n_modes` and relative tolerance `rtol` (a traced rtol counts as 1e-8)."""
        rtol = float(rtol) if isinstance(rtol, (int, float, np.floating)) else REFERENCE_RTOL
        stiff = highest_frequency(model, int(n_modes)) > crossover_frequency(rtol)
        return self.split if stiff else self.explicit


def resolve(solver, model: Model, n_modes: int, rtol) -> diffrax.AbstractSolver:
    """`solver` itself, or what `Automatic` chooses."""
    return solver.choose(model, n_modes, rtol) if isinstance(solver, Automatic) else solver
