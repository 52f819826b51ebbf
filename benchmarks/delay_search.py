"""A long sensor latency: the fit from the searched delay start against the default start.

The log is made as a lab's DAQ makes it, by a path the fit does not take: the clamped rig
(n = 2) under an analytic 3-90 Hz chirp, solved at rtol 1e-11 on a 40 kHz grid and read at
the DAQ's sample times by linear interpolation of that grid; then the sensor chain: the
strain gauge strain1 behind a latency (each of `--delays`), gauge factors 1.07 and 0.96 and bridge
offsets on both gauges, the gauges quantised (step `--quantum`, default 1e-8: about two noise sigmas), 1 % Gaussian noise on every
column and 2 % of the samples missing. The lasers w1_tip, w2_tip are ideal. Fitted: zeta,
gamma and the gauges' terms, once with the delay's start searched (`sysid.fit`'s default,
`sysid.problem.sensor_starts`) and once from the old default start, one sample interval
(an initial guess skips the search). Run:
`python benchmarks/delay_search.py [--fs 2000] [--seconds 3] [--delays 0.008 0.015 0.03 0.06] [--quantum 1e-8] [--seed 1]`.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import sysid
import twfbip_jax as tj
from common import header

FREE = "zeta,gamma,gain.strain1,offset.strain1,delay.strain1,gain.strain2,offset.strain2"
COLUMNS = ("w1_tip", "w2_tip", "strain1", "strain2")


def make_log(path: Path, fs: float, seconds: float, delay: float, quantum: float, seed: int):
    rng = np.random.default_rng(seed)
    p0 = tj.Params.paper(2)
    truth = p0.replace(zeta=np.asarray(p0.zeta) * np.array([[1.3, 0.8], [1.1, 1.2]]),
                       gamma=np.asarray(p0.gamma) * np.array([0.85, 1.1]))
    chirp = tj.LinearChirp(2.0, 3.0, 90.0, seconds)
    dense = np.linspace(0.0, seconds, int(seconds * 40_000) + 1)
    tight = tj.SolverOptions(rtol=1e-11, atol=1e-14, max_steps=2_000_000)
    sim = tj.simulate(truth, chirp, tj.NoMotor(), model=tj.Model(rig=tj.Clamped()), ts=dense, options=tight)
    clean = np.asarray(tj.output_columns(sim, COLUMNS))
    t = np.arange(int(seconds * fs) + 1) / fs
    chain = {"strain1": (delay, 1.07, 3e-6), "strain2": (0.0, 0.96, -2e-6)}
    terms = {"delay.strain1": delay, "gain.strain1": 1.07, "offset.strain1": 3e-6, "gain.strain2": 0.96,
             "offset.strain2": -2e-6}
    outputs = {}
    for k, name in enumerate(COLUMNS):
        lag, gain, offset = chain.get(name, (0.0, 1.0, 0.0))
        y = gain * np.interp(t - lag, dense, clean[:, k], left=clean[0, k]) + offset
        y = y + 0.01 * np.std(clean[:, k]) * rng.normal(size=t.size)
        if name.startswith("strain"):
            y = np.round(y / quantum) * quantum
        y[rng.random(t.size) < 0.02] = np.nan
        outputs[name] = y
    v = np.asarray(jax.vmap(chirp)(jnp.asarray(t)))
    sysid.write_log(path, t, outputs, piezo=v)
    return truth, terms


def errors(result, truth, terms) -> dict[str, float]:
    out = {}
    for label in result.labels:
        e = next(e for e in result.problem.free.elements if e.label == label)
        want = terms[e.name] if e.is_measurement else float(np.asarray(getattr(truth, e.name))[e.index])
        out[label] = (result.estimate(label) - want) / result.standard_error(label)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--fs", type=float, default=2000.0)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--delays", type=float, nargs="+", default=[0.008, 0.015, 0.03, 0.06])
    ap.add_argument("--quantum", type=float, default=1e-8)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    print(header(f", {a.fs:g} Hz, {a.seconds:g} s, quantum {a.quantum:g}, seed {a.seed}"), flush=True)
    print("| strain1 latency | delay start | strain1 fit | delay.strain1 [ms] | gain.strain1 | "
          "largest error [stderr] | adequate | wall [s] |")
    print("|---|---|---|---|---|---|---|---|")
    settings = sysid.FitSettings(model=tj.Model(rig=tj.Clamped()), n_modes=2)
    for delay in a.delays:
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / "rig.csv"
            truth, terms = make_log(path, a.fs, a.seconds, delay, a.quantum, a.seed)
            for title, init in (("searched", {}), (f"one sample ({1e3 / a.fs:g} ms)", {"delay.strain1": 1.0 / a.fs})):
                started = time.perf_counter()
                row = f"| {1e3 * delay:g} ms | {title} |"
                try:
                    result = sysid.fit([str(path)], FREE, dataclasses.replace(settings, init=init))
                except sysid.FitError as e:
                    print(f"{row} no estimate: {e} | | | | | {time.perf_counter() - started:.1f} |")
                    continue
                err = errors(result, truth, terms)
                worst = max(err, key=lambda k: abs(err[k]))
                print(f"{row} {result.fit_percent['strain1']:.1f} % | {1e3 * result.estimate('delay.strain1'):.3f} | "
                      f"{result.estimate('gain.strain1'):.3f} | {err[worst]:+.1f} ({worst}) | "
                      f"{result.extra['adequate']} | {time.perf_counter() - started:.1f} |", flush=True)

if __name__ == "__main__":
    main()
