"""Traced programs kept on disk (`jax.export`), so that a second process skips Python tracing.

JAX's persistent compilation cache skips XLA's compile, but a new process still traces
the solve in Python to find the cache key (about 2.4 s of a 4.4 s warm `twfbip simulate`,
BENCHMARKS.md). Here the traced program itself is stored: `cached_call(name, fn, args)`
exports `fn` for the shapes and static structure of `args` on first use, writes the
program atomically, and later processes load and call it; its compile then comes from the
compilation cache.

A stored file is data, never code: it is `jax.export`'s own serialization
(`Exported.serialize`, a flatbuffer holding StableHLO and the pytree structure of the
inputs and outputs, read back by `jax.export.deserialize`), not a pickle. A file is used
only when it is a regular file (not a link) of this user that no one else can write, it
deserializes, it was exported under the same key (the key is its function name), for
this backend on one device, its inputs are the flat arrays of the call with the same
shapes and dtypes, and it has no effects and no host callbacks; anything else is
exported anew and replaced (a link is removed, never written through). Files are
written never group- or world-writable, and readable by the owner only in a folder
others can write (docs/errors.md).

It is on only where the environment names a folder (`TWFBIP_PROGRAM_CACHE`; the command
line sets it inside its cache folder). The key is the name, the static part of `args`
(its `repr`), the tree structure, shapes and dtypes of the array part, the backend and
the versions of jax, jaxlib, diffrax and equinox, and a hash of this package's source
files: any edit to the code makes a new key. Where a static part has no stable `repr`
(one with a memory address in it), under tracing, or when export fails (a host callback
in the program), `cached_call` returns `None` and the caller runs `fn` as usual. A folder
that cannot be used (a file, read-only, `/proc`, a full disk) gives one warning line on
standard error and the process runs without the cache.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pathlib
import re
import stat
import sys
import tempfile
import types
from typing import Any, Callable

import equinox as eqx
import jax
from jax import export

from twfbip_jax.files import atomic_path

ENVIRONMENT = "TWFBIP_PROGRAM_CACHE"
SUFFIX = ".jaxexport"
# A host callback in a stored program would call into whatever this process registered.
_CALLBACK = re.compile(r"callback", re.IGNORECASE)
_off: dict[str, str] = {}  # folder -> why the cache is off there (warned once)


@functools.cache
def _code_version(packages: tuple[str, ...] = ("twfbip_jax",)) -> str:
    import diffrax
    import jaxlib

    h = hashlib.sha256()
    for v in (jax.__version__, jaxlib.__version__, diffrax.__version__, eqx.__version__):
        h.update(v.encode())
    for package in sorted(set(packages) | {"twfbip_jax"}):
        module = sys.modules.get(package)
        if module is None or getattr(module, "__file__", None) is None:
            raise ValueError(f"program_cache: package {package!r} is not imported; its source cannot key a program")
        root = pathlib.Path(module.__file__).resolve().parent
        for path in sorted(root.rglob("*.py")):
            h.update(f"{package}/{path.relative_to(root)}".encode())
            h.update(path.read_bytes())
    return h.hexdigest()


class _Named:
    """A module-level function in a key: its qualified name (the source hash covers its code)."""

    def __init__(self, fn):
        self.text = f"{fn.__module__}.{fn.__qualname__}"

    def __repr__(self) -> str:
        return self.text


def _named(leaf):
    # A lambda or a closure (`<locals>`) has no name that says what it computes: left as
    # it is, its repr holds an address and the key is refused.
    if isinstance(leaf, types.FunctionType) and "<" not in leaf.__qualname__:
        return _Named(leaf)
    return leaf


def _key(name: str, static, treedef, leaves, packages: tuple[str, ...] = ("twfbip_jax",)) -> str | None:
    text = repr(jax.tree.map(_named, static))
    if " at 0x" in text:  # a function or object without a stable repr
        return None
    h = hashlib.sha256()
    for part in (name, _code_version(tuple(packages)), jax.default_backend(), text, str(treedef)):
        h.update(part.encode())
        h.update(b"\0")
    for leaf in leaves:
        h.update(f"{leaf.shape}{leaf.dtype}".encode())
    return h.hexdigest()[:32]


def folder_problem(folder: str | os.PathLike) -> str | None:
    """Why `folder` cannot hold cache files (created if missing, a file written and
    removed), or None when it can."""
    folder = pathlib.Path(folder)
    if folder.exists() and not folder.is_dir():
        return "exists and is not a folder"
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as e:
        return f"cannot create the folder ({e.strerror or e})"
    try:
        fd, probe = tempfile.mkstemp(prefix=".twfbip-write-test-", dir=folder)
    except OSError as e:
        return f"cannot write in it ({e.strerror or e})"
    try:
        os.write(fd, b"\0" * 4096)  # a full disk refuses data, not always the empty file
    except OSError as e:
        return f"cannot write in it ({e.strerror or e})"
    finally:
        os.close(fd)
        os.unlink(probe)
    return None


def _turn_off(folder: str, reason: str) -> None:
    if folder not in _off:
        _off[folder] = reason
        print(f"twfbip: program cache {folder}: {reason}; running without it", file=sys.stderr, flush=True)


@functools.cache
def _usable(folder: str) -> bool:
    reason = folder_problem(folder)
    if reason is not None:
        _turn_off(folder, reason)
    return reason is None


def _shared(folder: pathlib.Path) -> bool:
    return bool(folder.stat().st_mode & (stat.S_IWGRP | stat.S_IWOTH))


def _trusted(st: os.stat_result) -> bool:
    """A regular file of this user that no one else can write (a planted file is not used)."""
    own = not hasattr(os, "getuid") or st.st_uid == os.getuid()
    return stat.S_ISREG(st.st_mode) and own and not st.st_mode & (stat.S_IWGRP | stat.S_IWOTH)


def _fits(exported: export.Exported, fun_name: str, signature: tuple) -> bool:
    """The program was exported for this call: same key, flat array inputs of the call's
    shapes and dtypes (`signature`), this backend, one device, no effects, no host callbacks."""
    if exported.fun_name != fun_name or exported.nr_devices != 1:
        return False
    if jax.default_backend() not in exported.platforms:
        return False
    if exported.ordered_effects or exported.unordered_effects:
        return False
    if exported.in_tree != jax.tree_util.tree_structure((tuple(range(len(signature))), {})):
        return False
    if tuple((tuple(a.shape), str(a.dtype)) for a in exported.in_avals) != signature:
        return False
    if not exported.out_avals:
        return False
    return _CALLBACK.search(exported.mlir_module()) is None


@functools.lru_cache(maxsize=64)
def _load(path: str, version: tuple, fun_name: str, signature: tuple) -> Callable | None:
    """The stored program, jitted, if it fits the call (kept per file version and call)."""
    exported = export.deserialize(bytearray(pathlib.Path(path).read_bytes()))
    return jax.jit(exported.call) if _fits(exported, fun_name, signature) else None


def _stored(path: pathlib.Path, fun_name: str, leaves) -> Callable | None:
    """The program at `path` if it can be trusted and fits the call, else None."""
    signature = tuple((tuple(x.shape), str(x.dtype)) for x in leaves)
    try:
        st = path.lstat()  # a symbolic link is not followed: not a regular file, not used
        if not _trusted(st):
            return None
        return _load(str(path), (st.st_ino, st.st_mtime_ns, st.st_size), fun_name, signature)
    except Exception:  # noqa: BLE001 - missing, unreadable, truncated, another jax's format: export anew
        return None


def _write(path: pathlib.Path, data: bytes) -> None:
    folder = path.parent
    mode = 0o600 if _shared(folder) else 0o644
    mask = os.umask(0)
    os.umask(mask)
    if path.is_symlink():  # the cache never writes through a link (one planted to a file of the user's)
        path.unlink()
    with atomic_path(path) as tmp:
        pathlib.Path(tmp).write_bytes(data)
        os.chmod(tmp, mode & ~mask)


def cached_call(name: str, fn: Callable, args: tuple, *, out_like: Any = None,
                packages: tuple[str, ...] = ("twfbip_jax",)) -> Any | None:
    """`fn(*args)` through a stored program, or None where the cache is off or cannot serve.

    `out_like`: a pytree with the structure of `fn`'s output, for an output whose own
    structure `jax.export` cannot serialize (an `equinox.Module`): the program then returns
    the flat leaves and they are put back into that structure here. `packages`: the
    packages whose source keys the program besides `twfbip_jax` (a `sysid` program names
    `sysid`), so that an edit to any code the program runs makes a new key.
    """
    folder = os.environ.get(ENVIRONMENT)
    if not folder or folder in _off:
        return None
    dynamic, static = eqx.partition(args, eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(dynamic)
    if any(isinstance(leaf, jax.core.Tracer) for leaf in leaves):
        return None
    key = _key(name, static, treedef, leaves, packages)
    if key is None or not _usable(folder):
        return None
    out_tree = None if out_like is None else jax.tree_util.tree_structure(out_like)
    fun_name = f"{name}_{key}"
    path = pathlib.Path(folder) / f"{name}-{key}{SUFFIX}"

    def rebuilt(out):
        if out_tree is None:
            return out
        if not isinstance(out, (list, tuple)) or len(out) != out_tree.num_leaves:
            return None
        return jax.tree_util.tree_unflatten(out_tree, list(out))

    # Every input committed to one device: host arrays and a previous call's outputs then
    # reach the stored program alike, and it compiles once, not once per mix of the two.
    leaves = jax.device_put(leaves, jax.devices()[0])
    program = _stored(path, fun_name, leaves)
    if program is not None:
        try:
            return rebuilt(program(*leaves))
        except Exception:  # noqa: BLE001 - a program this jax cannot run after all: export anew
            pass

    def flat(*arrays):
        out = fn(*eqx.combine(jax.tree_util.tree_unflatten(treedef, arrays), static))
        if out_tree is None:
            return out
        out_leaves, tree = jax.tree_util.tree_flatten(out)
        if tree != out_tree:
            raise ValueError(f"{name}: the output's structure is not out_like's")
        return out_leaves

    flat.__name__ = flat.__qualname__ = fun_name  # the key travels inside the file
    try:
        exported = export.export(jax.jit(flat))(*(jax.ShapeDtypeStruct(x.shape, x.dtype) for x in leaves))
        data = bytes(exported.serialize())
    except Exception:  # noqa: BLE001 - e.g. a host callback, an output type without serialization: run as usual
        return None
    try:
        _write(path, data)
    except OSError as e:  # the disk filled, the folder vanished: the run goes on without the cache
        _turn_off(folder, f"cannot write {path.name} ({e.strerror or e})")
    # The stored file's program, so that the next calls in this process are the same jitted
    # function (one compile), as they are in a process that finds the file.
    program = _stored(path, fun_name, leaves) or jax.jit(exported.call)
    return rebuilt(program(*leaves))
