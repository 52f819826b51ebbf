"""Cost of one vector-field evaluation: the heading-frame field vs the blocks and the autodiff reference.

Robot rig, straight-scenario inputs, motor reaction and self-weight off. `B` random
states through one `jit(vmap(...))`; the time per evaluation is the steady wall time
(best of `--repeats`) / `B`. Also the parts: mass matrix and conservative terms alone,
the Cholesky/KKT solve alone, and XLA's FLOP count of one unbatched evaluation.
Run: `python benchmarks/vector_field.py [--modes 2 8] [--batch 1024]`.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

import twfbip_jax as tj
from twfbip_jax.eom import dynamics, small_linalg
from twfbip_jax.eom.dynamics import Model, System, accelerations
from common import header, timed


def per_eval(fn, args, B, repeats):
    return timed(lambda: fn(*args), repeats)[1] / B * 1e6  # us


def flops(fn, *args) -> float:
    cost = jax.jit(fn).lower(*args).compile().cost_analysis()
    return float((cost[0] if isinstance(cost, list) else cost)["flops"])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--modes", type=int, nargs="+", default=[2, 8])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=20)
    a = ap.parse_args()
    print(header(f", batch {a.batch}"))
    for n in a.modes:
        p = tj.Params.paper(n)
        system = System.build(Model(), p, tj.Step(1.0), tj.PaperLaw())
        N = 2 * n + 5
        rng = np.random.default_rng(0)
        q = jnp.asarray(rng.normal(size=(a.batch, N)) * 0.3)
        qd = jnp.asarray(rng.normal(size=(a.batch, N)))
        print(f"n = {n} (N = {N}), us per evaluation:")
        variants = (
            ("body_frame + elimination (default)", Model(), False),
            ("body_frame + LAPACK", Model(linear_solve="lapack"), False),
            ("blocks + LAPACK (sessions 3-5)", Model(mass_matrix="blocks", linear_solve="lapack"), False),
            ("autodiff + LAPACK (reference)", Model(), True),
        )
        for name, model, ref in variants:
            sys_v = System.build(model, p, tj.Step(1.0), tj.PaperLaw())
            acc = lambda q, qd, s=sys_v, r=ref: accelerations(0.5, q, qd, s, reference=r)[0]
            terms = dynamics._TERMS["autodiff" if ref else model.mass_matrix]
            total = per_eval(jax.jit(jax.vmap(acc)), (q, qd), a.batch, a.repeats)
            part = per_eval(jax.jit(jax.vmap(lambda q, qd, s=sys_v: terms(q, qd, s))), (q, qd), a.batch, a.repeats)
            f = flops(acc, q[0], qd[0])
            print(f"  {name:36s} total {total:6.3f}   M + terms as arrays {part:6.3f}   FLOPs {f:8.0f}", flush=True)
        M = jax.vmap(lambda q, qd: dynamics._terms_blocks(q, qd, system)[0])(q, qd)
        rhs = jnp.asarray(rng.normal(size=(a.batch, N, 2)))
        solves = {name: jax.jit(jax.vmap(lambda M, b, f=f, s=s: s(f(M), b))) for name, (f, s) in small_linalg.METHODS.items()}
        print("  factor + 2 solves: " + "   ".join(
            f"{name} {per_eval(fn, (M, rhs), a.batch, a.repeats):6.3f}" for name, fn in solves.items()))

if __name__ == "__main__":
    main()
