"""The fit's time steps: exact on a linear rig; else fixed, on the sample grid, checked against the adaptive solve.

On a linear rig (the clamped one) with evenly spaced samples and open-loop inputs,
the fit needs no steps at all: the exact solution from sample to sample
(`twfbip_jax.integration.exact`) has no discretisation error to check, and its
residual and Jacobian cost a fraction of a fixed-step solve's (`integration/exact.py`). Everywhere else:

An adaptive ODE solver decides at every step whether to accept it; a parameter
change of 1e-14 can flip one decision and move the whole solution by the
tolerance, so the cost of a fit jitters (measured: 1e-3 relative at rtol 1e-6,
`benchmarks/cost_jitter.py`) and a Levenberg-Marquardt step near the optimum sees
noise. With the steps fixed in advance, the solution is a smooth (analytic)
function of the parameters, and its forward-mode Jacobian the exact derivative.

The steps are the log's sample intervals, each cut into `m` equal substeps, and
every jump of the inputs (`zoh` channels) stepped to exactly (`options.step_grid`).
`m` is the smallest power of two at which the fixed-step outputs at the initial
guess are as close to a reference solve as the adaptive solve they replace, or
within the tolerances (`rtol * max|y| + atol` per output), whichever is looser:
the fixed grid is then at least as accurate as the adaptive solve. The reference
is an adaptive solve 1e4 times tighter than the fit's tolerances. Why that tight
and why the adaptive solve's own error as the bar: an adaptive solver holds the
*local* error per step to its tolerance, and over a log of many oscillations the
global error grows far beyond it. Measured on the chirp log of
`benchmarks/cost_jitter.py` (clamped, n = 1, 300 Hz, pchip): the adaptive solve at
rtol 1e-6 is 172 tolerances from the truth, a reference 100 times tighter still 2.1
(so every grid was rejected against it, the old rule), and the fixed grid with one
substep per sample 0.10, two substeps 0.022.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import diffrax
import jax.numpy as jnp
import numpy as np

from twfbip_jax.inputs.signals import uniform_samples
from twfbip_jax.integration.options import SolverOptions, step_grid
from twfbip_jax.inputs.signals import join_jump_times

from twfbip_jax.structure.outputs import fields_for, output_columns

from sysid.problem.experiment import Experiment

MAX_SUBSTEPS = 64
# Forward mode for the fit's Jacobian (few parameters, many residuals) and the checks before
# it (`check_options`); a gradient asks for reverse mode (`diffrax.RecursiveCheckpointAdjoint()`).
FORWARD = diffrax.ForwardMode()
REFERENCE_FACTOR = 1e-4  # tolerances of the adaptive reference, relative to the fit's


@dataclass(frozen=True)
class GridCheck:
    """How the fixed steps were chosen: `substeps` per sample interval (0: adaptive),
    `n_steps` in all, the grid's largest error against the reference relative to the
    tolerance (`error_ratio`), and the adaptive solve's (`adaptive_error_ratio`): the
    grid is accepted when its ratio is at most 1 or at most the adaptive one. `exact`:
    the exact solution of a linear rig, one interval per sample (no error to check)."""

    substeps: int
    n_steps: int
    error_ratio: float
    adaptive_error_ratio: float = math.nan
    exact: bool = False

    def to_json(self) -> dict:
        kind = "exact" if self.exact else "grid" if self.substeps else "adaptive"
        return {"kind": kind, "substeps": self.substeps, "n_steps": self.n_steps, "error_ratio": self.error_ratio,
                "adaptive_error_ratio": self.adaptive_error_ratio}


def check_options(options: SolverOptions) -> SolverOptions:
    """`options` for the solves a fit makes before it fits (this grid check, the replay check):
    forward mode, as the fit's Jacobian runs. The solve is the same arithmetic, and the fit's
    trace then reuses theirs (JAX keys a jitted function's trace on its static arguments,
    the adjoint among them), and the checks share one program."""
    return dataclasses.replace(options, adjoint=FORWARD)


def _outputs(experiment: Experiment, options: SolverOptions) -> tuple[np.ndarray, int]:
    sim = experiment.simulate(experiment.params, options=check_options(options),
                              fields=fields_for(experiment.log.output_names))
    return np.asarray(output_columns(sim, experiment.log.output_names)), int(sim.n_steps)


def exact_applies(experiment: Experiment) -> bool:
    """Whether the fit solves `experiment` exactly (`integration.exact`): a linear rig, evenly
    spaced samples, and a motor policy that neither feeds back to the patches nor holds samples."""
    policy = experiment.motor_policy()
    return (experiment.model.rig.linear and not policy.drives_patches and not policy.holds_samples
            and uniform_samples(experiment.times))


@functools.cache
def check_grid(experiment: Experiment) -> tuple[SolverOptions, GridCheck]:
    """The fit's options for `experiment` (fixed steps, or adaptive if no grid is accurate)."""
    options = experiment.options
    policy = experiment.motor_policy()
    # A digital controller's closed loop is integrated tick to tick, adaptively.
    if experiment.steps == "adaptive" or policy.holds_samples:
        return options, GridCheck(0, 0, math.nan)
    if exact_applies(experiment):
        return dataclasses.replace(options, exact=True, step_ts=None), GridCheck(
            0, len(experiment.log) - 1, math.nan, exact=True)
    tight = dataclasses.replace(options, rtol=options.rtol * REFERENCE_FACTOR, atol=options.atol * REFERENCE_FACTOR)
    reference, _ = _outputs(experiment, tight)
    adaptive, n_adaptive = _outputs(experiment, options)
    if not np.all(np.isfinite(reference)):
        return options, GridCheck(0, 0, math.nan)
    tolerance = options.rtol * np.max(np.abs(reference), axis=0) + options.atol
    adaptive_ratio = float(np.max(np.abs(adaptive - reference) / tolerance)) if np.all(np.isfinite(adaptive)) else math.inf
    bar = max(1.0, adaptive_ratio)
    intervals = max(len(experiment.log) - 1, 1)
    jumps = join_jump_times(experiment.piezo(), experiment.motor_policy())
    jumps = None if jumps is None else np.asarray(jumps)
    # Fixed steps of a fifth-order scheme need fewer than the adaptive solver takes.
    m = 2 ** max(0, int(math.floor(math.log2(max(n_adaptive / intervals, 1.0)))) - 1)
    ratio = math.inf
    while m <= MAX_SUBSTEPS:
        grid = step_grid(experiment.times, m, jumps)
        fixed = dataclasses.replace(options, step_ts=jnp.asarray(grid))
        y, _ = _outputs(experiment, fixed)
        ratio = float(np.max(np.abs(y - reference) / tolerance)) if np.all(np.isfinite(y)) else math.inf
        if ratio <= bar:
            return fixed, GridCheck(m, len(grid) - 1, ratio, adaptive_ratio)
        m *= 2
    return options, GridCheck(0, 0, ratio, adaptive_ratio)


def fit_options(experiment: Experiment) -> SolverOptions:
    """`check_grid`'s options alone."""
    return check_grid(experiment)[0]
