"""`twfbip design` on the clamped rig against chirps and two sines, predicted and fitted.

    PYTHONPATH=. python benchmarks/design.py [--modes 2] [--duration 4] [--rate 1000]
        [--replicates 30] [--starts 4] [--iterations 300] [--prior 'zeta~uniform(0.005,0.03)']

The design of the issue's command (zeta, gamma free; V1 = V2 = 100 V peak; w1_tip,
w2_tip with 2 um noise) with the default criterion (D, all free values) and with
`--criterion E --focus zeta`, the wall time of each (the first compiles), then for
the designs, the baseline chirp (the sweep scenario's 1-50 Hz), a 1-60 Hz chirp, the
chirp over the modal band and two sines at the linearised modal frequencies (every
input at the same peak on each channel, same duration): the predicted standard
errors (the fit's Fisher information) and the spread of the estimates over
replicate fits of logs simulated at tight tolerance (Tsit5, not the exact solution
the design and the fits use) with fresh noise (`experiments.design_check`).
`time.process_time` is this process's CPU time, which other load disturbs little.
"""

import argparse
import time

import numpy as np

import twfbip_jax as tj
from common import header
from experiments.design_check import replicate_fits
from twfbip_jax.ensembles.distributions import Vary
from sysid.design import Band, chirp, design, exact_information, setup

p = argparse.ArgumentParser()
p.add_argument("--modes", type=int, default=2)
p.add_argument("--duration", type=float, default=4.0)
p.add_argument("--rate", type=float, default=1000.0)
p.add_argument("--replicates", type=int, default=30)
p.add_argument("--starts", type=int, default=4)
p.add_argument("--iterations", type=int, default=300)
p.add_argument("--prior", action="append", default=[], help="as twfbip design --prior")
a = p.parse_args()


def load() -> str:
    return open("/proc/loadavg").read().split()[0]


print(header(f", {a.replicates} replicates"), flush=True)
cpu, wall = time.process_time(), time.perf_counter()
s = setup(tj.Model(rig=tj.Clamped()), a.modes, "zeta,gamma", ("w1_tip", "w2_tip"), {"w1_tip": 2e-6, "w2_tip": 2e-6},
          a.duration, a.rate, {"V1": 100.0, "V2": 100.0}, prior=[Vary.parse(v) for v in a.prior])
designs = {}
for name, criterion, focus in (("design D", "D", ()), ("design E zeta", "E", ("zeta",))):
    r = design(s, criterion, starts=a.starts, iterations=a.iterations, focus=focus)
    designs[name] = r
    print(f"{name}: {a.modes} modes, {a.duration:g} s at {a.rate:g} Hz, {s.frequencies.size} tones, {a.starts} starts x "
          f"{a.iterations} steps: since start CPU {time.process_time() - cpu:.1f} s, wall {time.perf_counter() - wall:.1f} s"
          f" (this design {r.wall_s:.1f} s, load {load()}); surrogate error {r.surrogate_error:.2g}", flush=True)

modes = np.array(s.band.modes)
two = np.sum(np.sin(2 * np.pi * modes[:, None] * s.t[None, :]), axis=0)
two = s.limits[:, None] * two[None, :] / np.max(np.abs(two))
r = designs["design D"]
inputs = {k: v.u for k, v in designs.items()}
inputs |= {f"chirp {s.baseline_band.lo:g}-{s.baseline_band.hi:g}": r.baseline,
           "chirp 1-60": chirp(s.t, Band(1.0, 60.0, ()), s.limits),
           f"chirp {s.band.lo:.3g}-{s.band.hi:.3g}": s.modal_chirp(), "two sines": two}
baseline = list(inputs)[2]
predicted = {k: exact_information(s, v) for k, v in inputs.items()}
print(f"modal band {s.band.lo:.3g}-{s.band.hi:.3g} Hz, modes {', '.join(f'{m:.4g}' for m in modes)} Hz", flush=True)
print(f"\n{'predicted':<11}" + "".join(f" {k:>14}" for k in inputs) + "   (relative standard errors)")
for i, label in enumerate(s.labels):
    print(f"{label:<11}" + "".join(f" {predicted[k].relative[i]:14.3e}" for k in inputs))
zeta = [i for i, label in enumerate(s.labels) if label.startswith("zeta")]


def worst(rel):
    return float(np.max(rel[zeta]))


for d in designs:
    for k in inputs:
        if k not in designs:
            print(f"largest relative stderr of zeta, {k} / {d}: predicted "
                  f"{worst(predicted[k].relative) / worst(predicted[d].relative):.2f}x", flush=True)
if a.replicates < 2:
    raise SystemExit(0)
achieved = {}
for j, (k, v) in enumerate(inputs.items()):
    w = time.perf_counter()
    achieved[k] = replicate_fits(s, v, a.replicates, seed=1 + j)
    print(f"{k}: {a.replicates} replicate fits in {time.perf_counter() - w:.1f} s (load {load()}), "
          f"{achieved[k].converged} converged", flush=True)


def fitted(k):
    return achieved[k].spread / np.abs(achieved[k].truth)


print(f"\n{'parameter':<11}" + "".join(f" {k + ' pred':>20} {'fit':>9}" for k in inputs))
for i, label in enumerate(s.labels):
    print(f"{label:<11}" + "".join(f" {predicted[k].relative[i]:20.3e} {fitted(k)[i]:9.3e}" for k in inputs))
print(f"(relative standard errors; the fitted spreads have a Monte Carlo error of "
      f"{100 * achieved[baseline].spread_error:.0f} %)")
for d in designs:
    for k in inputs:
        if k not in designs:
            print(f"largest relative stderr of zeta, {k} / {d}: predicted "
                  f"{worst(predicted[k].relative) / worst(predicted[d].relative):.2f}x, fitted "
                  f"{worst(fitted(k)) / worst(fitted(d)):.2f}x")
print(f"total: CPU {time.process_time() - cpu:.1f} s, wall {time.perf_counter() - wall:.1f} s")
