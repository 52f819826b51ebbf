"""Where a multiple-shooting fit's first minute goes: phase by phase, and the step's program.

    python benchmarks/shooting_phases.py [--t1 1] [--segment 0.25] [--modes 2] [--program]

The log is `benchmarks/shooting.py`'s balancing log, `--t1` seconds of it (written to
/tmp once). Phases, in the order `sysid.shooting.multiple.fit` runs them, each timed
with its compile: building the problem, the start states (`start_states`), the grid
check (`segment_grid`: the adaptive reference, then fixed steps), the first
Levenberg-Marquardt step (its trace and compile), and three more steps. Almost all of it
is tracing and XLA compiling, which do not depend on the log's length: a 1 s log shows
the cost of a 6 s one's first minute. `--program` then lowers and compiles the step's
`linearise` alone with all ten outputs and without the lateral force `Fs` (whose
accelerations are a second copy of the equations of motion in the program), and prints
the lowered program's size and the compile time of each. Results: BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def _program(problem, free, outputs):
    """Lowered size [lines] and compile time [s] of `linearise` on `outputs` only."""
    import jax
    import jax.numpy as jnp
    from sysid.shooting import multiple as ms

    keep = [problem.outputs.index(c) for c in outputs]
    seg = problem.segments
    seg = dataclasses.replace(
        seg, measured=seg.measured[..., keep], mask=seg.mask[..., keep], scale=seg.scale[:, keep],
        failed=seg.failed[:, keep], sensors=jax.tree.map(lambda a: a[:, keep], seg.sensors),
        select=seg.select[:, :, keep])
    problem = dataclasses.replace(problem, outputs=tuple(outputs), segments=seg)
    s, z = jnp.zeros((problem.n_segments, problem.state_size)), jnp.zeros(len(free))
    started = time.perf_counter()
    lowered = jax.jit(ms.linearise).lower(s, z, problem)
    traced = time.perf_counter() - started
    lines = lowered.as_text().count("\n")
    started = time.perf_counter()
    lowered.compile()
    return traced, lines, time.perf_counter() - started


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t1", type=float, default=1.0)
    ap.add_argument("--segment", type=float, default=0.25)
    ap.add_argument("--modes", type=int, default=2)
    ap.add_argument("--program", action="store_true")
    a = ap.parse_args(argv)

    import equinox as eqx
    import jax.numpy as jnp
    import shooting as bench
    import twfbip_jax as tj
    from sysid.problem.experiment import Experiment
    from sysid.problem.free import build_free
    from sysid.shooting import multiple as ms

    log = bench.balancing_log(f"/tmp/twfbip_balance_{a.t1:g}s_1kHz.csv", a.t1, 1000.0, a.modes)
    print(f"# {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; {a.t1:g} s log, segments of {a.segment:g} s, "
          f"n = {a.modes}", flush=True)
    clock = time.perf_counter
    started = clock()

    def phase(name, extra=""):
        nonlocal started
        now = clock()
        print(f"{name:<34} {now - started:7.1f} s {extra}", flush=True)
        started = now

    exp = Experiment(log, model=tj.Model(), n_modes=a.modes)
    free = build_free("K_t,K_B,zeta,gamma", [exp])
    problem = ms.build([exp], free, a.segment, hold=True)
    phase("build", f"({problem.n_segments} segments)")
    z = jnp.zeros(len(free))
    data = ms.sweep_data(problem, [exp], a.segment)
    S = ms.start_states(problem, [exp], a.segment, z, data)
    phase("start states")
    scale = ms.state_scales(problem, S)
    problem = eqx.tree_at(lambda p: p.state_scale, problem, jnp.asarray(scale))
    s = jnp.asarray(S / scale)
    fixed, steps = ms.segment_grid(problem, s, z, data)
    phase("grid check", f"({steps.substeps} substeps per sample)")
    problem = eqx.tree_at(lambda p: p.penalty, fixed, jnp.asarray(ms.PENALTIES[0]))
    ms.block_levenberg_marquardt(ms.linearise, s, z, problem, n_samples=problem.n_samples, max_steps=1)
    phase("first step (trace, compile, run)")
    ms.block_levenberg_marquardt(ms.linearise, s, z, problem, n_samples=problem.n_samples, max_steps=3)
    phase("3 steps, compiled")
    if a.program:
        columns = problem.outputs
        for outputs in (columns, tuple(c for c in columns if c != "Fs")):
            traced, lines, compiled = _program(problem, free, outputs)
            print(f"linearise on {','.join(outputs)}: trace + lower {traced:.1f} s, {lines} lines, "
                  f"compile {compiled:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
