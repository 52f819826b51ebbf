"""Straight-run time per trajectory (batch 1 and 64) of whatever checkout is on PYTHONPATH.

Run the same script against two checkouts one after the other on a quiet machine:
`PYTHONPATH=/path/to/old python benchmarks/against_checkout.py old` and
`PYTHONPATH=. python benchmarks/against_checkout.py new` (n = 2, 2 s, 201 samples,
default options, best of 3 steady calls of one `jit(vmap(simulate))`).
"""
import time, sys, jax, numpy as np
import twfbip_jax as tj
p = tj.Params.paper(2)
kw = dict(t1=2.0, n_samples=201)
try:
    tj.simulate(p, tj.Step(1.0), tj.PaperLaw(), check=False, **kw); extra = dict(check=False)
except TypeError:
    extra = {}
for B in (1, 64):
    draws = tj.sample_params(p, B, {"zeta": 0.2, "gamma": 0.2, "K_t": 0.2}, seed=0)
    run = jax.jit(jax.vmap(lambda q: tj.simulate(q, tj.Step(1.0), tj.PaperLaw(), **extra, **kw).q))
    jax.block_until_ready(run(draws)); best = 1e9
    for _ in range(3):
        t = time.perf_counter(); jax.block_until_ready(run(draws)); best = min(best, time.perf_counter() - t)
    print(sys.argv[1], "batch", B, f"{best / B * 1e3:.1f} ms/traj", flush=True)
