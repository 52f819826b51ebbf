"""Fits through real sensor chains: per defect log, the estimates in standard errors, the fit's
wall time with and without the measurement terms, and the diagnosis lines.

    PYTHONPATH=. python benchmarks/sensor_chain.py [--cases offset,gain,drift,delay,spikes,all]

The logs are those of tests/test_sensor_chain.py (its builders are imported: a clamped
rig, 2 s at 500 Hz, one mode, the truth's outputs passed through an independently written
delay, gain, offset, drift, quantiser and spike injector, 1 % noise), one defect at a
time and all together. Each log is fitted as the tests fit it (least squares with the
noise model, or the robust loss named), once with the terms free and once without (the
physical `zeta, gamma` only). Wall time from building the problem to the summary; the
first fit of each free set includes its compile (the order is the tests'). One JSON line
per fit.

    PYTHONPATH=. python benchmarks/sensor_chain.py --replicates 40

Whether the intervals are honest through the chain: `R` logs of the "all" case (latency,
offsets, gauge factor, quantised gauges, spikes; fresh noise, quantisation and spikes per
replicate), each fitted by the library's `sysid.fit` with every term free and the Huber loss,
as a user fits one (the delay's start searched, the noise model estimated). Per value: the mean
and the spread of the z-scores `(estimate - truth) / stderr` (0 and 1 when the standard errors
are right) and how often the 95 % interval holds the truth.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))



def truth_runs():
    """tests/test_sensor_chain.py's `truth_runs` fixture."""
    from test_sensor_chain import make_truth_runs

    return make_truth_runs()


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", default="offset,gain,drift,delay,spikes,all")
    ap.add_argument("--replicates", type=int, default=0,
                    help="instead of the cases: this many replicate logs of the 'all' case, their coverage")
    ap.add_argument("--quantum-sigmas", type=float, default=2.0,
                    help="the gauges' ADC step in noise sigmas in the replicates (default 2: dithered by the noise)")
    a = ap.parse_args(argv)
    import test_sensor_chain as sc

    runs = truth_runs()
    if a.replicates:
        return replicate_coverage(sc, runs, a.replicates, a.quantum_sigmas)
    truth = runs[0]
    folder = tempfile.mkdtemp(prefix="sensor_chain_")
    cases = {name: (defects, spec, terms, 11) for name, (defects, spec, terms, _) in sc.CASES.items()}
    cases["spikes"] = (dict(spikes=True), None, {}, 21)
    cases["all"] = (dict(delay=True, offset=True, gain=True, spikes=True, quantum=True), sc.TERMS_DELAY,
                    {"offset.w1_tip": sc.OFFSET_W1, "offset.strain1": sc.OFFSET_S1, "gain.strain1": sc.GAIN_S1,
                     "delay.w1_tip": sc.DELAY}, 31)
    for case in a.cases.split(","):
        defects, spec, terms, seed = cases[case]
        path = sc.sensor_log(os.path.join(folder, f"{case}.csv"), runs, seed=seed, **defects)
        fits = [("with terms", spec, "huber" if case == "all" else None), ("without terms", sc.PHYSICS, None)]
        if case == "spikes":  # the physical values alone, by least squares and by the robust losses
            fits = [("least squares", sc.PHYSICS, None), ("huber", sc.PHYSICS, "huber"), ("cauchy", sc.PHYSICS, "cauchy")]
        for what, free, loss in fits:
            key = f"{case}: {what}"
            result, analysis, noise = sc.fit(path, free, loss, key=key)
            err = sc.errors(result, truth, terms)
            row = dict(log=case, fit=what, free=free, loss=loss or "squared", wall_s=round(sc.TIMES[key], 1),
                       error_in_stderr={k: round(float(v), 2) for k, v in err.items()},
                       adequate=bool(analysis.adequate), diagnoses=[d.message for d in analysis.diagnoses])
            if noise.outliers is not None:
                row["outliers"] = noise.outliers.summary
            print(json.dumps(row), flush=True)
    return 0


def replicate_coverage(sc, runs, replicates: int, quantum_sigmas: float) -> int:
    import time

    import numpy as np

    import sysid

    truth = runs[0]
    terms = {"offset.w1_tip": sc.OFFSET_W1, "offset.strain1": sc.OFFSET_S1, "gain.strain1": sc.GAIN_S1,
             "delay.w1_tip": sc.DELAY}
    settings = sysid.FitSettings(model=sc.CLAMPED, n_modes=1, loss="huber")
    folder = tempfile.mkdtemp(prefix="sensor_coverage_")
    z, walls, failed = [], [], 0
    for r in range(replicates):
        path = sc.sensor_log(os.path.join(folder, f"r{r}.csv"), runs, seed=1000 + r, delay=True, offset=True,
                             gain=True, spikes=True, quantum=True, quantum_sigmas=quantum_sigmas)
        started = time.perf_counter()
        try:
            result = sysid.fit(path, sc.TERMS_DELAY, settings)
        except sysid.FitError as e:
            failed += 1
            print(json.dumps(dict(replicate=r, error=str(e))), flush=True)
            continue
        walls.append(time.perf_counter() - started)
        z.append(sc.errors(result, truth, terms))
        print(json.dumps(dict(replicate=r, wall_s=round(walls[-1], 1), converged=bool(result.converged),
                              z={k: round(float(v), 2) for k, v in z[-1].items()})), flush=True)
    if not z:
        return 1
    from common import z_score_table

    print(f"\ngauges quantised at {quantum_sigmas:g} noise sigmas: {len(z)} of {replicates} replicates fitted ({failed} failed); wall per fit: first "
          f"{walls[0]:.1f} s, median of the rest {np.median(walls[1:]) if len(walls) > 1 else float('nan'):.1f} s\n")
    print(z_score_table(z))
    return 0


if __name__ == "__main__":
    sys.exit(main())
