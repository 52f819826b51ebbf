"""Which diffrax solver for the robot: explicit vs implicit vs the modal split, at n = 2 and n = 8.

Straight scenario, `--t1` (default 2 s), `--rtol` (default 1e-8, atol = rtol / 100). For each
solver (`SOLVERS` names: `split` is KenCarp5 on the beams' modal split, `auto` the automatic
choice): compile time, steady wall time (best of 3), steps taken and the error of the tip
deflection and tilt against a Dopri8 reference at rtol 1e-12. Also the FLOPs of one
vector-field evaluation (XLA's cost analysis).
Run: `python benchmarks/solvers.py [--modes 2 8] [--solvers dopri8 split] [--t1 0.5] [--rtol 1e-8 1e-6]`.
`--split-check` instead compares the split with Dopri8 (both at rtol 1e-10) at n = 1..8 on
every rig from a tilted, moving start over 0.02 s (tests/test_modal_split.py's case).
`--exponential-check` compares the exponential integrator at rtol 1e-8 with Dopri8 at rtol
1e-12 (on the clamped rig with its exact solution) at n = 1..8 on every rig over 0.05 s
(tests/test_exponential.py's case); `--modes` narrows the numbers of modes.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import jax
import numpy as np

import twfbip_jax as tj
from twfbip_jax.eom.dynamics import System, vector_field
from twfbip_jax.structure.model import Model


def _time(fn, repeats=3):
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        jax.block_until_ready(out.q)
        best = min(best, time.perf_counter() - t)
    return best, out


def vector_field_flops(n: int) -> float:
    p = tj.Params.paper(n)
    system = System.build(Model(), p, tj.Step(1.0), tj.PaperLaw())
    y = np.full(2 * (2 * n + 5), 1e-3)
    compiled = jax.jit(vector_field).lower(0.0, y, system).compile()
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    return float(cost["flops"])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--modes", type=int, nargs="+", default=[2, 8])
    ap.add_argument("--solvers", nargs="+", default=["tsit5", "dopri5", "dopri8", "kvaerno5"])
    ap.add_argument("--json", default=None)
    ap.add_argument("--t1", type=float, default=2.0)
    ap.add_argument("--rtol", type=float, nargs="+", default=[1e-8])
    ap.add_argument("--split-check", action="store_true")
    ap.add_argument("--exponential-check", action="store_true")
    a = ap.parse_args()
    if a.split_check:
        return split_check()
    if a.exponential_check:
        return exponential_check(a.modes if a.modes != [2, 8] else range(1, 9))
    print(f"# {platform.processor() or platform.machine()}, {jax.devices()[0].platform}, jax {jax.__version__}")
    rows = []
    for n in a.modes:
        p = tj.Params.paper(n)
        kw = dict(t1=a.t1, n_samples=201)
        options = lambda name, rtol, atol: tj.SolverOptions.from_names(name, rtol=rtol, atol=atol, max_steps=400_000)
        ref = tj.simulate(p, tj.Step(1.0), tj.PaperLaw(), options=options("dopri8", 1e-12, 1e-14), **kw)
        scale_w = float(np.max(np.abs(ref.tip_deflection)))
        scale_th = float(np.max(np.abs(ref.q[:, 3])))
        print(f"n = {n}: vector field {vector_field_flops(n):.0f} FLOPs per evaluation")
        for solver, rtol in [(s_, r_) for r_ in a.rtol for s_ in a.solvers]:
            run = lambda: tj.simulate(p, tj.Step(1.0), tj.PaperLaw(), options=options(solver, rtol, rtol / 100), **kw)
            t = time.perf_counter()
            first = run()
            jax.block_until_ready(first.q)
            t_first = time.perf_counter() - t
            steady, s = _time(run)
            err_w = float(np.max(np.abs(np.asarray(s.tip_deflection - ref.tip_deflection)))) / scale_w
            err_th = float(np.max(np.abs(np.asarray(s.q[:, 3] - ref.q[:, 3])))) / scale_th
            row = dict(n=n, solver=solver, rtol=rtol, compile_s=t_first - steady, steady_s=steady, steps=int(s.n_steps),
                       rel_err_tip=err_w, rel_err_theta=err_th)
            rows.append(row)
            print(f"  {solver:9s} rtol {rtol:.0e} compile {row['compile_s']:6.1f} s  steady {steady:7.3f} s  steps {row['steps']:6d}  "
                  f"rel err tip {err_w:.1e}  theta {err_th:.1e}")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(rows, fh, indent=1)


def split_check():
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
    import test_modal_split as case

    print("| rig | n | Dopri8 steps | split steps | worst difference / range |")
    print("|---|---|---|---|---|")
    for rig in ("robot", "planar", "clamped"):
        model = tj.Model.from_names(rig)
        for n in range(1, 9):
            (ys_e, _, st_e), (ys_s, _, st_s) = case._both(model, tj.Params.paper(n), case._start(model, n))
            print(f"| {rig} | {n} | {int(st_e)} | {int(st_s)} | {case._agreement(ys_s, ys_e):.1e} |", flush=True)


def exponential_check(modes):
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
    import diffrax
    import jax.numpy as jnp
    import test_exponential as case
    from twfbip_jax.integration.exact import solve_linear
    from twfbip_jax.integration.exponential import ExponentialRK

    print(f"rtol {case.RTOL:g} against a reference at {case.TIGHT:g} (clamped: the exact solution), {case.T1:g} s")
    print("| rig | n | reference steps | exponential steps | worst difference / range |")
    print("|---|---|---|---|---|")
    for rig in ("robot", "planar", "clamped"):
        model = tj.Model.from_names(rig)
        for n in modes:
            params, y0 = tj.Params.paper(n), case._start(model, n)
            ys, status, steps = case._solve(model, params, y0, ExponentialRK(), case.RTOL)
            if rig == "clamped":
                ref, ref_steps = solve_linear(case._system(model, params), y0, jnp.linspace(0.0, case.T1, case.SAMPLES)), "exact"
            else:
                ref, _, ref_steps = case._solve(model, params, y0, diffrax.Dopri8(), case.TIGHT)
                ref_steps = int(ref_steps)
            ok = "" if int(status) == 0 else f" (status {int(status)})"
            print(f"| {rig} | {n} | {ref_steps} | {int(steps)}{ok} | {case._agreement(ys, ref):.1e} |", flush=True)


if __name__ == "__main__":
    main()
