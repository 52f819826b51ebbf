"""Straight-run throughput per trajectory, gradient costs and compile times.

Straight scenario (1 V steps, paper's motor law), n = 2, 2 s, 201 samples, Dopri8,
rtol 1e-8, atol 1e-10. Batches of B parameter draws (zeta, gamma, K_t, 20 % lognormal)
through one `jit(vmap(simulate))`; per-trajectory time = steady wall time / B (best of
`--repeats`). Gradients on one trajectory: reverse mode (`jax.grad` of a tip-deflection
loss in zeta, gamma, K_t: 7 values) and forward mode (`jax.jacfwd` of the tip deflections
in zeta, gamma: 6 values, `adjoint=diffrax.ForwardMode()`, as a fit's Jacobian), each as a ratio to
the forward solve measured in the same process. Compile time = first call - steady.
Run: `python benchmarks/throughput.py [--batches 1 64 1024]`.
"""

from __future__ import annotations

import argparse

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

import twfbip_jax as tj
from common import header, timed

KW = dict(t1=2.0, n_samples=201)  # default options: Dopri8, rtol 1e-8, atol 1e-10
SPREAD = {"zeta": 0.2, "gamma": 0.2, "K_t": 0.2}  # relative sd of the lognormal draws


def batch_runner(piezo, motor):
    """One compiled `vmap` of the straight run over a batch of parameter draws (returns q)."""
    return jax.jit(jax.vmap(lambda q: tj.simulate(q, piezo, motor, check=False, **KW).q))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--n", type=int, default=2)
    a = ap.parse_args()
    print(header())
    p = tj.Params.paper(a.n)
    piezo, motor = tj.Step(1.0), tj.PaperLaw()

    for B in a.batches:
        draws = tj.sample_params(p, B, SPREAD, seed=0)
        run = batch_runner(piezo, motor)
        first, best = timed(lambda: run(draws), a.repeats if B < 1024 else 1)
        print(f"batch {B:5d}: {best / B * 1e3:8.3f} ms per trajectory  (steady {best:.3f} s, compile {first - best:.1f} s)")

    forward = jax.jit(lambda q: tj.simulate(q, piezo, motor, check=False, **KW).tip_deflection)
    f_first, f_best = timed(lambda: forward(p), a.repeats)

    def loss(theta):
        q = eqx.tree_at(lambda r: (r.zeta, r.gamma, r.K_t), p, theta)
        return jnp.sum((tj.simulate(q, piezo, motor, check=False, **KW).tip_deflection / 1e-5) ** 2)

    grad = jax.jit(jax.grad(loss))
    g_first, g_best = timed(lambda: grad((p.zeta, p.gamma, p.K_t)), a.repeats)

    def tips(theta):
        q = eqx.tree_at(lambda r: (r.zeta, r.gamma), p, theta)
        forward_mode = tj.SolverOptions(adjoint=diffrax.ForwardMode())
        return tj.simulate(q, piezo, motor, check=False, options=forward_mode, **KW).tip_deflection

    jac = jax.jit(jax.jacfwd(tips))
    j_first, j_best = timed(lambda: jac((p.zeta, p.gamma)), a.repeats)
    print(f"forward solve (1 run): {f_best * 1e3:.1f} ms, compile {f_first - f_best:.1f} s")
    print(f"reverse gradient (7 values): {g_best * 1e3:.1f} ms = {g_best / f_best:.2f}x forward, "
          f"compile {g_first - g_best:.1f} s")
    print(f"jacfwd (6 values): {j_best * 1e3:.1f} ms = {j_best / f_best:.2f}x forward, compile {j_first - j_best:.1f} s")


if __name__ == "__main__":
    main()
