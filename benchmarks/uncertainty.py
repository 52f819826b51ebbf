"""Wall times of the uncertainty tools on the clamped-rig fit (zeta, gamma; the fit benchmark's log).

    PYTHONPATH=. python benchmarks/uncertainty.py [--duration 4] [--rate 1000] [--replicates 100]
        [--draws 500] [--chains 4] [--skip posterior]

One fit (noise model as `twfbip fit`), then: the profile of every free value (one batch per grid
step; wall time, compile included, per value), the parametric bootstrap (`--replicates` refits in
chunks, compile included, against the fit's own wall time) and NUTS (draws per second, R-hat,
ESS). Each number is printed with the load average, since the machine may be shared.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import twfbip_jax as tj
from experiments.fit_benchmark import make_log
from sysid.problem.experiment import Experiment
from sysid.problem.free import build_free
from sysid.problem.noise import fit_noise
from sysid.problem.residuals import Problem
from sysid.solvers.lm import levenberg_marquardt
from sysid.uncertainty.bootstrap import bootstrap
from sysid.uncertainty.profile import covariance_z, profile_problem


def load() -> str:
    return open("/proc/loadavg").read().split()[0]


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--duration", type=float, default=4.0)
    p.add_argument("--rate", type=float, default=1000.0)
    p.add_argument("--replicates", type=int, default=100)
    p.add_argument("--chunk", type=int, default=50)
    p.add_argument("--draws", type=int, default=500)
    p.add_argument("--chains", type=int, default=4)
    p.add_argument("--skip", action="append", default=[], choices=("profile", "bootstrap", "posterior"))
    a = p.parse_args()
    log, truth = make_log(a.duration, a.rate, 1)
    exp = Experiment(log, model=tj.Model(rig=tj.Clamped()))
    free = build_free("zeta,gamma", [exp])
    started = time.perf_counter()
    problem, out, _ = fit_noise(Problem.build([exp], free), [exp], np.zeros((1, len(free))), levenberg_marquardt)
    fit_s = time.perf_counter() - started
    print(f"fit {a.duration:g} s at {a.rate:g} Hz, {len(free)} values: {fit_s:.1f} s (compile included), "
          f"{out.iterations} iterations; load {load()}")
    z_hat = np.asarray(out.z)
    if "profile" not in a.skip:
        prof = profile_problem(problem, free.labels, z_hat=z_hat)
        print(prof.summary())
        print(f"profile of {len(free)} values: {prof.seconds:.1f} s ({prof.seconds / len(free):.1f} s per value, "
              f"{prof.solves} batched solves, compile included); load {load()}")
    if "bootstrap" not in a.skip:
        boot = bootstrap(problem, z_hat, out.simulated, a.replicates, chunk=a.chunk)
        print(f"bootstrap {a.replicates} replicates (chunk {a.chunk}): {boot.seconds:.1f} s, compile included "
              f"({boot.seconds / fit_s:.2f}x the fit), {int(boot.converged.sum())} converged; load {load()}")
        dvalues = np.abs(np.diag(np.asarray(jax.jacfwd(free.values)(jnp.asarray(z_hat)))))
        wald = dvalues * np.sqrt(np.diag(covariance_z(out.J, 1.0)))
        print("  bootstrap stderr / Wald stderr:", dict(zip(free.labels, np.round(boot.stderr / wald, 3).tolist())))
    if "posterior" not in a.skip:
        from sysid.uncertainty.posterior import sample_problem

        chains = sample_problem(problem, z_hat, covariance_z(out.J, 1.0), chains=a.chains, draws=a.draws, warmup=200)
        s = chains.summary_json()
        print(f"NUTS {a.chains} chains x {a.draws} draws: {chains.seconds:.1f} s compile included, "
              f"{s['draws_per_second']:.3g} draws/s, R-hat max {max(s['rhat'].values()):.4f}, ESS min "
              f"{min(s['ess'].values()):.0f}, {s['divergences']} divergences; load {load()}")


if __name__ == "__main__":
    main()
