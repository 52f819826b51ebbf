"""Compile and steady time of one `straight` run (2 s) at default settings, n = 2 and 8.

Each `n` in a fresh process would be the cleanest compile measurement; here both run in
one process in sequence (different shapes, so each compiles on its first call).
Run: `python benchmarks/straight_run.py`.
"""

import time

import jax

import twfbip_jax as tj

for n in (2, 8):
    p = tj.Params.paper(n)
    s = tj.get_scenario("straight")
    run = lambda: tj.simulate(p, s.piezo(2.0), s.motor(), t1=2.0)
    t = time.perf_counter()
    jax.block_until_ready(run().q)
    first = time.perf_counter() - t
    steady = float("inf")
    for _ in range(3):
        t = time.perf_counter()
        sim = run()
        jax.block_until_ready(sim.q)
        steady = min(steady, time.perf_counter() - t)
    print(f"n = {n}: first call {first:.1f} s (compile {first - steady:.1f} s), steady {steady * 1e3:.0f} ms, "
          f"{int(sim.n_steps)} steps, fell {bool(sim.fell)}")
f = tj.natural_frequencies(tj.Params.paper(2), tj.Model(rig=tj.Clamped()))["freq_hz"]
print(f"clamped rig, n = 2, gravity and patch at defaults: {f[0]:.4f} Hz, {f[2]:.4f} Hz (each twice: two beams)")
