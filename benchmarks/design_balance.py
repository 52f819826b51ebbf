"""`twfbip design --scenario balance`: the motor dither of the balancing robot, predicted and fitted.

    PYTHONPATH=. python benchmarks/design_balance.py [--modes 1] [--duration 2] [--replicates 20]

The robot under the balance scenario's digital LQR, from rest upright, logged at the
controller's 200 Hz; K_t, K_B, R_a and zeta free; the dither designed at 1 V peak on
each motor (D criterion, the defaults) against the scenario's 0.5-15 Hz dither chirp at
the same peak. Predicted: the closed loop's Fisher information. Fitted: the spread
of the estimates over replicate logs simulated with the loop closed at tight
tolerance with fresh noise and fitted with the loop closed (`experiments.design_check`).
"""

import argparse
import time

import numpy as np

import twfbip_jax as tj
from common import header
from experiments.design_check import replicate_fits
from sysid.design import design, setup

p = argparse.ArgumentParser()
p.add_argument("--modes", type=int, default=1)
p.add_argument("--duration", type=float, default=2.0)
p.add_argument("--replicates", type=int, default=20)
a = p.parse_args()

OUTPUTS = ("theta1", "theta2", "X", "phi", "w1_tip", "w2_tip", "i1", "i2")
NOISE = {"theta1": 1e-3, "theta2": 1e-3, "X": 1e-3, "phi": 1e-3, "w1_tip": 2e-6, "w2_tip": 2e-6, "i1": 1e-3, "i2": 1e-3}
print(header(f", {a.replicates} replicates"), flush=True)
cpu, wall = time.process_time(), time.perf_counter()
s = setup(tj.Model(), a.modes, "K_t,K_B,R_a,zeta", OUTPUTS, NOISE, a.duration, 200.0, {"Va1": 1.0, "Va2": 1.0},
          scenario="balance")
r = design(s)
print(f"design: wall {time.perf_counter() - wall:.1f} s, CPU {time.process_time() - cpu:.1f} s; surrogate error "
      f"{r.surrogate_error:.2g}; peaks {r.output_peaks}", flush=True)
fitted = {}
if a.replicates >= 2:
    for name, u in (("design", r.u), ("baseline", r.baseline)):
        w = time.perf_counter()
        f = replicate_fits(s, u, a.replicates, seed=7)
        fitted[name] = f.spread / np.abs(f.truth)
        print(f"{name}: {a.replicates} fits in {time.perf_counter() - w:.1f} s, {f.converged} converged", flush=True)
print(f"\n{'value':<11} {'design pred':>12} {'fit':>9} {'baseline pred':>14} {'fit':>9} {'gain pred':>10} {'fit':>7}")
for i, label in enumerate(s.labels):
    d, b = r.design.relative[i], r.chirp.relative[i]
    row = f"{label:<11} {d:12.3e} {fitted['design'][i] if fitted else np.nan:9.3e} {b:14.3e} "
    row += f"{fitted['baseline'][i] if fitted else np.nan:9.3e} {b / d:9.2f}x "
    row += f"{fitted['baseline'][i] / fitted['design'][i] if fitted else np.nan:6.2f}x"
    print(row)
