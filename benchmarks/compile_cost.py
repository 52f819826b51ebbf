"""What a run's compile costs: the outputs asked for, and XLA's backend optimisation level.

One `simulate` of a rig (0.5 s of a 2-40 Hz piezo chirp, the paper's motor law, 101
samples, default options), lowered and compiled six ways: every output field
(`fields=None`, what `twfbip simulate` writes), only the tip deflections (what a fit of
tip logs reads), and every field with XLA's backend at optimisation level 0 without LLVM's
expensive passes; each of these also with XLA:CPU's elemental emitters instead of its MLIR
fusion emitters (`xla_cpu_use_fusion_emitters=false`: what `twfbip_jax.use_fast_compile`
sets, the CLI and the test suite with it; the suite also at level 0). Per variant: trace and
lower [s], XLA compile wall and CPU [s] (CPU is steadier on a loaded machine), StableHLO
lines and the steady time of one run [ms] (best of 5). Run:
`python benchmarks/compile_cost.py [--rig robot] [--n 2]`.
"""

from __future__ import annotations

import argparse
import resource
import time

import jax
import jax.numpy as jnp
import numpy as np

import twfbip_jax as tj
from twfbip_jax.integration import simulate as S
from common import header

LOW = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}
ELEMENTAL = {"xla_cpu_use_fusion_emitters": False}


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rig", default="robot", choices=sorted(tj.RIGS))
    ap.add_argument("--n", type=int, default=2)
    a = ap.parse_args()
    print(header(f", {a.rig}, n = {a.n}"), flush=True)
    p = tj.Params.paper(a.n)
    model = tj.Model(rig=tj.RIGS[a.rig]())
    piezo, motor = tj.LinearChirp([1.0, 0.8], 2.0, 40.0, 0.5), tj.PaperLaw()
    y0 = tj.reduce_state(model.rig, a.n, tj.full_state(model.rig, a.n, None))
    ts = jnp.linspace(0.0, 0.5, 101)
    tolerances = (jnp.asarray(1e-8), jnp.asarray(1e-10), None, jnp.asarray(np.pi / 2))
    print("\n| fields | XLA options | trace + lower [s] | compile wall [s] | compile CPU [s] | StableHLO lines | run [ms] "
          "| tips' largest difference / largest tip |")
    print("|---|---|---|---|---|---|---|---|")
    variants = (("all", S.OPTIONAL_FIELDS, {}), ("tip_deflection", ("tip_deflection",), {}), ("all", S.OPTIONAL_FIELDS, LOW))
    variants += tuple((label, fields, {**options, **ELEMENTAL}) for label, fields, options in variants)
    reference = None
    for label, fields, options in variants:
        run = jax.jit(lambda params: S._solve(model, tj.SolverOptions(), params, piezo, motor, y0, ts, 0.5,
                                              tolerances, fields))
        t = time.perf_counter()
        lowered = run.lower(p)
        traced = time.perf_counter() - t
        t, c = time.perf_counter(), _cpu()
        compiled = lowered.compile(compiler_options=options) if options else lowered.compile()
        wall, cpu = time.perf_counter() - t, _cpu() - c
        tips = np.asarray(jax.block_until_ready(compiled(p))[0]["tip_deflection"])
        if reference is None:
            reference = tips
        differs = float(np.max(np.abs(tips - reference)) / np.max(np.abs(reference)))
        best = np.inf
        for _ in range(5):
            t = time.perf_counter()
            jax.block_until_ready(compiled(p))
            best = min(best, time.perf_counter() - t)
        named = " + ".join(n for n, on in (("-O0", "xla_backend_optimization_level" in options),
                                           ("elemental", "xla_cpu_use_fusion_emitters" in options)) if on)
        print(f"| {label} | {named or 'default'} | {traced:.2f} | {wall:.2f} | {cpu:.2f} "
              f"| {len(lowered.as_text().splitlines())} | {best * 1e3:.1f} | {differs:.1e} |", flush=True)
    print(header(" (end)"))


if __name__ == "__main__":
    main()
