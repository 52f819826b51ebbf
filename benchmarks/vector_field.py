"""Cost of one vector-field evaluation: the fast path (heading frame, elimination) vs the autodiff reference.

Robot rig, straight-scenario inputs, motor reaction and self-weight off. `B` random
states through one `jit(vmap(...))`; the time per evaluation is the steady wall time
(best of `--repeats`) / `B`. Also the parts: mass matrix and conservative terms alone,
the factor and solves alone (the pure-XLA Cholesky of the other rigs' fast path vs LAPACK's),
and XLA's FLOP count of one unbatched evaluation.
Run: `python benchmarks/vector_field.py [--modes 2 8] [--batch 1024]`.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import jax.scipy.linalg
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
            ("fast path: body_frame + elimination", False, dynamics._terms_body_frame),
            ("reference: autodiff + LAPACK", True, dynamics._terms_autodiff),
        )
        for name, ref, terms in variants:
            acc = lambda q, qd, r=ref: accelerations(0.5, q, qd, system, reference=r)[0]
            total = per_eval(jax.jit(jax.vmap(acc)), (q, qd), a.batch, a.repeats)
            part = per_eval(jax.jit(jax.vmap(lambda q, qd, t=terms: t(q, qd, system))), (q, qd), a.batch, a.repeats)
            f = flops(acc, q[0], qd[0])
            print(f"  {name:36s} total {total:6.3f}   M + terms as arrays {part:6.3f}   FLOPs {f:8.0f}", flush=True)
        M = jax.vmap(lambda q, qd: dynamics._terms_body_frame(q, qd, system)[0])(q, qd)
        rhs = jnp.asarray(rng.normal(size=(a.batch, N, 2)))
        methods = {"pure-XLA loop": (small_linalg.cholesky, small_linalg.cho_solve),
                   "LAPACK": (jax.scipy.linalg.cho_factor, jax.scipy.linalg.cho_solve)}
        solves = {name: jax.jit(jax.vmap(lambda M, b, f=f, s=s: s(f(M), b))) for name, (f, s) in methods.items()}
        print("  factor + 2 solves: " + "   ".join(
            f"{name} {per_eval(fn, (M, rhs), a.batch, a.repeats):6.3f}" for name, fn in solves.items()))


if __name__ == "__main__":
    main()
