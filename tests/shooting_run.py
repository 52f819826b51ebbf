"""The multiple-shooting fits of tests/test_shooting.py, run as a script on one host device.

`python tests/shooting_run.py balance|clamped OUT.json [LOG.csv]`. The test session's
conftest gives jax two host devices (for the ensemble tests); under that setting the
vmapped segment Jacobians (batched LAPACK Cholesky in the vector field) were seen to
deadlock in jaxlib 0.10.2 (twice, all threads idle in the compiled loop), while the same
fit on one device runs. The same deadlock was then seen on one device too (the 6 s benchmark, after 14 CPU
minutes): the two XLA CPU worker threads idle inside jaxlib's LAPACK kernels, the main
thread waiting. The working hypothesis is concurrent LAPACK custom calls (the
`ensemble` tests avoid LAPACK under `shard_map` for the same reason), so the child also
runs XLA single-threaded (`SERIAL_XLA_FLAGS`). The tests check the JSON it writes.
"""

from __future__ import annotations

import json
import sys

import numpy as np

#: XLA CPU flags of the child: one host device, no intra-op threads (no concurrent LAPACK calls).
SERIAL_XLA_FLAGS = ("--xla_cpu_multi_thread_eigen=false", "intra_op_parallelism_threads=1")


def balance(out, log_path):
    import twfbip_jax as tj
    from sysid import shooting
    from sysid.experiment import Experiment
    from sysid.free import build_free
    from sysid.logs import load_log

    exp = Experiment(load_log(log_path), model=tj.Model(), n_modes=1)
    free = build_free("K_t,K_B,zeta,gamma", [exp])
    fit = shooting.fit([exp], free, 0.25, hold=True)
    result = shooting.summarize(fit, [exp])
    report = shooting.report(fit)
    return dict(labels=result.labels, values=result.values.tolist(), stderr=result.stderr.tolist(),
                converged=fit.converged, max_defect=fit.max_defect, segments=fit.problem.n_segments,
                fit_percent=result.fit_percent, identifiability=result.identifiability.status,
                report_segments=len(report["segment_states"]), report_defect=report["max_defect"])


def clamped(out, _):
    import jax.numpy as jnp

    import twfbip_jax as tj
    from sysid import shooting
    from sysid.experiment import Experiment, simulated_outputs
    from sysid.free import build_free
    from sysid.lm import levenberg_marquardt
    from sysid.logs import Log
    from sysid.residuals import Problem
    from sysid.result import summarize

    p0 = tj.Params.paper(1)
    truth = p0.replace(zeta=np.asarray(p0.zeta) * 1.4, gamma=np.asarray(p0.gamma) * 0.8)
    t = np.arange(241) / 400.0
    chirp = np.asarray(jnp.stack([tj.LinearChirp(1.0, 2.0, 30.0, 0.6)(jnp.asarray(tk)) for tk in t]))
    piezo = np.stack([chirp[:, 0], 0.8 * chirp[:, 1]], axis=1)
    model = tj.Model(rig=tj.Clamped())
    tight = tj.SolverOptions.from_names("tsit5", rtol=1e-9, atol=1e-13)
    blank = Log("clamped.csv", t, piezo, None, {"w1_tip": t * 0, "w2_tip": t * 0})
    sim = Experiment(blank, model=model, n_modes=1, options=tight).simulate(truth)
    clean = np.asarray(simulated_outputs(sim, ("w1_tip", "w2_tip")))
    noisy = clean + np.random.default_rng(3).normal(size=clean.shape) * 0.015 * clean.std(axis=0)
    exp = Experiment(Log("clamped.csv", t, piezo, None, {"w1_tip": noisy[:, 0], "w2_tip": noisy[:, 1]}),
                     model=model, n_modes=1)
    # Single shooting with the initial state free: what multiple shooting solves once its defects vanish.
    free_single = build_free("zeta,gamma,y0.q1_1,y0.q2_1,y0.q1_1_dot,y0.q2_1_dot", [exp])
    problem = Problem.build([exp], free_single)
    single = summarize(problem, [exp], levenberg_marquardt(problem, np.zeros((1, len(free_single)))))
    fit = shooting.fit([exp], build_free("zeta,gamma", [exp]), 0.2, hold=False)
    multi = shooting.summarize(fit, [exp])
    return dict(labels=multi.labels, multi=multi.values.tolist(), multi_se=multi.stderr.tolist(),
                single=[single.estimate(k) for k in multi.labels], single_se=[single.standard_error(k) for k in multi.labels],
                converged=fit.converged, segments=fit.problem.n_segments)


if __name__ == "__main__":
    kind, out = sys.argv[1], sys.argv[2]
    data = {"balance": balance, "clamped": clamped}[kind](out, sys.argv[3] if len(sys.argv) > 3 else None)
    with open(out, "w") as fh:
        json.dump(data, fh)
