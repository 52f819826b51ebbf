"""XLA:CPU flags under which the project's programs compile with about a third less CPU.

XLA:CPU emits its fused kernels through MLIR fusion emitters by default. For this
model's programs (diffrax's nested loops over a small state, many small fusions) the
older elemental emitters compile the same program with 35-38 % less CPU and run it as
fast or faster, with results equal to rounding (1e-12; BENCHMARKS.md, Compile cost of a run). Compiles are
most of what a fit, a first simulation and the test suite wait for.

The flag must reach XLA before JAX starts its CPU backend (`XLA_FLAGS` is read once,
then), and an unknown flag there aborts the process: XLA's fatal log, no exception.
Later XLA versions drop this flag, so `use_fast_compile` first starts JAX's CPU backend
with it in a child Python and adds it only if that child exits cleanly; the answer can
be kept per jaxlib version in a small JSON file, so that the next process skips the
child. A flag already in `XLA_FLAGS` (with any value) is the caller's choice and is left
as it is: `XLA_FLAGS=--xla_cpu_use_fusion_emitters=true` keeps XLA's default.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

FAST_COMPILE_FLAGS: tuple[str, ...] = ("--xla_cpu_use_fusion_emitters=false",)

# Starts JAX's CPU backend and runs one operation: XLA parses `XLA_FLAGS` on the way.
_PROBE = "import jax; jax.numpy.zeros(1).block_until_ready()"


def _name(flag: str) -> str:
    return flag.split("=", 1)[0]


def _jaxlib_version() -> str:
    try:
        from importlib.metadata import version

        return version("jaxlib")
    except Exception:  # noqa: BLE001 - no metadata
        return ""


def backend_started() -> bool:
    """Whether JAX has started a backend in this process (after which `XLA_FLAGS` is read)."""
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge._backends)
    except (ImportError, AttributeError):  # another JAX: assume the worst
        return True


def accepted(flags: tuple[str, ...], *, timeout: float = 120.0) -> bool:
    """Whether a child Python starts JAX's CPU backend with `flags` in `XLA_FLAGS`."""
    env = dict(os.environ, XLA_FLAGS=" ".join(flags), JAX_PLATFORMS="cpu")
    try:
        done = subprocess.run([sys.executable, "-c", _PROBE], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, timeout=timeout, check=False)
    except (OSError, subprocess.SubprocessError):
        return False
    return done.returncode == 0


def _read_record(record: Path, key: str) -> bool | None:
    try:
        value = json.loads(record.read_text()).get(key)
    except (OSError, ValueError, AttributeError):
        return None
    return value if isinstance(value, bool) else None


def _write_record(record: Path, key: str, value: bool) -> None:
    from twfbip_jax.files import write_json

    try:
        known = json.loads(record.read_text())
        known = known if isinstance(known, dict) else {}
    except (OSError, ValueError):
        known = {}
    try:
        record.parent.mkdir(parents=True, exist_ok=True)
        write_json(record, {**known, key: value})
    except (OSError, ValueError):  # an unusable folder costs the next process one probe, nothing else
        pass


def use_fast_compile(record: str | os.PathLike | None = None) -> bool:
    """Add `FAST_COMPILE_FLAGS` to `XLA_FLAGS` where this XLA knows them; True if they are there now.

    Call it before the first JAX computation of the process (importing `twfbip_jax` does
    not start a backend); after it, the flags would reach only child processes, so
    nothing is changed and the return says whether they were already set. `record`: a
    JSON file that keeps the child's answer per jaxlib version (the CLI keeps it in its
    cache folder); without it every call starts the child (about 2 s).
    """
    flags = os.environ.get("XLA_FLAGS", "")
    missing = tuple(f for f in FAST_COMPILE_FLAGS if _name(f) not in flags)
    if not missing:
        return all(f in flags.split() for f in FAST_COMPILE_FLAGS)
    if backend_started():
        return False
    version = _jaxlib_version()
    key = f"jaxlib {version}: {' '.join(missing)}"
    path = Path(record) if record is not None and version else None  # no version: never reuse a record
    known = _read_record(path, key) if path is not None else None
    if known is None:
        known = accepted(tuple(flags.split()) + missing)
        if path is not None:
            _write_record(path, key, known)
    if known:
        os.environ["XLA_FLAGS"] = " ".join([*flags.split(), *missing])
    return known
