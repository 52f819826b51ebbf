"""The Monte Carlo ensemble (and one fit) on whatever accelerator JAX finds.

Straight runs of the robot (the paper's motor law, 1 V piezo steps) over parameter draws
(`throughput.SPREAD`), each run reduced inside the compiled call to its metrics
(`twfbip_jax.ensembles.metrics.run_metrics`), so that memory grows with the draws, not
with draws x samples. The chunk (runs per device per compiled call) comes from the
device's memory: one chunk is compiled on its own first and XLA's memory analysis of it
gives the bytes a run holds (arguments, temporaries, outputs); the chunk is then the
largest power of two that fills `--memory-fraction` of the device (on a CPU, of the
available host memory), at most the draws.

Per size: compile [s] (the first call, less the steady time of one call), steady wall
[s], per trajectory [us], trajectories per second. A fit row times one clamped-rig
fit of a short synthetic log (`sysid.fit`), compile included.

    python benchmarks/gpu.py                              # sizes by device: 1e4 1e5 1e6 on a GPU
    python benchmarks/gpu.py --draws 256 1024 --modes 1   # any sizes
    python benchmarks/gpu.py --write BENCHMARKS.md        # and replace its "On an accelerator" table

On a CPU the default sizes are small (256 and 1024 draws): the script is tested there
(tests/test_gpu_benchmark.py) and its figures on a GPU come from the same code.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import twfbip_jax as tj
from twfbip_jax.ensembles.metrics import run_metrics
from twfbip_jax.files import write_text

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from common import header  # noqa: E402
from throughput import SPREAD  # noqa: E402

BEGIN = "<!-- benchmarks/gpu.py: begin -->"
END = "<!-- benchmarks/gpu.py: end -->"
GPU_DRAWS = (10_000, 100_000, 1_000_000)
CPU_DRAWS = (256, 1024)
PROBE_CHUNK = 16


def device_memory_bytes(device) -> int:
    """Memory the device can hold [bytes]: the allocator's limit on an accelerator, else free host memory."""
    stats = device.memory_stats() if hasattr(device, "memory_stats") else None
    if stats and stats.get("bytes_limit"):
        return int(stats["bytes_limit"])
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return 2**30


def _reduce(sim, p):
    return run_metrics(sim, p)


def run_one(p, t1: float, n_samples: int):
    sim = tj.simulate(p, tj.Step(1.0), tj.PaperLaw(), t1=t1, n_samples=n_samples, check=False)
    return _reduce(sim, p)


def bytes_per_run(n_modes: int, t1: float, n_samples: int) -> float:
    """Bytes one run holds inside a compiled vmapped chunk (XLA's memory analysis of a probe chunk)."""
    draws = tj.sample_params(tj.Params.paper(n_modes), PROBE_CHUNK, SPREAD, seed=0)
    compiled = jax.jit(jax.vmap(lambda p: run_one(p, t1, n_samples))).lower(draws).compile()
    mem = compiled.memory_analysis()
    if mem is None:
        return 1e6  # no analysis on this backend: assume a megabyte
    total = sum(getattr(mem, k, 0) for k in ("argument_size_in_bytes", "output_size_in_bytes", "temp_size_in_bytes"))
    return total / PROBE_CHUNK


def chunk_for(draws: int, per_run: float, memory: int, fraction: float) -> int:
    """Largest power of two whose runs fit in `fraction` of `memory`, at most `draws` (at least 1)."""
    fit = max(int(fraction * memory / max(per_run, 1.0)), 1)
    chunk = 1 << (fit.bit_length() - 1)
    return int(max(1, min(chunk, 1 << max(draws - 1, 0).bit_length())))


def ensemble_row(draws: int, n_modes: int, t1: float, n_samples: int, chunk: int) -> dict:
    params = tj.sample_params(tj.Params.paper(n_modes), draws, SPREAD, seed=1)
    run = lambda: tj.simulate_ensemble(params, tj.Step(1.0), tj.PaperLaw(), t1=t1, n_samples=n_samples,
                                       chunk_size=chunk, n_devices=1, progress=False, reduce=_reduce)
    t = time.perf_counter()
    first = jax.block_until_ready(run())
    first_s = time.perf_counter() - t
    t = time.perf_counter()
    metrics = jax.block_until_ready(run())
    steady = time.perf_counter() - t
    finite = all(np.all(np.isfinite(np.asarray(v)) | np.isinf(np.asarray(v))) for v in metrics.values())
    del first
    return dict(draws=draws, chunk=chunk, compile=max(first_s - steady, 0.0), steady=steady,
                per_us=steady / draws * 1e6, rate=draws / steady, ok=finite)


