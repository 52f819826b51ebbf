"""twfbip-jax (diffrax) against scipy.integrate.solve_ivp on the same model.

The same vector field (`twfbip_jax.vector_field`, jit-compiled) drives both: scipy
calls it once per stage from Python, diffrax runs the whole solve compiled. Measured
side by side in one process:

1. one straight run (n = 2, 2 s, rtol 1e-8, atol 1e-10): diffrax Dopri8 / Tsit5 vs
   scipy DOP853 / RK45, steady wall time (best of 3) and agreement;
2. a Monte Carlo batch of B parameter draws (zeta, gamma, K_t each +-20 %): one
   vmapped diffrax solve vs a Python loop of scipy solves over the same draws.

Run: `python benchmarks/scipy_baseline.py [--batch 32]`.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp

import twfbip_jax as tj
from twfbip_jax.eom.dynamics import System, vector_field
from twfbip_jax.structure.model import Model

RTOL, ATOL, T1 = 1e-8, 1e-10, 2.0


def scipy_run(params, method, ts):
    system = System.build(Model(), params, tj.Step(1.0), tj.PaperLaw())
    f = jax.jit(vector_field)
    rhs = lambda t, y: np.asarray(f(t, y, system))
    y0 = np.zeros(2 * (2 * params.n_modes + 5))
    rhs(0.0, y0)  # compile outside the timing
    t = time.perf_counter()
    sol = solve_ivp(rhs, (0.0, T1), y0, method=method, rtol=RTOL, atol=ATOL, t_eval=ts)
    return time.perf_counter() - t, sol


def best_of(fn, repeats=3):
    best, out = np.inf, None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        jax.block_until_ready(jax.tree_util.tree_leaves(out))
        best = min(best, time.perf_counter() - t)
    return best, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=32)
    a = ap.parse_args()
    print(f"# machine: {platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__} on {jax.devices()[0].platform}")
    p = tj.Params.paper(2)
    ts = np.linspace(0, T1, 201)
    print("## one straight run, n = 2, 2 s")
    results = {}
    for solver in ("dopri8", "tsit5"):
        run = lambda: tj.simulate(p, tj.Step(1.0), tj.PaperLaw(), t1=T1, ts=ts,
                                  options=tj.SolverOptions.from_names(solver, rtol=RTOL, atol=ATOL))
        run()
        t, s = best_of(run)
        results[solver] = s
        print(f"diffrax {solver:7s}: {t * 1e3:8.1f} ms  steps {int(s.n_steps)}")
    for method in ("DOP853", "RK45"):
        t = min(scipy_run(p, method, ts)[0] for _ in range(3))
        _, sol = scipy_run(p, method, ts)
        theta = sol.y[3]
        err = np.max(np.abs(theta - np.asarray(results["dopri8"].q[:, 3]))) / np.max(np.abs(theta))
        print(f"scipy   {method:7s}: {t * 1e3:8.1f} ms  rhs evals {sol.nfev}  theta vs diffrax: {err:.1e} relative")

    B = a.batch
    print(f"## Monte Carlo batch, B = {B} draws, n = 2, 2 s")
    rng = np.random.default_rng(0)
    draws = []
    for _ in range(B):
        draws.append(p.replace(zeta=np.asarray(p.zeta) * rng.uniform(0.8, 1.2, (2, 2)),
                               gamma=np.asarray(p.gamma) * rng.uniform(0.8, 1.2, 2),
                               K_t=float(p.K_t) * rng.uniform(0.8, 1.2)))
    batch = tj.stack_params(draws)
    for solver in ("dopri8", "tsit5"):
        vm = jax.jit(jax.vmap(lambda q: tj.simulate(q, tj.Step(1.0), tj.PaperLaw(), t1=T1, ts=ts, check=False,
                                                    options=tj.SolverOptions.from_names(solver, rtol=RTOL, atol=ATOL)).q))
        t = time.perf_counter(); vm(batch).block_until_ready(); t_compile = time.perf_counter() - t
        t, _ = best_of(lambda: vm(batch))
        print(f"diffrax {solver:7s} vmap: {t:7.3f} s ({B / t:7.1f} runs/s; compile {t_compile:.0f} s)")
        results[f"vmap_{solver}"] = t
    t = time.perf_counter()
    for q in draws:
        scipy_run(q, "DOP853", ts)
    t_scipy = time.perf_counter() - t
    print(f"scipy   DOP853 loop: {t_scipy:7.3f} s ({B / t_scipy:7.1f} runs/s)")
    print(f"ratio scipy DOP853 loop / diffrax dopri8 vmap: {t_scipy / results['vmap_dopri8']:.1f}x")


if __name__ == "__main__":
    main()
