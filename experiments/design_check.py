"""Checking a design by fitting: replicate logs from an input, fitted, the spread of the estimates.

The design's standard errors are a prediction from the Fisher information. This
checks them another way: the truth simulated with the designed samples (held) at
tight tolerance, sampled at the DAQ's times with fresh Gaussian noise of the given
sigmas per replicate, written and read back as a log file, and fitted with
`sysid` (Levenberg-Marquardt from a start off the truth, the noise given, as
`twfbip fit --noise`). The fit's own problem is built once per input from the first
log (its step grid checked on that log); the other replicates swap in their
measured samples, so every fit after the first reuses the compiled solver.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Float

import twfbip_jax as tj
from twfbip_jax.inputs.signals import Sampled
from twfbip_jax.structure.outputs import output_columns

from sysid.data.logs import load_log, write_log
from sysid.design.information import DesignSetup
from sysid.problem.experiment import Experiment
from sysid.problem.free import build_free
from sysid.problem.residuals import Problem
from sysid.solvers.lm import levenberg_marquardt

# The "real" system: far tighter than the fit's tolerances.
TIGHT = tj.SolverOptions.from_names("tsit5", rtol=1e-10, atol=1e-14, max_steps=400_000)
START_OFFSET = 0.3  # the fits start at z = 0.3: factors of about e^0.3 off the truth


@dataclass(frozen=True)
class Replicates:
    """Estimates `(R, p)` of the free values over `R` replicate logs, the truth `(p,)`, and
    how many fits converged."""

    labels: list[str]
    truth: Float[np.ndarray, " p"]
    estimates: Float[np.ndarray, "R p"]
    converged: int

    @property
    def spread(self) -> Float[np.ndarray, " p"]:
        """The sample standard deviation of the estimates."""
        return np.std(self.estimates, axis=0, ddof=1)

    @property
    def spread_error(self) -> float:
        """Relative Monte Carlo error of `spread` (Gaussian estimates): `1 / sqrt(2 (R - 1))`."""
        return float(1.0 / np.sqrt(2 * (self.estimates.shape[0] - 1)))


def replicate_fits(s: DesignSetup, u: Float[np.ndarray, "C K"], replicates: int, *, seed: int = 0,
                   folder: str | None = None) -> Replicates:
    """Fit `replicates` logs simulated from samples `u` (channels of `s`) with fresh noise."""
    exp0 = s.experiment
    samples = s.piezo_samples(u)
    if s.drive == "piezo":
        piezo, motor = samples, exp0.motor_policy()
    else:  # the motor dither of the balancing controller: the loop closed in the truth and in the fits
        piezo, motor = np.zeros_like(samples), eqx.tree_at(lambda c: c.dither.values, exp0.motor, jnp.asarray(samples))
    sim = tj.simulate(exp0.params, Sampled(s.t, piezo, "zoh"), motor, model=exp0.model,
                      options=TIGHT, ts=s.t, check=True)
    clean = np.asarray(output_columns(sim, s.outputs))
    sigma = np.asarray(s.problem.experiments[0].scale)
    rng = np.random.default_rng(seed)
    labels = s.labels
    free = problem = None
    estimates, converged = [], 0
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        for k in range(replicates):
            measured = clean + rng.normal(size=clean.shape) * sigma
            path = os.path.join(tmp, f"replicate{k}.csv")
            write_log(path, s.t, {o: measured[:, j] for j, o in enumerate(s.outputs)}, piezo=piezo)
            log = load_log(path)
            if problem is None:
                exp = Experiment(log, model=exp0.model, n_modes=exp0.n_modes, overrides=dict(exp0.overrides),
                                 intersample={c: "zoh" for c in ("V1", "V2")}, motor=motor,
                                 noise={o: float(x) for o, x in zip(s.outputs, sigma)})
                free = build_free(",".join(labels), [exp])
                problem = Problem.build([exp], free, sigmas=[dict(exp.noise)])
            else:
                data = np.stack([log.outputs[o] for o in s.outputs], axis=1)
                problem = eqx.tree_at(lambda p: p.experiments[0].measured, problem, jnp.asarray(data))
            out = levenberg_marquardt(problem, np.full((1, len(free)), START_OFFSET))
            converged += bool(out.converged)
            estimates.append(np.asarray(free.values(jnp.asarray(out.z))))
    truth = np.asarray(free.values(jnp.zeros(len(free))))
    return Replicates(labels=labels, truth=truth, estimates=np.array(estimates), converged=converged)
