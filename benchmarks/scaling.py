"""How the cost of a batch of runs grows with the modes, the horizon and the batch size.

Mode rows: the straight scenario (1 V piezo steps, the paper's motor law), 2 s. Horizon
rows: n = 2, the robot held upright by the LQR under a piezo chirp (`held_upright`; the
open-loop straight run falls within about 4 s). Both: Dopri8 rtol 1e-8, atol 1e-10,
201 samples, from rest; batches of `--batch` draws (throughput.py's spread) through one
`jit(vmap(simulate))` on one CPU device. Per row: per-trajectory steady time (best of
`--repeats`), compile (`lower().compile()`), mean accepted steps, XLA's temporary
memory of the compiled batch per trajectory (`memory_analysis`), and the vector field's
cost per evaluation (batch 1024 of random states) with XLA's FLOP count, so its FLOP rate
can be set against a float64 matmul on the same machine (printed first).
Batch rows (`--batches`, n = 2, 2 s): the same straight runs through `simulate_ensemble` on
one device with each run reduced to its metrics inside the compiled call (chunks of at most
`--chunk` runs), so that batches up to 1e5 fit in memory; per trajectory steady time and the
host's peak resident memory after the row (`resource.getrusage`). Batches of `ONCE_ABOVE` runs
or more are timed once: their chunk program is the one the row before compiled (same chunk
size), so the one call is steady, and its compile column is blank.
Run: `python benchmarks/scaling.py [--modes 1 2 4 8] [--horizons 1 2 4 8 16] [--batch 256]
[--batches 1 16 256 4096 100000] [--solvers dopri8 split exponential auto] [--accuracy]` (an empty
list skips those rows; `--solvers`: the mode rows' solvers side by side, `SOLVERS` names, each
at rtol 1e-8 or at its own as `name:rtol` (atol = rtol / 100); `split`
is KenCarp5 on the beams' modal split, `exponential` ETDRK4 with the beams' linear part exact).
`--accuracy` adds to each mode row the error of the batch against the same draws solved by
Dopri8 at rtol 1e-12, atol 1e-14 (one more compile per n): the worst over draws and samples of
the tip deflection's and of the tilt's difference, relative to the reference's maximum.
"""

from __future__ import annotations

import argparse
import resource
import time

import jax
import jax.numpy as jnp
import numpy as np

import twfbip_jax as tj
from twfbip_jax.eom.dynamics import Model, System, accelerations
from common import header, timed
from throughput import SPREAD


def matmul_gflops(size: int = 1024, repeats: int = 5) -> float:
    a = jnp.asarray(np.random.default_rng(0).normal(size=(size, size)))
    f = jax.jit(lambda x: x @ x)
    _, best = timed(lambda: f(a), repeats)
    return 2 * size**3 / best / 1e9


def field_cost(n: int, batch: int = 1024, repeats: int = 20) -> tuple[float, float]:
    """(us per evaluation per state, XLA FLOPs per evaluation) of the default vector field."""
    p = tj.Params.paper(n)
    system = System.build(Model(), p, tj.Step(1.0), tj.PaperLaw())
    N = 2 * n + 5
    rng = np.random.default_rng(0)
    q, qd = (jnp.asarray(rng.normal(size=(batch, N)) * s) for s in (0.3, 1.0))
    acc = lambda q, qd: accelerations(0.5, q, qd, system)[0]
    run = jax.jit(jax.vmap(acc))
    us = timed(lambda: run(q, qd), repeats)[1] / batch * 1e6
    cost = jax.jit(acc).lower(q[0], qd[0]).compile().cost_analysis()
    return us, float((cost[0] if isinstance(cost, list) else cost)["flops"])


def held_upright(t1: float):
    """Inputs of the horizon rows: a 1-20 Hz piezo chirp over the whole run with the LQR
    holding the robot up (`balancing_controller`, designed on the defaults), so that a long
    run keeps working to its end; the open-loop straight run falls within about 4 s and
    its solve stops there."""
    from twfbip_jax.control.lqr import balancing_controller

    return tj.LinearChirp([1.0, 1.0], 1.0, 20.0, t1), balancing_controller(tj.Params.paper(2))


def batch_row(n: int, t1: float, batch: int, repeats: int, inputs=None, solver: str = "dopri8", rtol: float = 1e-8,
              atol: float = 1e-10) -> dict:
    draws = tj.sample_params(tj.Params.paper(n), batch, SPREAD, seed=0)
    inputs = (tj.Step(1.0), tj.PaperLaw()) if inputs is None else inputs
    options = tj.SolverOptions.from_names(solver, rtol=rtol, atol=atol, max_steps=400_000)
    run = jax.jit(jax.vmap(lambda p: tj.simulate(p, *inputs, t1=t1, n_samples=201, options=options, check=False)))
    t = time.perf_counter()
    compiled = run.lower(draws).compile()
    compile_s = time.perf_counter() - t
    mem = compiled.memory_analysis()
    temp = getattr(mem, "temp_size_in_bytes", float("nan")) if mem is not None else float("nan")
    best = np.inf
    for _ in range(max(repeats, 1)):
        t = time.perf_counter()
        sim = jax.block_until_ready(compiled(draws))
        best = min(best, time.perf_counter() - t)
    return dict(per=best / batch, compile=compile_s, steps=float(np.mean(np.asarray(sim.n_steps))),
                temp=temp / batch, sim=sim)


