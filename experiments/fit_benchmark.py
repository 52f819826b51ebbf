"""Benchmark of `twfbip fit`'s solver: the clamped-rig six-parameter fit.

A 4 s, 1 kHz synthetic log (linear chirp 2-60 Hz on both patches, 1.5 % noise)
made with known damping ratios and piezo gains away from the paper defaults; the
fit of `zeta` (four) and `gamma` (two) from the defaults, timed with the compile
and again without it (same compiled solver, same start). Optionally the same
residuals and Jacobian handed to `scipy.optimize.least_squares` as a baseline.

    twfbip study fit-benchmark [--duration 4] [--rate 1000] [--scipy] [--json out.json]
"""

from __future__ import annotations

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import twfbip_jax as tj
from sysid.problem.experiment import Experiment
from sysid.problem.free import build_free
from sysid.solvers.lm import levenberg_marquardt
from sysid.data.logs import Log
from sysid.problem.residuals import Problem, residual_jacobian, residual_vector
from sysid.results.result import summarize

ZETA_FACTORS = np.array([[1.4, 1.3], [1.5, 1.35]])
GAMMA_FACTORS = np.array([0.8, 0.85])
NOISE = 0.015
CLAMPED = tj.Model(rig=tj.Clamped())


def make_log(duration: float, rate: float, seed: int) -> tuple[Log, np.ndarray]:
    p0 = tj.Params.paper(2)
    truth = p0.replace(zeta=np.asarray(p0.zeta) * ZETA_FACTORS, gamma=np.asarray(p0.gamma) * GAMMA_FACTORS)
    t = np.arange(int(round(duration * rate)) + 1) / rate
    chirp = np.asarray(jax.vmap(tj.LinearChirp(1.0, 2.0, 60.0, duration))(jnp.asarray(t)))
    piezo = np.stack([chirp[:, 0], 0.8 * chirp[:, 1]], axis=1)
    outputs = ("w1_tip", "w2_tip")
    blank = Log("synthetic.csv", t, piezo, None, {n: np.zeros_like(t) for n in outputs})
    tight = tj.SolverOptions.from_names("tsit5", rtol=1e-9, atol=1e-13, max_steps=100_000)
    sim = Experiment(blank, model=CLAMPED, options=tight).simulate(truth, check=True)
    clean = np.asarray(tj.output_columns(sim, outputs))
    rng = np.random.default_rng(seed)
    measured = clean + rng.normal(size=clean.shape) * NOISE * clean.std(axis=0)
    log = Log("synthetic.csv", t, piezo, None, {n: measured[:, j] for j, n in enumerate(outputs)})
    return log, np.concatenate([np.asarray(truth.zeta).ravel(), np.asarray(truth.gamma)])


def scipy_baseline(problem: Problem, z0: np.ndarray) -> dict:
    """`scipy.optimize.least_squares` (trust-region reflective) on the same compiled
    residuals (`residual_vector`) and forward-mode Jacobian (`residual_jacobian`)."""
    from scipy.optimize import least_squares

    fun = lambda z: np.asarray(residual_vector(jnp.asarray(z), problem))
    jac = lambda z: np.asarray(residual_jacobian(jnp.asarray(z), problem)[1])
    fun(z0), jac(z0)  # compile outside the timing
    started = time.perf_counter()
    sol = least_squares(fun, z0, jac=jac, method="trf", x_scale="jac")
    return dict(wall_s=time.perf_counter() - started, nfev=int(sol.nfev), njev=int(sol.njev or 0),
                status=int(sol.status), message=str(sol.message), z=sol.x, cost=float(sol.cost))


def run(duration: float = 4.0, rate: float = 1000.0, seed: int = 1, scipy: bool = False) -> dict:
    """Make the log, fit it twice (with and without the compile), optionally against scipy; the numbers."""
    print(f"making a {duration:g} s, {rate:g} Hz clamped log ...", file=sys.stderr, flush=True)
    log, truth = make_log(duration, rate, seed)
    exp = Experiment(log, model=CLAMPED)
    free = build_free("zeta,gamma", [exp])
    problem = Problem.build([exp], free)
    z0 = np.zeros((1, len(free)))

    print("fit 1 (compiles) ...", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    out = levenberg_marquardt(problem, z0)
    with_compile = time.perf_counter() - t0
    print("fit 2 (compiled) ...", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    out2 = levenberg_marquardt(problem, z0)
    without_compile = time.perf_counter() - t0
    result = summarize(problem, [exp], out2)
    rows = []
    for label, est, se, true in zip(result.labels, result.values, result.stderr, truth):
        rows.append(dict(label=label, truth=float(true), estimate=float(est), stderr=float(se),
                         rel_error=float(est / true - 1), error_in_stderr=float((est - true) / se)))
    report = dict(
        duration_s=duration, rate_hz=rate, samples=len(log), noise=NOISE,
        wall_s_with_compile=with_compile, wall_s_without_compile=without_compile,
        iterations=out2.iterations, converged=out2.converged, message=out2.message,
        fit_percent=result.fit_percent, parameters=rows, device=str(jax.devices()[0]),
    )
    if scipy:
        print("scipy.optimize.least_squares ...", file=sys.stderr, flush=True)
        base = scipy_baseline(problem, z0[0])
        values = np.asarray(free.values(jnp.asarray(base.pop("z"))))
        base["max_abs_difference_in_stderr"] = float(np.max(np.abs(values - result.values) / result.stderr))
        report["scipy_trf"] = base
    return report


def format_report(report: dict) -> str:
    """The benchmark's numbers as the lines a person reads."""
    lines = [
        f"{report['samples']} samples; LM: {report['wall_s_with_compile']:.1f} s with compile, "
        f"{report['wall_s_without_compile']:.1f} s without, {report['iterations']} iterations, {report['message']}",
        f"{'parameter':<10} {'truth':>12} {'estimate':>12} {'stderr':>10} {'rel err':>9} {'err/se':>7}",
    ]
    for r in report["parameters"]:
        lines.append(f"{r['label']:<10} {r['truth']:12.5g} {r['estimate']:12.5g} {r['stderr']:10.3g} "
                     f"{100 * r['rel_error']:8.3f}% {r['error_in_stderr']:7.2f}")
    lines.append("fit percent: " + ", ".join(f"{k} {v:.2f} %" for k, v in report["fit_percent"].items()))
    if "scipy_trf" in report:
        b = report["scipy_trf"]
        lines.append(f"scipy least_squares (trf, compiled residuals/Jacobian): {b['wall_s']:.1f} s, {b['nfev']} residual "
                     f"and {b['njev']} Jacobian evaluations, status {b['status']}; estimates within "
                     f"{b['max_abs_difference_in_stderr']:.2g} stderr of LM's")
    return "\n".join(lines)
