"""Result files written atomically, with ordinary permissions; strict JSON.

Every layer (the CLI, `sysid`, `experiments`) writes through `atomic_path`: a
temporary file in the destination folder, then `os.replace` onto the final name
(atomic on one file system), so a reader never sees a half-written file and an
old result survives any failure. `check_writable` tries the folder before the
work starts, so that a long run does not end in a write error.

Results go to regular files only: a name that is a device, FIFO or socket is refused
(`check_writable` before the work, `atomic_path` again at the write), because the
rename would put a regular file in the node's place (`--out /dev/null` run as root
would replace the system's device). A symbolic link is written through: the file it
points to is replaced and the link stays (docs/errors.md).
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import stat
import sys
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np


class OutputPathError(ValueError):
    """A result cannot be written where asked; the message names the path and why."""


class InputPathError(ValueError):
    """An input cannot be read from where asked (a device, a socket); the message names it."""


def _umask() -> int:
    # os.umask can only be read by setting it; set it straight back.
    mask = os.umask(0)
    os.umask(mask)
    return mask


def special_kind(path: str | os.PathLike) -> str | None:
    """What `path` is when it exists and is neither a regular file nor a folder (after
    following symbolic links): "a character device", "a FIFO", ...; else None."""
    try:
        mode = os.stat(path).st_mode
    except OSError:  # missing (or a dangling link): a new file is made there
        return None
    if stat.S_ISREG(mode) or stat.S_ISDIR(mode):
        return None
    for test, kind in ((stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return kind
    return "not a regular file"


def check_readable(path: str | os.PathLike, option: str) -> None:
    """`InputPathError` when an input `path` is a device or a socket: reading `/dev/zero`
    or `/dev/urandom` as a log or a JSON file never ends (it fills the memory), a
    terminal waits for typing. A FIFO is read as the stream it is (`<(gunzip -c log.gz)`);
    a missing file is left to the reader's own message."""
    kind = special_kind(path)
    if kind is not None and "FIFO" not in kind:
        raise InputPathError(f"{option} {path}: is {kind}, not a regular file; expected a file to read")


def destination(path: str | os.PathLike) -> Path:
    """The file a result for `path` replaces: `path`, or where it points if it is a
    symbolic link (a link is written through, never replaced by a file)."""
    path = Path(path)
    return Path(os.path.realpath(path)) if path.is_symlink() else path


# Temporary files of the writes under way, removed by a signal handler that ends the process.
_PENDING: set[str] = set()


def remove_temporaries() -> None:
    """Remove the temporary files of the writes under way (a process about to end at a
    signal: the old results stay whole, and no stray temporary stays behind)."""
    for tmp in list(_PENDING):
        with contextlib.suppress(OSError):
            os.unlink(tmp)
    _PENDING.clear()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[str]:
    """Yield a temporary path beside `path`; on success it replaces `path`.

    `path` a symbolic link: the file it points to is replaced, the link stays. `path`
    a device, FIFO or socket: `OSError` (EINVAL) before anything is written.
    """
    path = destination(path)
    kind = special_kind(path)
    if kind is not None:
        raise OSError(errno.EINVAL, f"{path} is {kind}, not a regular file; results are written to regular files only")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix, dir=path.parent)
    _PENDING.add(tmp)
    os.close(fd)
    try:
        # mkstemp makes the file private (0600); results are for everyone the umask allows.
        os.chmod(tmp, 0o666 & ~_umask())
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    finally:
        _PENDING.discard(tmp)


def write_text(path: str | os.PathLike, text: str) -> Path:
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
    return Path(path)


def json_safe(value: Any) -> Any:
    """Plain JSON values: NaN and infinities as null, arrays as lists, numpy scalars as Python ones."""
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def write_json(path: str | os.PathLike, data: Any) -> Path:
    """Strict JSON (NaN as null), indented, written atomically."""
    return write_text(path, json.dumps(json_safe(data), indent=2, allow_nan=False) + "\n")


def check_writable(path: str | os.PathLike, option: str, *, folder: bool = False,
                   names: Sequence[str] | None = None) -> None:
    """Raise `OutputPathError` unless `path` can be written: tried now, before the work.

    `folder=False`: `path` is a file whose folder exists and takes a new file, and
    `path` is not a device, FIFO or socket (a symbolic link is followed: its target is
    checked); `folder=True`: `path` is a folder (created if missing) that takes new
    files, and none of the `names` the command writes in it is a special file (`names`
    None: no entry of the folder is one, for commands whose file names vary).
    """
    shown = path
    path = Path(path)
    if folder:
        if path.exists() and not path.is_dir():
            raise OutputPathError(f"{option} {path}: exists and is not a folder")
        if names is None:
            names = _entries(path)
        for name in names:
            kind = special_kind(path / name)
            if kind is not None:
                raise OutputPathError(f"{option} {path}: {path / name} is {kind}, not a regular file; "
                                      "results are written to regular files only")
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise OutputPathError(f"{option} {path}: cannot create the folder: {e.strerror}") from None
        target = path
    else:
        path = destination(path)
        if path.is_dir():
            raise OutputPathError(f"{option} {shown}: is a folder, expected a file name")
        kind = special_kind(path)
        if kind is not None:
            where = "" if os.fspath(path) == os.fspath(shown) else f" (the link's target {path})"
            raise OutputPathError(f"{option} {shown}: is {kind}{where}, not a regular file; "
                                  "results are written to regular files only")
        target = path.parent if str(path.parent) else Path(".")
        if not target.is_dir():
            raise OutputPathError(f"{option} {shown}: folder {target} does not exist")
    try:
        fd, probe = tempfile.mkstemp(prefix=".twfbip-write-test-", dir=target)
    except OSError as e:
        raise OutputPathError(f"{option} {path}: cannot write in {target}: {e.strerror}") from None
    os.close(fd)
    os.unlink(probe)


def _entries(folder: Path, limit: int = 10_000) -> list[str]:
    """The names in `folder` (at most `limit`), none when it is missing or unreadable."""
    try:
        with os.scandir(folder) as it:
            return [entry.name for _, entry in zip(range(limit), it)]
    except OSError:
        return []


def write_with_fallback(write: Callable[[str], Any], path: str | os.PathLike, who: str) -> bool:
    """`write(path)`; if that fails after the work is done, write into the temporary folder instead.

    Returns True when `path` was written. On a failure one line on standard error
    says why and where the result went (a file in the system's temporary folder),
    or that it was not written at all.
    """
    try:
        write(os.fspath(path))
        return True
    except OSError as e:
        reason = e.strerror or str(e)
    fd, fallback = tempfile.mkstemp(prefix="twfbip-", suffix=f"-{Path(path).name}")
    os.close(fd)
    try:
        write(fallback)
        print(f"{who}: could not write {path} ({reason}); the result is in {fallback} instead", file=sys.stderr)
    except OSError:
        with contextlib.suppress(OSError):
            os.unlink(fallback)
        print(f"{who}: could not write {path} ({reason}); the result was not written", file=sys.stderr)
    return False
