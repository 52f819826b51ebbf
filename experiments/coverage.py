"""Coverage study: how often the 95 % Wald, profile and bootstrap intervals of a clamped-rig fit hold the truth.

Cases of the fit benchmark's experiment (`experiments.fit_benchmark`: damping ratios and
piezo gains away from the defaults, `zeta` and `gamma` free, fitted from the defaults):

- `well-excited`: a 2-60 Hz chirp passes both modes of both beams (7.0 and 42.9 Hz);
- `weak`: a 2-25 Hz chirp stops below the second modes, which the response then hardly shows:
  their damping ratios are weakly identified, but the response is nearly linear in them (below
  its resonance a mode's damping enters as a phase lag proportional to it);
- `faint`: one mode per beam, damped 30 times the paper's (zeta 0.17: the ring-down after the
  chirp passes 7 Hz is over in 0.13 s of the 1 s log) and excited faintly (the noise's standard
  deviation 6 times the clean response's). A decaying ring `exp(-zeta omega t)` that the log
  sees to its end carries information on zeta proportional to `zeta^-3`, so the standard error
  grows as `zeta^1.5`: an estimate that comes out low gets a standard error too small for it,
  and the response is strongly nonlinear in zeta over the interval's width (50-80 % of the
  value). This is where the Wald interval under-covers.

`R` replicate logs are the truth's clean response, made by a tight adaptive solve (Tsit5,
rtol 1e-9), not by the fit's own exact solution of the linear rig, plus fresh Gaussian noise of
1.5 % of each output's spread, fitted with the sigmas known (`sysid.uncertainty.coverage`).

    twfbip study coverage --out DIR [--case well-excited|weak|faint] [--replicates 100] [--bootstrap 0]
        [--profile 0] [--duration 1] [--rate 300] [--seed 0]
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import twfbip_jax as tj
from experiments.fit_benchmark import CLAMPED, GAMMA_FACTORS, NOISE, ZETA_FACTORS
from sysid.data.logs import Log
from sysid.problem.experiment import Experiment
from sysid.problem.free import build_free
from sysid.problem.residuals import Problem
from sysid.uncertainty.bootstrap import z_of_values
from sysid.uncertainty.coverage import Coverage, coverage

# Per case: the chirp's end frequency [Hz], modes per beam, damping ratios as factors of the
# paper's, and the noise's standard deviation as a fraction of each clean output's.
CASES = {
    "well-excited": dict(chirp_hz=60.0, modes=2, zeta_factors=ZETA_FACTORS, noise=NOISE),
    "weak": dict(chirp_hz=25.0, modes=2, zeta_factors=ZETA_FACTORS, noise=NOISE),
    "faint": dict(chirp_hz=60.0, modes=1, zeta_factors=np.full((2, 1), 30.0), noise=6.0),
}


def problem_at_truth(case: str, duration: float, rate: float, seed: int):
    """The fit's problem on one noisy log of `case`, with the noise sigmas known, the truth in `z`,
    and the clean outputs at the truth (per log, from the tight adaptive solve)."""
    c = CASES[case]
    p0 = tj.Params.paper(c["modes"])
    truth = p0.replace(zeta=np.asarray(p0.zeta) * c["zeta_factors"], gamma=np.asarray(p0.gamma) * GAMMA_FACTORS)
    t = np.arange(int(round(duration * rate)) + 1) / rate
    chirp = np.asarray(jax.vmap(tj.LinearChirp(1.0, 2.0, c["chirp_hz"], duration))(jnp.asarray(t)))
    piezo = np.stack([chirp[:, 0], 0.8 * chirp[:, 1]], axis=1)
    outputs = ("w1_tip", "w2_tip")
    blank = Log("coverage.csv", t, piezo, None, {n: np.zeros_like(t) for n in outputs})
    tight = tj.SolverOptions.from_names("tsit5", rtol=1e-9, atol=1e-13, max_steps=100_000)
    clean = np.asarray(tj.output_columns(
        Experiment(blank, model=CLAMPED, n_modes=c["modes"], options=tight).simulate(truth, check=True), outputs))
    sigma = c["noise"] * clean.std(axis=0)
    rng = np.random.default_rng(seed)
    measured = clean + rng.normal(size=clean.shape) * sigma
    log = Log("coverage.csv", t, piezo, None, {n: measured[:, j] for j, n in enumerate(outputs)})
    exp = Experiment(log, model=CLAMPED, n_modes=c["modes"], noise={n: float(s) for n, s in zip(outputs, sigma)})
    free = build_free("zeta,gamma", [exp])
    problem = Problem.build([exp], free, [dict(zip(outputs, map(float, sigma)))])
    values = np.concatenate([np.asarray(truth.zeta).ravel(), np.asarray(truth.gamma)])
    return problem, z_of_values(free, values), [clean]


def run(case: str = "well-excited", replicates: int = 100, bootstrap: int = 0, duration: float = 1.0,
        rate: float = 300.0, seed: int = 0, profile: int = 0, say=None) -> tuple[str, dict, Coverage]:
    """The study's markdown table, its JSON and the `Coverage` (`profile`: replicates profiled)."""
    problem, z_true, clean = problem_at_truth(case, duration, rate, seed)
    cov = coverage(problem, z_true, replicates, clean=clean, bootstrap=bootstrap, profile=profile, seed=seed + 1,
                   say=say)
    extras = ([f"{bootstrap} bootstrap replicates each"] if bootstrap else []) + (
        [f"the first {min(profile, replicates)} profiled"] if profile else [])
    c = CASES[case]
    text = (f"# Coverage of 95 % intervals: clamped rig, {case} ({c['modes']} mode(s) per beam, {duration:g} s at "
            f"{rate:g} Hz, chirp to {c['chirp_hz']:g} Hz, noise {c['noise']:g} x each output's spread), "
            f"{replicates} replicate logs" + "".join(", " + e for e in extras)
            + "\n\n```\n" + cov.table() + "\n```\n")
    data = {"case": case, "duration_s": duration, "rate_hz": rate, "chirp_hz": [2.0, c["chirp_hz"]], "modes": c["modes"],
            "noise": c["noise"],
            "bootstrap": bootstrap, "profiled": min(profile, replicates), **cov.to_json()}
    return text, data, cov
