"""Whole-command wall time of `twfbip fit`, as a user waits for it: cold, then a second run.

The clamped rig's six-parameter fit (`zeta` x4, `gamma` x2) of a 4 s, 1 kHz log
(`experiments.fit_benchmark.make_log`: a chirp pair, 1.5 % noise, made by a tight Tsit5
solve, not the fit's own path). Each checkout runs `python -m twfbip_cli.main fit` twice
with one fresh cache folder (`TWFBIP_CACHE_DIR`): the first run compiles and fills the
cache, the second finds it. Checkouts run one after the other in this one process's
loop, so that their figures are side by side under the same load.

    python benchmarks/fit_wall.py [--checkout PATH ...] [--duration 4] [--rate 1000] [--emitters]

Without `--checkout` the repository this script is in is measured. `--emitters` runs each
checkout also with XLA:CPU's default fusion emitters (`XLA_FLAGS=--xla_cpu_use_fusion_emitters=true`,
which `twfbip_jax.use_fast_compile` leaves alone) beside the CLI's own setting.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _make_log(path: pathlib.Path, duration: float, rate: float) -> None:
    code = ("import sys; from experiments.fit_benchmark import make_log; from sysid.data.logs import write_log; "
            f"log, _ = make_log({duration!r}, {rate!r}, 1); write_log(sys.argv[1], log.t, log.outputs, log.piezo)")
    subprocess.run([sys.executable, "-c", code, str(path)], check=True, cwd=ROOT,
                   env=dict(os.environ, PYTHONPATH=str(ROOT)))


def _fit(checkout: pathlib.Path, log: pathlib.Path, out: pathlib.Path, cache: pathlib.Path, xla_flags: str | None) -> float:
    env = dict(os.environ, PYTHONPATH=str(checkout), TWFBIP_CACHE_DIR=str(cache))
    if xla_flags is not None:
        env["XLA_FLAGS"] = xla_flags
    env.pop("TWFBIP_NO_CACHE", None)
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "twfbip_cli.main", "fit", str(log), "--rig", "clamped", "--free",
                    "zeta,gamma", "--out", str(out), "--quiet"], check=True, cwd=checkout, env=env,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - started


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkout", action="append", type=pathlib.Path, help="repository to measure (repeatable)")
    ap.add_argument("--duration", type=float, default=4.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--emitters", action="store_true", help="also run with XLA's default fusion emitters")
    args = ap.parse_args(argv)
    settings = [("as the CLI sets XLA", None)]
    if args.emitters:
        settings.append(("XLA's fusion emitters", "--xla_cpu_use_fusion_emitters=true"))
    checkouts = args.checkout or [ROOT]
    print(f"# {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; clamped fit of zeta,gamma, "
          f"{args.duration:g} s at {args.rate:g} Hz", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        log = tmp / "clamped.csv"
        _make_log(log, args.duration, args.rate)
        for k, checkout in enumerate(checkouts):
            for j, (label, flags) in enumerate(settings):
                cache = tmp / f"cache{k}-{j}"
                cold = _fit(checkout, log, tmp / f"cold{k}-{j}.json", cache, flags)
                warm = _fit(checkout, log, tmp / f"warm{k}-{j}.json", cache, flags)
                result = json.loads((tmp / f"warm{k}-{j}.json").read_text())
                print(f"{checkout} ({label}): cold {cold:.1f} s, second run {warm:.1f} s; steps "
                      f"{result['steps'][0]['kind']}, {result['iterations']} iterations; estimates "
                      f"{json.dumps(result['estimates'])}; load {os.getloadavg()[0]:.1f}", flush=True)


if __name__ == "__main__":
    main()
