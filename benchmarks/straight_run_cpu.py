"""Compile and steady time of one straight run (n modes, 2 s, defaults) as CPU time.

`time.process_time` counts this process's CPU only, so it is far less disturbed by
other load on a shared machine than wall time. Run the same script on two checkouts
one after the other to compare them: `PYTHONPATH=CHECKOUT python benchmarks/straight_run_cpu.py 2`.
"""
import sys, time, jax
import twfbip_jax as tj
n = int(sys.argv[1]) if len(sys.argv) > 1 else 2
p = tj.Params.paper(n)
s = tj.get_scenario("straight")
run = lambda: tj.simulate(p, s.piezo(2.0), s.motor(), t1=2.0)  # the same call on old and new checkouts
c0, w0 = time.process_time(), time.perf_counter()
jax.block_until_ready(run().q)
c1, w1 = time.process_time(), time.perf_counter()
best_c, best_w = 1e9, 1e9
for _ in range(3):
    a, b = time.process_time(), time.perf_counter()
    jax.block_until_ready(run().q)
    best_c, best_w = min(best_c, time.process_time() - a), min(best_w, time.perf_counter() - b)
print(f"n={n}: first call CPU {c1-c0:.1f} s (wall {w1-w0:.1f} s); steady CPU {best_c*1e3:.0f} ms (wall {best_w*1e3:.0f} ms); load {open('/proc/loadavg').read().split()[0]}")
