"""Where the test suite's time goes, file by file: JAX's tracing, lowering, XLA's compiles, the rest.

A pytest plugin that listens to JAX's monitoring events (`/jax/core/compile/*_duration`)
in every worker and writes one JSON per process; run as a script, it adds them up:

    PYTHONPATH=benchmarks SUITE_PROFILE=/tmp/suite python -m pytest -q -n 2 --dist loadgroup \\
        --no-loadscope-reorder -p suite_profile
    python benchmarks/suite_profile.py /tmp/suite

Seconds per file, summed over the tests run in the worker processes; the `twfbip`
processes that tests start are not seen, so their compiles are in "rest" (with the runs
themselves). A jit traced inside another's trace reports its own trace as well, so the
trace column counts nested traces twice: an upper bound.

It also fingerprints every program XLA compiles (a hash of its MLIR bytecode, through a
private JAX function: skipped where this JAX has none) and reports the seconds spent
compiling a program that was compiled before, in the same process or in the other worker:
what sharing compiled programs between files, or grouping them on one worker, could save.
"""

from __future__ import annotations

import collections
import glob
import json
import os
import sys
import time

import hashlib

import pytest

EVENTS = ("jaxpr_trace_duration", "jaxpr_to_mlir_module_duration", "backend_compile_duration")

_current = ["?"]
_seconds: dict = collections.defaultdict(lambda: collections.defaultdict(float))
_counts: dict = collections.defaultdict(lambda: collections.defaultdict(int))


def _listener(event: str, duration: float, **_) -> None:
    name = event.rsplit("/", 1)[-1]
    _seconds[_current[0]][name] += duration
    _counts[_current[0]][name] += 1


_programs: list = []  # (file, fingerprint, compile seconds), one per compile


def _fingerprinted(compile_or_get_cached, mlir):
    def compiled(backend, computation, *args, **kwargs):
        started = time.perf_counter()
        executable = compile_or_get_cached(backend, computation, *args, **kwargs)
        seconds = time.perf_counter() - started
        digest = hashlib.sha1(mlir.module_to_bytecode(computation)).hexdigest()
        _programs.append((_current[0], digest, seconds))
        return executable

    return compiled


def pytest_configure(config):
    import jax

    jax.monitoring.register_event_duration_secs_listener(_listener)
    try:
        from jax._src import compiler
        from jax._src.interpreters import mlir

        compiler.compile_or_get_cached = _fingerprinted(compiler.compile_or_get_cached, mlir)
    except (ImportError, AttributeError):  # another JAX: no fingerprints
        pass


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    # Only where the test runs (a worker, not xdist's controller): setup, call and teardown.
    _current[0] = item.nodeid.split("::")[0]
    started = time.perf_counter()
    yield
    _seconds[_current[0]]["wall"] += time.perf_counter() - started


def pytest_sessionfinish(session):
    if not _seconds:
        return
    prefix = os.environ.get("SUITE_PROFILE", "/tmp/suite_profile")
    with open(f"{prefix}.{os.getpid()}.json", "w") as fh:
        json.dump({"seconds": _seconds, "counts": _counts, "programs": _programs}, fh)


def main(argv: list[str]) -> None:
    prefix = argv[0] if argv else "/tmp/suite_profile"
    seconds: dict = collections.defaultdict(lambda: collections.defaultdict(float))
    counts: dict = collections.defaultdict(lambda: collections.defaultdict(int))
    programs = []  # (process, file, fingerprint, seconds)
    for path in glob.glob(f"{prefix}.*.json"):
        with open(path) as fh:
            data = json.load(fh)
        programs += [(path, *row) for row in data.get("programs", [])]
        for name, row in data["seconds"].items():
            for key, value in row.items():
                seconds[name][key] += value
        for name, row in data["counts"].items():
            for key, value in row.items():
                counts[name][key] += value
    if not seconds:
        sys.exit(f"suite_profile: no {prefix}.*.json (run the suite with -p suite_profile first)")
    print("| file | wall [s] | trace [s] | lower [s] | XLA compile [s] | compiles | rest [s] |")
    print("|---|---|---|---|---|---|---|")
    total = collections.defaultdict(float)
    for name in sorted(seconds, key=lambda n: -seconds[n]["wall"]):
        row = seconds[name]
        rest = row["wall"] - sum(row[e] for e in EVENTS)
        for key in ("wall", *EVENTS):
            total[key] += row[key]
        total["compiles"] += counts[name]["backend_compile_duration"]
        print(f"| `{name}` | {row['wall']:.1f} | {row[EVENTS[0]]:.1f} | {row[EVENTS[1]]:.1f} | {row[EVENTS[2]]:.1f} "
              f"| {counts[name]['backend_compile_duration']} | {rest:.1f} |")
    rest = total["wall"] - sum(total[e] for e in EVENTS)
    print(f"| all | {total['wall']:.1f} | {total[EVENTS[0]]:.1f} | {total[EVENTS[1]]:.1f} | {total[EVENTS[2]]:.1f} "
          f"| {int(total['compiles'])} | {rest:.1f} |")
    if programs:
        seen: dict = {}
        again = collections.defaultdict(float)  # same process, other process
        for process, _, digest, secs in programs:
            if digest in seen:
                again["same process" if process in seen[digest] else "other process"] += secs
                seen[digest].add(process)
            else:
                seen[digest] = {process}
        print(f"\n{len(programs)} compiles of {len(seen)} distinct programs, {sum(p[3] for p in programs):.1f} s "
              f"(a persistent-cache hit included); compiled again: {again['same process']:.1f} s in the same "
              f"process, {again['other process']:.1f} s in the other")


if __name__ == "__main__":
    main(sys.argv[1:])
