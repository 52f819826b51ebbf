"""Bias of a fit from the intersample reading of a coarsely sampled chirp (pchip against spline).

The clamped rig at n = 2, a 2-60 Hz chirp (1 V and 0.8 V on the patches) for 2 s; the truth
(`zeta` x1.4, `gamma` x0.8 the paper's) simulated with the analytic chirp at rtol 1e-11,
sampled at `--fs`, 1 % noise on `w1_tip, w2_tip, strain1, acc2_tip`, the chirp's samples
logged; `--logs` noise draws fitted (`zeta, gamma` free) with each intersample reading.
Prints, per sample rate and reading, the mean and spread of each `gamma` estimate's error in
its standard errors (a mean beyond about 3 / sqrt(logs) of zero is a bias), the share
of 95 % intervals that hold the truth, and how many fits were judged adequate.

    python benchmarks/intersample_bias.py --fs 500 1000 --kinds pchip spline --logs 40
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

import sysid
import twfbip_jax as tj
from common import header

OUTPUTS = ("w1_tip", "w2_tip", "strain1", "acc2_tip")
TIGHT = tj.SolverOptions.from_names("tsit5", rtol=1e-11, atol=1e-15, max_steps=200_000)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fs", type=float, nargs="+", default=[500.0, 1000.0])
    ap.add_argument("--kinds", nargs="+", default=["pchip", "spline"])
    ap.add_argument("--logs", type=int, default=40)
    args = ap.parse_args()
    print(header())
    chirp = tj.LinearChirp(jnp.array([1.0, 0.8]), 2.0, 60.0, 2.0)
    p0 = tj.Params.paper(2)
    truth = p0.replace(zeta=np.asarray(p0.zeta) * 1.4, gamma=np.asarray(p0.gamma) * 0.8)
    clamped = tj.Model(rig=tj.Clamped())
    print("| fs [Hz] | reading | gamma[0] error [stderr] mean +- its s.e. | spread | gamma[1] mean +- s.e. | spread "
          "| 95 % intervals holding the truth | adequate |")
    print("|---|---|---|---|---|---|---|---|")
    for fs in args.fs:
        t = np.arange(int(round(2.0 * fs)) + 1) / fs
        v = np.asarray(jax.vmap(chirp)(jnp.asarray(t)))
        sim = tj.simulate(truth, chirp, tj.NoMotor(), model=clamped, ts=t, options=TIGHT)
        clean = np.asarray(tj.output_columns(sim, OUTPUTS))
        for kind in args.kinds:
            settings = sysid.FitSettings(model=clamped, motor=tj.NoMotor(), solver=sysid.LevenbergMarquardt(max_steps=50),
                                         intersample={c: kind for c in ("V1", "V2", "Va1", "Va2")})
            errors, held, adequate = [], 0, 0
            for seed in range(args.logs):
                y = clean + 0.01 * clean.std(axis=0) * np.random.default_rng(seed).normal(size=clean.shape)
                log = sysid.Log.from_arrays(t=t, inputs={"V1": v[:, 0], "V2": v[:, 1]},
                                            outputs={n: y[:, j] for j, n in enumerate(OUTPUTS)})
                r = sysid.fit([log], "zeta,gamma", settings)
                errors.append([(r.estimate(f"gamma[{j}]") - float(truth.gamma[j])) / r.standard_error(f"gamma[{j}]")
                               for j in range(2)])
                ci = r.ci95
                held += int(all(ci[i, 0] <= float(np.ravel(getattr(truth, lab.split("[")[0]))[_flat(lab)]) <= ci[i, 1]
                                for i, lab in enumerate(r.labels)))
                adequate += int(bool(r.to_json().get("adequate")))
            e = np.asarray(errors)
            se = e.std(axis=0, ddof=1) / np.sqrt(len(e))
            print(f"| {fs:g} | {kind} | {e[:, 0].mean():+.2f} +- {se[0]:.2f} | {e[:, 0].std(ddof=1):.2f} | "
                  f"{e[:, 1].mean():+.2f} +- {se[1]:.2f} | {e[:, 1].std(ddof=1):.2f} | {held} of {len(e)} (all six at once) "
                  f"| {adequate} of {len(e)} |", flush=True)


def _flat(label: str) -> int:
    """The flat index of `zeta[i,j]` (2 x 2) or `gamma[j]`."""
    idx = [int(i) for i in label.split("[")[1].rstrip("]").split(",")]
    return idx[0] * 2 + idx[1] if len(idx) == 2 else idx[0]


if __name__ == "__main__":
    main()
