"""CPU time of one clamped-rig fit (zeta, gamma; 1 s at 300 Hz), first call (compile) and second.

Runs on old and new checkouts alike (`PYTHONPATH=CHECKOUT python benchmarks/fit_cpu.py`);
`time.process_time` counts this process only, so other load disturbs it little.
"""
import time, numpy as np
import twfbip_jax as tj
from experiments.fit_benchmark import make_log
from sysid.problem.experiment import Experiment
from sysid.problem.free import build_free
from sysid.problem.residuals import Problem
try:
    from sysid.solvers.lm import levenberg_marquardt
except ImportError:
    from sysid.solvers.registry import levenberg_marquardt
log, truth = make_log(1.0, 300.0, 1)
try:
    exp = Experiment(log, model=tj.Model(rig=tj.Clamped()))
except TypeError:
    exp = Experiment(log, rig="clamped")
free = build_free("zeta,gamma", [exp]); problem = Problem.build([exp], free)
z0 = np.zeros((1, len(free)))
c, w = time.process_time(), time.perf_counter(); out = levenberg_marquardt(problem, z0); c1, w1 = time.process_time() - c, time.perf_counter() - w
c, w = time.process_time(), time.perf_counter(); out2 = levenberg_marquardt(problem, z0); c2, w2 = time.process_time() - c, time.perf_counter() - w
print(f"fit 1 s 300 Hz clamped zeta,gamma: first CPU {c1:.1f} s (wall {w1:.1f}), second CPU {c2:.2f} s (wall {w2:.2f}), {out2.iterations} iterations, {out2.message[:40]}; load {open('/proc/loadavg').read().split()[0]}")