def fit_row(n_modes: int) -> dict:
    """Wall time of one clamped fit of `zeta, gamma` on a 1 s, 500 Hz synthetic log, compile included.

    The log is a chirp on both patches simulated at the paper's values, with 1 % noise on the
    tip deflections; the fit starts from the defaults of `sysid.FitSettings`.
    """
    import sysid

    ts = np.linspace(0.0, 1.0, 501)
    piezo = tj.LinearChirp(20.0, 1.0, 40.0, 1.0)
    truth = tj.Params.paper(n_modes)
    sim = tj.simulate(truth, piezo, tj.NoMotor(), model=tj.Model(rig=tj.Clamped()), ts=ts)
    tip = np.asarray(sim.tip_deflection)
    noise = 0.01 * np.std(tip, axis=0)
    rng = np.random.default_rng(0)
    volts = np.asarray(jax.vmap(piezo)(jnp.asarray(ts)))
    log = sysid.Log.from_arrays(
        t=ts, inputs={"V1": volts[:, 0], "V2": volts[:, 1]},
        outputs={f"w{j + 1}_tip": tip[:, j] + noise[j] * rng.normal(size=len(ts)) for j in range(2)},
    )
    settings = sysid.FitSettings(model=tj.Model(rig=tj.Clamped()), n_modes=n_modes,
                                 init={"gamma": (1.3 * np.asarray(truth.gamma)).tolist()})
    t = time.perf_counter()
    sysid.fit([log], "zeta,gamma", settings)
    return dict(wall=time.perf_counter() - t)


def table(rows: list[dict], fit: dict | None, args, device, per_run: float) -> str:
    lines = [
        f"Device: {device.device_kind} ({device.platform}), {device_memory_bytes(device) / 2**30:.1f} GiB; "
        f"{header()[2:]}.",
        f"Straight runs, n = {args.modes}, t1 = {args.t1:g} s, {args.samples} samples, metrics only; "
        f"{per_run / 1e3:.1f} kB per run in a compiled chunk. Command: `python benchmarks/gpu.py "
        + " ".join(sys.argv[1:]) + "`.",
        "",
        "| draws | chunk | compile [s] | steady [s] | per trajectory [us] | trajectories/s |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['draws']} | {r['chunk']} | {r['compile']:.1f} | {r['steady']:.2f} | "
                     f"{r['per_us']:.1f} | {r['rate']:.0f} |")
    if fit is not None:
        lines += ["", f"One clamped fit (`zeta, gamma`, 1 s at 500 Hz, n = {args.modes}), compile included: "
                  f"{fit['wall']:.1f} s."]
    return "\n".join(lines)


def write_section(path: pathlib.Path, body: str) -> None:
    """Replace the text between the markers in `path` (or append a section), atomically."""
    text = path.read_text() if path.exists() else ""
    block = f"{BEGIN}\n{body}\n{END}"
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        text = head + block + rest.split(END, 1)[1]
    else:
        text = text.rstrip("\n") + f"\n\n## On an accelerator (`benchmarks/gpu.py`)\n\n{block}\n"
    write_text(path, text)


def main(argv: list[str] | None = None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--draws", type=int, nargs="+", default=None,
                    help="ensemble sizes (default 1e4 1e5 1e6 on an accelerator, 256 1024 on a CPU)")
    ap.add_argument("--modes", type=int, default=2, help="modes per beam (default 2)")
    ap.add_argument("--t1", type=float, default=2.0, help="horizon [s] (default 2)")
    ap.add_argument("--samples", type=int, default=201, help="output samples per run (default 201)")
    ap.add_argument("--memory-fraction", type=float, default=0.5,
                    help="share of the device memory one chunk may take (default 0.5)")
    ap.add_argument("--no-fit", action="store_true", help="skip the fit row")
    ap.add_argument("--write", type=pathlib.Path, default=None, help="replace this file's accelerator table")
    args = ap.parse_args(argv)
    device = jax.devices()[0]
    draws = args.draws or (CPU_DRAWS if device.platform == "cpu" else GPU_DRAWS)
    per_run = bytes_per_run(args.modes, args.t1, args.samples)
    memory = device_memory_bytes(device)
    rows = []
    for d in draws:
        row = ensemble_row(d, args.modes, args.t1, args.samples, chunk_for(d, per_run, memory, args.memory_fraction))
        if not row["ok"]:
            raise SystemExit(f"{d} draws: non-finite metrics")
        rows.append(row)
        print(f"{d} draws: {row['steady']:.2f} s ({row['per_us']:.1f} us per trajectory, chunk {row['chunk']})",
              flush=True)
    fit = None if args.no_fit else fit_row(args.modes)
    body = table(rows, fit, args, device, per_run)
    print(body)
    if args.write is not None:
        write_section(args.write, body)
        print(f"wrote {args.write}")
    return body


if __name__ == "__main__":
    main()
