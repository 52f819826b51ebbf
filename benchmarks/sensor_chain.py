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
    a = ap.parse_args(argv)
    import test_sensor_chain as sc

    runs = truth_runs()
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


if __name__ == "__main__":
    sys.exit(main())