def batch_error(sim, reference) -> tuple[float, float]:
    """(tip deflection, tilt theta1) error of a batch against its reference, relative to the reference's maximum."""
    err = lambda a, b: float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / np.max(np.abs(np.asarray(b))))
    return err(sim.tip_deflection, reference.tip_deflection), err(sim.q[..., 3], reference.q[..., 3])


ONCE_ABOVE = 20_000


def ensemble_row(batch: int, chunk: int, repeats: int) -> dict:
    from twfbip_jax.ensembles.metrics import run_metrics

    draws = tj.sample_params(tj.Params.paper(2), batch, SPREAD, seed=0)
    chunk = min(chunk, batch)
    run = lambda: tj.simulate_ensemble(draws, tj.Step(1.0), tj.PaperLaw(), t1=2.0, n_samples=201, chunk_size=chunk,
                                       n_devices=1, progress=False, reduce=run_metrics)
    # A batch of many chunks reuses the chunk program an earlier row compiled in this process,
    # so its one call is already steady; repeating it would only double a long row.
    once = batch >= ONCE_ABOVE
    first, best = timed(run, 0 if once else repeats)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    if once:
        return dict(per=first / batch, compile=float("nan"), chunk=chunk, rss=rss)
    return dict(per=best / batch, compile=max(first - best, 0.0), chunk=chunk, rss=rss)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--modes", type=int, nargs="*", default=[1, 2, 4, 8])
    ap.add_argument("--horizons", type=float, nargs="*", default=[1.0, 2.0, 4.0, 8.0, 16.0])
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--batches", type=int, nargs="*", default=[1, 16, 256, 4096, 100_000],
                    help="batch sizes of the ensemble rows (n = 2, 2 s; default 1 16 256 4096 100000)")
    ap.add_argument("--chunk", type=int, default=1024, help="runs per compiled call in the batch rows")
    ap.add_argument("--solvers", nargs="+", default=["dopri8"],
                    help="solvers of the mode rows (SOLVERS names: dopri8, split, exponential, auto), side by side")
    ap.add_argument("--accuracy", action="store_true",
                    help="mode rows: the error against Dopri8 at rtol 1e-12 on the same draws")
    a = ap.parse_args()
    print(header(f", batch {a.batch}"))
    print(f"float64 matmul 1024 x 1024: {matmul_gflops():.1f} GFLOP/s")
    accuracy = " rel. err tip | rel. err theta |" if a.accuracy else ""
    print("\n| n | t1 [s] | solver | per trajectory [ms] | compile [s] | steps | XLA temporaries per trajectory [kB] "
          "| field [us/eval] | field FLOPs | field GFLOP/s |" + accuracy)
    print("|---|---|---|---|---|---|---|---|---|---|" + "---|" * (2 if a.accuracy else 0))
    for n in a.modes:
        reference = batch_row(n, 2.0, a.batch, 0, solver="dopri8", rtol=1e-12, atol=1e-14)["sim"] if a.accuracy else None
        us, flops = field_cost(n)
        for solver in a.solvers:
            # `name:rtol` runs a solver at its own tolerance (atol = rtol / 100).
            name, _, rtol = solver.partition(":")
            tol = dict(rtol=float(rtol), atol=float(rtol) / 100) if rtol else {}
            r = batch_row(n, 2.0, a.batch, a.repeats, solver=name, **tol)
            errors = " {:.1e} | {:.1e} |".format(*batch_error(r["sim"], reference)) if a.accuracy else ""
            print(f"| {n} | 2 | {solver} | {r['per'] * 1e3:.2f} | {r['compile']:.1f} | {r['steps']:.0f} | {r['temp'] / 1e3:.1f} "
                  f"| {us:.3f} | {flops:.0f} | {flops / us / 1e3:.2f} |" + errors, flush=True)
    if a.horizons:
        print("\nHorizon rows: n = 2, the robot held upright by the LQR under a 1-20 Hz piezo chirp (`held_upright`).")
        print("\n| t1 [s] | per trajectory [ms] | per trajectory per second simulated [ms] | compile [s] | steps "
              "| XLA temporaries per trajectory [kB] |")
        print("|---|---|---|---|---|---|")
        for t1 in a.horizons:
            r = batch_row(2, t1, a.batch, a.repeats, held_upright(t1))
            print(f"| {t1:g} | {r['per'] * 1e3:.2f} | {r['per'] * 1e3 / t1:.2f} | {r['compile']:.1f} | {r['steps']:.0f} "
                  f"| {r['temp'] / 1e3:.1f} |", flush=True)
    if a.batches:
        print("\n| batch | chunk | per trajectory [ms] | compile [s] | peak host RSS [GB] |")
        print("|---|---|---|---|---|")
        for b in a.batches:
            r = ensemble_row(b, a.chunk, a.repeats)
            print(f"| {b} | {r['chunk']} | {r['per'] * 1e3:.2f} | {r['compile']:.1f} | {r['rss'] / 1e9:.2f} |",
                  flush=True)
    print(header(" (end)"))


if __name__ == "__main__":
    main()
