"""Multiple-shooting fit of a balancing log: wall time, iterations, estimates, defects, memory.

    python benchmarks/shooting.py --segment 0.5 [--t1 6 --rate 1000 --modes 2] [--log /tmp/balance.csv]

The log is the `balance` scenario (digital LQR at 200 Hz, motor dither, piezo chirps)
simulated at tight tolerances with known parameters away from the defaults, 1.5 % noise
on every output; it is written once to `--log` and reused. The fit frees
`K_t, K_B, zeta, gamma` (R_a fixed) and replays the held voltages (`hold=True`).
Wall time is from building the problem to the summary, compile included; CPU time
the process's over the same span (the number to compare on a loaded machine); peak
memory the process's maximum resident set. One segment length per process, so each
measurement includes its own compile. XLA compiles as the CLI has it compile
(`twfbip_jax.use_fast_compile`) unless `--fusion-emitters`. Results: BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time

# The deadlock once seen here (jaxlib's batched LAPACK under XLA's threads) is avoided by
# the shooting model's pure-XLA Cholesky (docs/shooting.md); OpenBLAS single-threaded as
# the CLI runs it.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

TRUTH = dict(K_t=0.024, K_B=0.023, zeta_factor=1.3, gamma_factor=0.85)
OUTPUTS = ("X", "Y", "phi", "theta1", "theta2", "w1_tip", "w2_tip", "Fs", "i1", "i2")
NOISE = 0.015


def truth_params(n):
    import twfbip_jax as tj

    p0 = tj.Params.paper(n)
    return p0.replace(K_t=TRUTH["K_t"], K_B=TRUTH["K_B"], zeta=np.asarray(p0.zeta) * TRUTH["zeta_factor"],
                      gamma=np.asarray(p0.gamma) * TRUTH["gamma_factor"])


def balancing_log(path, t1, rate, n, seed=0):
    """The noisy balancing log (written to `path`, reused when it exists)."""
    import twfbip_jax as tj
    from sysid.data.logs import load_log, write_log
    from twfbip_jax.control.digital import simulate_digital

    if os.path.exists(path):
        return load_log(path)
    scenario = tj.SCENARIOS["balance"]
    t = np.arange(int(round(t1 * rate)) + 1) / rate
    tight = tj.SolverOptions.from_names("tsit5", rtol=1e-9, atol=1e-13)
    sim = simulate_digital(truth_params(n), scenario.piezo(t1), scenario.controller(tj.Params.paper(n), t1),
                           options=tight, ts=t, y0=tj.full_state(tj.Robot(), n, dict(scenario.initial)))
    clean = np.asarray(tj.output_columns(sim, OUTPUTS))
    rng = np.random.default_rng(seed)
    noisy = clean + rng.normal(size=clean.shape) * NOISE * clean.std(axis=0)
    write_log(path, t, {k: noisy[:, j] for j, k in enumerate(OUTPUTS)}, piezo=np.asarray(sim.piezo_voltage),
              motor=np.asarray(sim.motor_voltage))
    return load_log(path)


def _cpu() -> float:
    """CPU seconds of this process (all threads): the load-independent cost."""
    u = resource.getrusage(resource.RUSAGE_SELF)
    return u.ru_utime + u.ru_stime


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--segment", type=float, default=0.5)
    ap.add_argument("--t1", type=float, default=6.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--modes", type=int, default=2)
    ap.add_argument("--log", default="/tmp/twfbip_balance_6s_1kHz.csv")
    ap.add_argument("--json", default=None)
    ap.add_argument("--fusion-emitters", action="store_true",
                    help="keep XLA:CPU's default emitters (without it, as the CLI: twfbip_jax.use_fast_compile)")
    a = ap.parse_args(argv)

    import twfbip_jax as tj

    fast_compile = False if a.fusion_emitters else tj.use_fast_compile()
    from sysid.shooting import multiple as shooting
    from sysid.problem.experiment import Experiment
    from sysid.problem.free import build_free

    log = balancing_log(a.log, a.t1, a.rate, a.modes)
    load0 = os.getloadavg()
    started, cpu0 = time.perf_counter(), _cpu()
    exp = Experiment(log, model=tj.Model(), n_modes=a.modes)
    free = build_free("K_t,K_B,zeta,gamma", [exp])
    fit = shooting.fit([exp], free, a.segment, hold=True, progress=True)
    result = shooting.summarize(fit, [exp])
    wall = time.perf_counter() - started
    truth = truth_params(a.modes)
    true = np.concatenate([[TRUTH["K_t"], TRUTH["K_B"]], np.ravel(truth.zeta), np.ravel(truth.gamma)])
    z = (result.values - true) / result.stderr
    row = dict(segment_s=a.segment, segments=fit.problem.n_segments, wall_s=round(wall, 1),
               iterations=fit.iterations, rounds=[(mu, it, dm) for mu, it, dm, _, _ in fit.rounds],
               converged=fit.converged, max_defect=fit.max_defect,
               error_in_stderr=dict(zip(result.labels, np.round(z, 2).tolist())),
               cpu_s=round(_cpu() - cpu0, 1), elemental_emitters=fast_compile,
               peak_rss_mib=round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 0),
               load_before=load0, load_after=os.getloadavg())
    print(json.dumps(row))
    if a.json:
        with open(a.json, "a") as fh:
            fh.write(json.dumps(row) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
