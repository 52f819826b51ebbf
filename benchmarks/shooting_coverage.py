"""Are multiple shooting's intervals honest on balancing logs that come through sensors?

    python benchmarks/shooting_coverage.py [--replicates 40 --t1 3 --rate 200 --modes 1 --segment 0.5]
                                           [--spikes 0.005 --loss huber]

The truth is `benchmarks/shooting.py`'s: the `balance` scenario (digital LQR at 200 Hz,
motor dither, piezo chirps) with known parameters away from the defaults, simulated once at
`rtol 1e-10, atol 1e-14` and sampled at `--rate`. Each replicate log passes it through a
sensor chain written here: a bias on the tilt sensor `theta1` (0.01 rad), a current sensor
`i1` reading 4 % high with a 2 mA offset, and fresh white noise of 1.5 % of each output's
spread; with `--spikes F`, a fraction F of the samples of the laser `w1_tip` and of the
current sensor `i1` (a lost target, a burst of interference) is 10-40 sigma out. Each is
fitted as a user fits one, with `--loss` (least squares by default), `sysid.fit` with multiple shooting in segments of
`--segment` s and the held voltages replayed, `K_t, K_B, zeta, gamma` and the three sensor
terms free (their starts from the data). Per value: the mean and spread of the z-scores
`(estimate - truth) / stderr` (0 and 1 when the standard errors are right) and how often the
95 % interval holds the truth. The first fit compiles; the others reuse its programs.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np

from shooting import NOISE, OUTPUTS, TRUTH, truth_params  # noqa: E402

TERMS = {"offset.theta1": 0.01, "gain.i1": 1.04, "offset.i1": 2e-3}
FREE = "K_t,K_B,zeta,gamma," + ",".join(TERMS)


def clean_run(t1, rate, n):
    """The truth's clean outputs at the sample times, and the logged inputs."""
    import twfbip_jax as tj
    from twfbip_jax.control.digital import simulate_digital

    scenario = tj.SCENARIOS["balance"]
    t = np.arange(int(round(t1 * rate)) + 1) / rate
    tight = tj.SolverOptions.from_names("tsit5", rtol=1e-10, atol=1e-14, max_steps=400_000)
    sim = simulate_digital(truth_params(n), scenario.piezo(t1), scenario.controller(tj.Params.paper(n), t1),
                           options=tight, ts=t, y0=tj.full_state(tj.Robot(), n, dict(scenario.initial)))
    assert bool(np.all(np.asarray(sim.valid))), "the truth's simulation failed"
    return t, np.asarray(tj.output_columns(sim, OUTPUTS)), np.asarray(sim.piezo_voltage), np.asarray(sim.motor_voltage)


SPIKED = ("w1_tip", "i1")


def sensor_log(path, run, seed, spikes=0.0):
    """One replicate: the clean outputs through the sensor chain, with fresh noise (and a
    fraction `spikes` of `SPIKED`'s samples 10-40 sigma out)."""
    from sysid.data.logs import write_log

    t, clean, piezo, motor = run
    logged = clean.copy()
    theta1, i1 = OUTPUTS.index("theta1"), OUTPUTS.index("i1")
    logged[:, theta1] += TERMS["offset.theta1"]
    logged[:, i1] = TERMS["gain.i1"] * logged[:, i1] + TERMS["offset.i1"]
    rng = np.random.default_rng(seed)
    sigma = NOISE * clean.std(axis=0)
    logged += rng.normal(size=clean.shape) * sigma
    for name in SPIKED if spikes else ():
        j = OUTPUTS.index(name)
        idx = rng.choice(t.size, size=max(1, int(round(spikes * t.size))), replace=False)
        logged[idx, j] += rng.choice([-1, 1], idx.size) * rng.uniform(10, 40, idx.size) * sigma[j]
    write_log(path, t, {k: logged[:, j] for j, k in enumerate(OUTPUTS)}, piezo=piezo, motor=motor)
    return path


def z_scores(result, n):
    truth = truth_params(n)
    want = {"K_t": TRUTH["K_t"], "K_B": TRUTH["K_B"], **TERMS}
    out = {}
    for label, value, se in zip(result.labels, result.values, result.stderr):
        name, _, index = label.partition("[")
        if name in want:
            true = want[name]
        else:  # zeta[j,k], gamma[j]
            idx = tuple(int(i) for i in index.rstrip("]").split(","))
            true = float(np.asarray(getattr(truth, name))[idx])
        out[label] = (value - true) / se
    return out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--replicates", type=int, default=40)
    ap.add_argument("--t1", type=float, default=3.0)
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--modes", type=int, default=1)
    ap.add_argument("--segment", type=float, default=0.5)
    ap.add_argument("--spikes", type=float, default=0.0, help="fraction of w1_tip's and i1's samples 10-40 sigma out")
    ap.add_argument("--loss", default="squared", help="the fit's loss (squared, huber[:K], cauchy[:K])")
    a = ap.parse_args(argv)
    import twfbip_jax as tj

    tj.use_fast_compile()
    from common import header

    import sysid

    print(header(), flush=True)
    run = clean_run(a.t1, a.rate, a.modes)
    folder = tempfile.mkdtemp(prefix="shooting_coverage_")
    settings = sysid.FitSettings(model=tj.Model(), n_modes=a.modes, intersample={k: "zoh" for k in ("Va1", "Va2")},
                                 shooting=sysid.ShootingSettings(a.segment, hold=True), loss=a.loss)
    rows, walls, adequate, failed = [], [], [], 0
    for r in range(a.replicates):
        path = sensor_log(os.path.join(folder, f"r{r}.csv"), run, seed=100 + r, spikes=a.spikes)
        started = time.perf_counter()
        try:
            result = sysid.fit(path, FREE, settings)
        except sysid.FitError as e:
            failed += 1
            print(json.dumps(dict(replicate=r, error=str(e)[:300])), flush=True)
            continue
        walls.append(time.perf_counter() - started)
        rows.append(z_scores(result, a.modes))
        print(json.dumps(dict(replicate=r, wall_s=round(walls[-1], 1), converged=bool(result.converged),
                              rounds=len(result.extra["iterations_per_round"]),
                              adequate=bool(result.analysis.adequate),
                              **({} if result.analysis.adequate else {"why": result.analysis.summary[:240]}),
                              z={k: round(float(v), 2) for k, v in rows[-1].items()},
                              stderr={k: float(f"{v:.4g}") for k, v in zip(result.labels, result.stderr)})), flush=True)
        adequate.append(bool(result.analysis.adequate))
    if not rows:
        return 1
    from common import z_score_table

    rest = f"{np.median(walls[1:]):.1f}" if len(walls) > 1 else "-"
    print(f"\n{len(rows)} of {a.replicates} replicates fitted ({failed} failed); {a.t1:g} s at {a.rate:g} Hz, "
          f"n = {a.modes}, segments of {a.segment:g} s, spikes {a.spikes:g}, loss {a.loss}; wall per fit: first "
          f"{walls[0]:.1f} s, median of the rest {rest} s; residual analysis adequate in {sum(adequate)}\n")
    print(z_score_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
