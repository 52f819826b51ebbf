"""Compile and steady time of the straight run on each path of the fast vector field.

The robot's KKT system is solved by block elimination in the heading frame; the planar
and clamped rigs factor `M` by the pure-XLA Cholesky (`eom.dynamics`). Straight scenario
(1 V steps, paper's motor law), 2 s, 201 samples, default options (Dopri8, rtol 1e-8,
atol 1e-10); batch 1 is `jit(simulate)`, batch B a `jit(vmap)` over B parameter draws.
Each is timed as trace + lower (`jit(...).lower`), XLA compile (`.compile()`) and steady
run; the steady runs of all rigs are interleaved, round by round, so that they see the
same load (best of `--repeats`). HLO size is the length of the lowered StableHLO text.
The autodiff-of-L reference is timed per evaluation in `benchmarks/vector_field.py`. Run:
`python benchmarks/compile_variants.py [--n 2] [--batches 1 64] [--rigs robot planar clamped]`.
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import numpy as np

import twfbip_jax as tj
from common import header

RIGS = ["robot", "planar", "clamped"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=2)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64])
    ap.add_argument("--rigs", nargs="+", default=RIGS, choices=RIGS)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    print(header(f", n = {a.n}"), flush=True)
    p = tj.Params.paper(a.n)
    piezo, motor = tj.Step(1.0), tj.PaperLaw()
    runs = []
    for B in a.batches:
        args = p if B == 1 else tj.sample_params(p, B, {"zeta": 0.2, "gamma": 0.2, "K_t": 0.2}, seed=0)
        for name in a.rigs:
            model = tj.Model.from_names(name)
            one = lambda q, model=model: tj.simulate(q, piezo, motor, model=model, check=False).q
            fn = jax.jit(one if B == 1 else jax.vmap(one))
            t0 = time.perf_counter()
            lowered = fn.lower(args)
            t1 = time.perf_counter()
            compiled = lowered.compile()
            t2 = time.perf_counter()
            hlo = len(lowered.as_text())
            jax.block_until_ready(compiled(args))
            runs.append(dict(B=B, name=name, lower=t1 - t0, compile=t2 - t1, hlo=hlo, fn=compiled, args=args, best=np.inf))
            print(f"  compiled batch {B} {name}: lower {t1 - t0:.1f} s, compile {t2 - t1:.1f} s, "
                  f"HLO {hlo / 1e3:.0f} kchar (load {os.getloadavg()[0]:.1f})", flush=True)
    for _ in range(a.repeats):
        for r in runs:
            t = time.perf_counter()
            jax.block_until_ready(r["fn"](r["args"]))
            r["best"] = min(r["best"], time.perf_counter() - t)
    print(f"# steady runs done, load {os.getloadavg()[0]:.1f}")
    print("| batch | rig (solve) | trace+lower [s] | XLA compile [s] | HLO [kchar] | steady per trajectory [ms] |")
    print("|---|---|---|---|---|---|")
    for r in runs:
        solve = "elimination" if r["name"] == "robot" else "Cholesky"
        print(f"| {r['B']} | {r['name']} ({solve}) | {r['lower']:.1f} | {r['compile']:.1f} | {r['hlo'] / 1e3:.0f} | "
              f"{r['best'] / r['B'] * 1e3:.1f} |")


if __name__ == "__main__":
    main()
