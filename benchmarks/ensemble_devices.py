"""`simulate_ensemble` on two forced host devices against a plain one-device `vmap`.

Straight scenario, n = 2, `--t1` s (default 2, the throughput benchmark's run), 201
samples, Dopri8 rtol 1e-8; `--draws` parameter draws (zeta, gamma, K_t, 20 %
lognormal). For each chunk size:

- two devices: `simulate_ensemble(..., chunk_size=chunk, n_devices=2)` in a process
  started with `XLA_FLAGS=--xla_force_host_platform_device_count=2` (shard_map over
  both; the vector field makes no LAPACK call, `eom.dynamics`);
- one device in the same process (`n_devices=1`), for reference: it is *not* the plain
  baseline, since a process split into two host devices gives each less of the machine;
- the plain baseline: a separate process without the flag (one CPU device, as a user
  gets by default) running `simulate_batch(..., chunk_size=chunk)`, the same `vmap`
  per chunk with the default model.

Steady wall time, the best of `--repeats` calls after the first (which compiles), per
draw, and the ratio plain / two devices. Run: `python benchmarks/ensemble_devices.py [--chunks 8 16 64]`.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

SPREAD = {"zeta": 0.2, "gamma": 0.2, "K_t": 0.2}


def _draws(n):
    import twfbip_jax as tj

    return tj.sample_params(tj.Params.paper(2), n, SPREAD, seed=0)


def plain(chunks, draws, t1, repeats):
    """The one-device baseline (this process must not force host devices)."""
    import twfbip_jax as tj
    from common import timed

    params = _draws(draws)
    out = {}
    for chunk in chunks:
        run = lambda: tj.simulate_batch(params, tj.Step(1.0), tj.PaperLaw(), t1=t1, chunk_size=chunk, check=False).q
        first, steady = timed(run, repeats=repeats)
        out[chunk] = (first, steady)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--chunks", type=int, nargs="+", default=[8, 16, 64])
    ap.add_argument("--draws", type=int, default=128)
    ap.add_argument("--t1", type=float, default=2.0)
    ap.add_argument("--repeats", type=int, default=3, help="steady calls after the first, best kept")
    ap.add_argument("--plain", action="store_true", help=argparse.SUPPRESS)  # the baseline's subprocess
    a = ap.parse_args()
    if a.plain:
        print(json.dumps(plain(a.chunks, a.draws, a.t1, a.repeats)))
        return 0

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    here = os.path.dirname(os.path.abspath(__file__))
    baseline = subprocess.run([sys.executable, os.path.join(here, "ensemble_devices.py"), "--plain", "--chunks",
                               *map(str, a.chunks), "--draws", str(a.draws), "--t1", str(a.t1),
                               "--repeats", str(a.repeats)],
                              env=env, check=True, capture_output=True, text=True, cwd=here)
    base = {int(k): v for k, v in json.loads(baseline.stdout.strip().splitlines()[-1]).items()}

    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    import twfbip_jax as tj
    from common import header, timed

    print(header(f", {a.draws} draws, t1 = {a.t1} s"))
    params = _draws(a.draws)
    for chunk in a.chunks:
        row = {}
        for n_devices in (2, 1):
            run = lambda: tj.simulate_ensemble(params, tj.Step(1.0), tj.PaperLaw(), chunk_size=chunk,
                                               n_devices=n_devices, progress=False, t1=a.t1).q
            row[n_devices] = timed(run, repeats=a.repeats)
        b_first, b_steady = base[chunk]
        per = lambda s: s / a.draws * 1e3
        print(f"chunk {chunk:3d}: two devices {per(row[2][1]):7.2f} ms per draw (first call {row[2][0]:.1f} s); "
              f"one of the two {per(row[1][1]):7.2f}; plain one-device process {per(b_steady):7.2f} "
              f"(first call {b_first:.1f} s); plain / two devices = {b_steady / row[2][1]:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
