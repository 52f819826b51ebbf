"""Logs the fitter did not make: the truth simulated with analytic inputs at tight
tolerance, then sampled as a DAQ does (outputs at the sample times, with noise and
gaps), written as CSV. Shared by the intersample and noise-weight tests."""

from __future__ import annotations

import numpy as np

import twfbip_jax as tj
from sysid.data.logs import write_log

# The "real" system: far tighter than any fit's tolerances.
TIGHT = tj.SolverOptions.from_names("tsit5", rtol=1e-10, atol=1e-14, max_steps=200_000)


def daq_log(path, t, truth, piezo, motor=None, *, model, outputs, noise=0.0, seed=0, missing=0.0,
            log_piezo=None, noiseless=(), y0=None):
    """Simulate `truth` driven by `piezo` (a signal) and `motor` (a policy), sample the
    named outputs at `t`, add Gaussian noise of `noise` times each output's standard
    deviation (not to `noiseless` outputs), blank a fraction `missing` of the cells,
    and write the CSV with the inputs sampled at `t` (`log_piezo`: the samples to log);
    `y0`: the initial state (named entries, default rest).
    Returns the clean outputs `(K, m)` and the noise sigmas `(m,)`."""
    fields = tj.fields_for(tuple(outputs)) + (() if log_piezo is not None else ("piezo_voltage",))
    sim = tj.simulate(truth, piezo, motor, model=model, options=TIGHT, ts=t, y0=y0, check=True, fields=fields)
    clean = np.asarray(tj.structure.outputs.output_columns(sim, tuple(outputs)))
    rng = np.random.default_rng(seed)
    sigma = np.array([0.0 if n in noiseless else noise * clean[:, j].std() for j, n in enumerate(outputs)])
    measured = clean + rng.normal(size=clean.shape) * sigma
    if missing:
        measured[rng.random(clean.shape) < missing] = np.nan
    samples = np.asarray(sim.piezo_voltage) if log_piezo is None else log_piezo
    write_log(path, t, {n: measured[:, j] for j, n in enumerate(outputs)}, piezo=samples)
    return clean, sigma
