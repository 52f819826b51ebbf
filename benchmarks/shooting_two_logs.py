"""Two logs fitted jointly by multiple shooting with a robust loss, against single shooting.

    python benchmarks/shooting_two_logs.py

Two clamped-rig logs (n = 1, 0.6 s at 400 Hz, each under its own pair of chirps), the
truth (`zeta` x1.4, `gamma` x0.8) simulated at `rtol 1e-10`, 1.5 % noise, and three
spikes of 20-30 sigma on the second log's `w2_tip`. Fitted with the Huber loss twice:
by multiple shooting (`sysid.fit`, segments of 0.2 s: each log's segments, weights and
noise sigmas its own) and by single shooting with both logs' initial states free, the
problem multiple shooting solves once its defects vanish. Printed: both estimates, their
difference in standard errors, the ratio of the standard errors and the outliers each
found (per log and column). The suite's `tests/test_shooting.py` checks one log; a
second one is another shape to compile (about 50 s), so it is checked here.
"""

from __future__ import annotations

import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np

SPIKES = {20: 20.0, 111: -30.0, 190: 25.0}  # sample of the second log's w2_tip: size in noise sigmas


def logs():
    import jax.numpy as jnp
    import twfbip_jax as tj
    from sysid.data.logs import Log
    from sysid.problem.experiment import Experiment

    p0 = tj.Params.paper(1)
    truth = p0.replace(zeta=np.asarray(p0.zeta) * 1.4, gamma=np.asarray(p0.gamma) * 0.8)
    t = np.arange(241) / 400.0
    model = tj.Model(rig=tj.Clamped())
    tight = tj.SolverOptions.from_names("tsit5", rtol=1e-10, atol=1e-14, max_steps=200_000)
    exps = []
    for k, (f0, f1, a2, seed) in enumerate(((2.0, 30.0, 0.8, 3), (5.0, 40.0, -0.6, 4))):
        chirp = np.asarray(jnp.stack([tj.LinearChirp(1.0, f0, f1, 0.6)(jnp.asarray(tk)) for tk in t]))
        piezo = np.stack([chirp[:, 0], a2 * chirp[:, 1]], axis=1)
        blank = Log(f"log{k}.csv", t, piezo, None, {"w1_tip": t * 0, "w2_tip": t * 0})
        sim = Experiment(blank, model=model, n_modes=1, options=tight, steps="adaptive").simulate(
            truth, fields=("tip_deflection",))
        clean = np.asarray(tj.output_columns(sim, ("w1_tip", "w2_tip")))
        noisy = clean + np.random.default_rng(seed).normal(size=clean.shape) * 0.015 * clean.std(axis=0)
        if k == 1:
            for i, size in SPIKES.items():
                noisy[i, 1] += size * 0.015 * clean[:, 1].std()
        exps.append(Experiment(Log(f"log{k}.csv", t, piezo, None, {"w1_tip": noisy[:, 0], "w2_tip": noisy[:, 1]}),
                               model=model, n_modes=1, steps="adaptive"))
    return exps, t


def main() -> int:
    import twfbip_jax as tj

    tj.use_fast_compile()
    import sysid
    from common import header
    from sysid.problem.free import build_free
    from sysid.problem.noise import fit_noise
    from sysid.problem.residuals import Problem
    from sysid.problem.robust import Loss
    from sysid.results.result import summarize
    from sysid.solvers.lm import levenberg_marquardt

    print(header(), flush=True)
    exps, t = logs()
    loss = Loss.parse("huber")
    free = build_free("zeta,gamma,y0.q1_1,y0.q2_1,y0.q1_1_dot,y0.q2_1_dot", exps)
    started = time.perf_counter()
    problem, out, noise = fit_noise(Problem.build(exps, free), exps, np.zeros((1, len(free))),
                                    lambda p, z: levenberg_marquardt(p, z), loss)
    single = summarize(problem, exps, out, noise_model=True, loss=loss)
    print(f"single shooting, initial states free: {time.perf_counter() - started:.1f} s, {noise.outliers.summary}")
    started = time.perf_counter()
    multi = sysid.fit(exps, "zeta,gamma", sysid.FitSettings(shooting=sysid.ShootingSettings(0.2), loss="huber"))
    found = {f"log{k}.{c}": v["outlier_times"] for k, log in enumerate(multi.extra["robust"]["logs"])
             for c, v in log.items() if v["outliers"]}
    print(f"multiple shooting: {time.perf_counter() - started:.1f} s, {len(multi.extra['iterations_per_round'])} "
          f"noise rounds, outliers at {found} (spikes at t = {[float(t[i]) for i in SPIKES]} in log1.w2_tip)")
    print("\n| value | multiple shooting | single shooting | difference [stderr] | stderr ratio |\n|---|---|---|---|---|")
    for label, m, se in zip(multi.labels, multi.values, multi.stderr):
        s, ss = single.estimate(label), single.standard_error(label)
        print(f"| `{label}` | {m:.6g} +- {se:.3g} | {s:.6g} +- {ss:.3g} | {(m - s) / ss:+.3f} | {se / ss:.3f} |")
    print("\n" + multi.analysis.summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
