"""`simulate_ensemble` on two forced host devices vs one device, at several chunk sizes.

Straight scenario, n = 2, `--t1` s, 201 samples, Dopri8 rtol 1e-8; `--draws` parameter
draws (zeta, gamma, K_t, 20 %). For each chunk size: `n_devices=2` (shard_map over both)
and `n_devices=1` (the same code on one device: a vmapped solve), steady wall time of
the second call (the first compiles), per draw. The device count must be fixed before
JAX starts, so this script sets `XLA_FLAGS` itself.
Run: `python benchmarks/ensemble_devices.py [--chunks 8 16 64]`.
"""

from __future__ import annotations

import os

os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()

import argparse  # noqa: E402

import twfbip_jax as tj  # noqa: E402
from common import header, timed  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--chunks", type=int, nargs="+", default=[8, 16, 64])
    ap.add_argument("--draws", type=int, default=128)
    ap.add_argument("--t1", type=float, default=1.0)
    a = ap.parse_args()
    print(header(f", {a.draws} draws, t1 = {a.t1} s"))
    draws = tj.sample_params(tj.Params.paper(2), a.draws, {"zeta": 0.2, "gamma": 0.2, "K_t": 0.2}, seed=0)
    for chunk in a.chunks:
        row = []
        for n_devices in (2, 1):
            run = lambda: tj.simulate_ensemble(draws, tj.Step(1.0), tj.PaperLaw(), chunk_size=chunk,
                                               n_devices=n_devices, progress=False, t1=a.t1)
            first, steady = timed(lambda: run().q, repeats=1)
            row.append(steady)
            print(f"chunk {chunk:3d}, {n_devices} device(s): {steady / a.draws * 1e3:7.2f} ms per draw "
                  f"(steady {steady:.2f} s, first call {first:.1f} s)")
        print(f"chunk {chunk:3d}: 1 device / 2 devices = {row[1] / row[0]:.2f}x")


if __name__ == "__main__":
    main()
