"""How much a fit's cost jitters under parameter changes far below one standard error.

The clamped rig, one mode, a 2-60 Hz chirp log (1 s at 300 Hz, 1.5 % noise). At the
fitted estimate `z*`, for steps `eps` along a random unit direction `u` in the
optimiser's coordinates: the cost `c(z* + eps u)` against its linear prediction
`c(z*) + eps g.u` (g = J^T r). The jitter is `|c(z* + eps u) - c(z*) - eps g.u| / c(z*)`:
for a smooth cost it falls as eps^2 to round-off; for an adaptive ODE solve it stays
at the size of the solver's tolerance however small eps is. One standard error is
~1e-3 in these coordinates. Steps "adaptive" (rtol 1e-6, atol 1e-10, as the fit's
tolerances) vs "grid" (`sysid.problem.grid`: fixed steps on the sample grid).

Run: `python benchmarks/cost_jitter.py`.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np

import twfbip_jax as tj
from sysid.problem.experiment import Experiment
from sysid.problem.free import build_free
from sysid.problem.grid import check_grid
from sysid.data.logs import Log
from sysid.problem.noise import fit_noise
from sysid.problem.residuals import Problem, residual_jacobian, residual_vector
from sysid.solvers.registry import levenberg_marquardt

EPS = (1e-14, 1e-12, 1e-10, 1e-8, 1e-6)


def chirp_log() -> Log:
    t = np.arange(301) / 300.0
    p0 = tj.Params.paper(1)
    truth = p0.replace(zeta=np.asarray(p0.zeta) * 1.3, gamma=np.asarray(p0.gamma) * 0.85)
    chirp = tj.LinearChirp([1.0, 0.8], 2.0, 60.0, 1.0)
    model = tj.Model(rig=tj.Clamped())
    sim = tj.simulate(truth, chirp, None, model=model, ts=t, options=tj.SolverOptions(rtol=1e-10, atol=1e-14))
    y = np.asarray(sim.tip_deflection)
    y = y + np.random.default_rng(0).normal(size=y.shape) * 0.015 * y.std(axis=0)
    return Log("chirp.csv", t, np.asarray(sim.piezo_voltage), None, {"w1_tip": y[:, 0], "w2_tip": y[:, 1]})


def jitter(steps: str, log: Log) -> dict:
    exp = Experiment(log, model=tj.Model(rig=tj.Clamped()), n_modes=1, steps=steps)
    free = build_free("zeta,gamma", [exp])
    problem, out, _ = fit_noise(Problem.build([exp], free), [exp], np.zeros((1, len(free))), levenberg_marquardt)
    z = jnp.asarray(out.z)
    r, J, _ = residual_jacobian(z, problem)
    cost = 0.5 * float(jnp.sum(r**2))
    g = np.asarray(J.T @ r)
    u = np.random.default_rng(1).normal(size=z.shape)
    u /= np.linalg.norm(u)
    rows = {}
    for eps in EPS:
        c = 0.5 * float(jnp.sum(residual_vector(z + eps * jnp.asarray(u), problem) ** 2))
        rows[f"{eps:g}"] = abs(c - cost - eps * float(g @ u)) / cost
    return {"steps": steps, "grid": check_grid(exp)[1].to_json(), "cost": cost, "jitter": rows,
            "iterations": out.iterations, "converged": out.converged}


def main():
    log = chirp_log()
    for steps in ("adaptive", "grid"):
        print(json.dumps(jitter(steps, log)))


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    main()
