"""`twfbip design` on the clamped rig against the baseline chirp and two sines, predicted and fitted.

    PYTHONPATH=. python benchmarks/design.py [--modes 2] [--duration 4] [--rate 1000]
        [--replicates 20] [--starts 4] [--iterations 300] [--criterion D] [--prior 'zeta~uniform(0.005,0.03)']

The design of the issue's command (zeta, gamma free; V1 = V2 = 100 V peak; w1_tip,
w2_tip with 2 um noise), its wall time (first call, compiles included), then for
the design, the chirp over the same band and two sines at the linearised modal
frequencies (same peak on each channel): the predicted standard errors (the fit's
Fisher information) and the spread of the estimates over replicate fits of logs
simulated at tight tolerance with fresh noise (`experiments.design_check`).
`time.process_time` is this process's CPU time, which other load disturbs little.
"""

import argparse
import time

import numpy as np

import twfbip_jax as tj
from experiments.design_check import replicate_fits
from twfbip_jax.ensembles.distributions import Vary
from sysid.design import design, exact_information, setup

p = argparse.ArgumentParser()
p.add_argument("--modes", type=int, default=2)
p.add_argument("--duration", type=float, default=4.0)
p.add_argument("--rate", type=float, default=1000.0)
p.add_argument("--replicates", type=int, default=20)
p.add_argument("--starts", type=int, default=4)
p.add_argument("--iterations", type=int, default=300)
p.add_argument("--criterion", default="D")
p.add_argument("--prior", action="append", default=[], help="as twfbip design --prior")
a = p.parse_args()

cpu, wall = time.process_time(), time.perf_counter()
s = setup(tj.Model(rig=tj.Clamped()), a.modes, "zeta,gamma", ("w1_tip", "w2_tip"), {"w1_tip": 2e-6, "w2_tip": 2e-6},
          a.duration, a.rate, {"V1": 100.0, "V2": 100.0}, prior=[Vary.parse(v) for v in a.prior])
r = design(s, a.criterion, starts=a.starts, iterations=a.iterations)
print(f"design: {a.modes} modes, {a.duration:g} s at {a.rate:g} Hz, {s.frequencies.size} tones, {a.starts} starts x "
      f"{a.iterations} steps: CPU {time.process_time() - cpu:.1f} s, wall {time.perf_counter() - wall:.1f} s "
      f"(load {open('/proc/loadavg').read().split()[0]}); surrogate error {r.surrogate_error:.2g}", flush=True)

modes = np.array(s.band.modes)
two = np.sum(np.sin(2 * np.pi * modes[:, None] * s.t[None, :]), axis=0)
two = s.limits[:, None] * two[None, :] / np.max(np.abs(two))
inputs = {"design": r.u, "chirp": r.baseline, "two sines": two}
predicted = {k: exact_information(s, v) for k, v in inputs.items()}
print(f"band {s.band.lo:.3g}-{s.band.hi:.3g} Hz, modes {', '.join(f'{m:.4g}' for m in modes)} Hz", flush=True)
print(f"\n{'predicted':<11}" + "".join(f" {k:>12}" for k in inputs) + "   (relative standard errors)")
for i, label in enumerate(s.labels):
    print(f"{label:<11}" + "".join(f" {predicted[k].relative[i]:12.3e}" for k in inputs))
zeta = [i for i, label in enumerate(s.labels) if label.startswith("zeta")]
for k in ("chirp", "two sines"):
    pw = np.max(predicted[k].relative[zeta]) / np.max(predicted["design"].relative[zeta])
    print(f"largest relative stderr of zeta, {k} / design: predicted {pw:.2f}x", flush=True)
if a.replicates < 2:
    raise SystemExit(0)
achieved = {}
for k, v in inputs.items():
    w = time.perf_counter()
    achieved[k] = replicate_fits(s, v, a.replicates, seed=1)
    print(f"{k}: {a.replicates} replicate fits in {time.perf_counter() - w:.1f} s, {achieved[k].converged} converged",
          flush=True)

print(f"\n{'parameter':<11}" + "".join(f" {k + ' pred':>15} {k + ' fit':>14}" for k in inputs))
for i, label in enumerate(s.labels):
    row = f"{label:<11}"
    for k in inputs:
        row += f" {predicted[k].relative[i]:15.3e} {achieved[k].spread[i] / abs(achieved[k].truth[i]):14.3e}"
    print(row)
print(f"(relative standard errors; the fitted spreads have a Monte Carlo error of "
      f"{100 * achieved['design'].spread_error:.0f} %)")
for k in ("chirp", "two sines"):
    aw = (np.max(achieved[k].spread[zeta] / np.abs(achieved[k].truth[zeta]))
          / np.max(achieved["design"].spread[zeta] / np.abs(achieved["design"].truth[zeta])))
    print(f"largest relative stderr of zeta, {k} / design: fitted {aw:.2f}x")
