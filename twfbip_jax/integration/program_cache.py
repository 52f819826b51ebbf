"""Traced programs kept on disk (`jax.export`), so that a second process skips Python tracing.

JAX's persistent compilation cache skips XLA's compile, but a new process still traces
the solve in Python to find the cache key (about 2.4 s of a 4.4 s warm `twfbip simulate`,
BENCHMARKS.md). Here the traced program itself is stored: `cached_call(name, fn, args)`
exports `fn` for the shapes and static structure of `args` on first use, writes the
program atomically, and later processes load and call it; its compile then comes from the
compilation cache. The file is the pickled `jax.export.Exported` (jax's own
`Exported.serialize` needs the optional `flatbuffers` package, not a dependency here);
like any pickle, load only a folder you own.

It is on only where the environment names a folder (`TWFBIP_PROGRAM_CACHE`; the command
line sets it inside its cache folder). The key is the name, the static part of `args`
(its `repr`), the tree structure, shapes and dtypes of the array part, the backend and
the versions of jax, jaxlib, diffrax and equinox, and a hash of this package's source
files: any edit to the code makes a new key. Where a static part has no stable `repr`
(one with a memory address in it), under tracing, or when export fails (a host callback
in the program), `cached_call` returns `None` and the caller runs `fn` as usual.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import os
import pathlib
import pickle
from typing import Any, Callable

import equinox as eqx
import jax
from jax import export

from twfbip_jax.files import atomic_path

ENVIRONMENT = "TWFBIP_PROGRAM_CACHE"


@functools.cache
def _code_version() -> str:
    import diffrax
    import jaxlib

    h = hashlib.sha256()
    for v in (jax.__version__, jaxlib.__version__, diffrax.__version__, eqx.__version__):
        h.update(v.encode())
    root = pathlib.Path(__file__).resolve().parents[1]  # the whole twfbip_jax package
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def _key(name: str, static, treedef, leaves) -> str | None:
    text = repr(static)
    if " at 0x" in text:  # a function or object without a stable repr
        return None
    h = hashlib.sha256()
    for part in (name, _code_version(), jax.default_backend(), text, str(treedef)):
        h.update(part.encode())
        h.update(b"\0")
    for leaf in leaves:
        h.update(f"{leaf.shape}{leaf.dtype}".encode())
    return h.hexdigest()[:32]


@functools.lru_cache(maxsize=64)
def _load(path: str, mtime: float) -> Callable:
    return jax.jit(pickle.loads(pathlib.Path(path).read_bytes()).call)


def cached_call(name: str, fn: Callable, args: tuple) -> Any | None:
    """`fn(*args)` through a stored program, or None where the cache is off or cannot serve."""
    folder = os.environ.get(ENVIRONMENT)
    if not folder:
        return None
    dynamic, static = eqx.partition(args, eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(dynamic)
    if any(isinstance(leaf, jax.core.Tracer) for leaf in leaves):
        return None
    key = _key(name, static, treedef, leaves)
    if key is None:
        return None
    path = pathlib.Path(folder) / f"{name}-{key}.jaxexport"
    if path.exists():
        try:
            program = _load(str(path), path.stat().st_mtime)
        except Exception:  # noqa: BLE001 - unreadable (truncated by hand, another jax): export anew
            program = None
        if program is not None:
            return program(*leaves)

    def flat(*arrays):
        return fn(*eqx.combine(jax.tree_util.tree_unflatten(treedef, arrays), static))

    try:
        exported = export.export(jax.jit(flat))(*(jax.ShapeDtypeStruct(x.shape, x.dtype) for x in leaves))
        # Its reverse-mode hook is a closure: dropped (a traced call never comes here).
        data = pickle.dumps(dataclasses.replace(exported, _get_vjp=None))
    except Exception:  # noqa: BLE001 - e.g. a host callback: not exportable, run as usual
        return None
    with atomic_path(path) as tmp:
        pathlib.Path(tmp).write_bytes(data)
    return jax.jit(exported.call)(*leaves)
