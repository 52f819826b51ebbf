"""Progress of a running solver, shown from inside its compiled loop.

A `Progress` is passed to the solver explicitly. Levenberg-Marquardt reports from
inside one compiled `while_loop`, through `jax.debug.callback`; a compiled function
can reach a host object in two ways only: through the callback's closure, fixed when
the function is traced (so every new progress object, and progress on versus off,
would trace and compile the solver again: tens of seconds for an ODE model), or
through a runtime value. The solver therefore takes an integer key as a runtime
argument (`Progress.key`), and the callback looks the object up by that key in
`_OPEN`, a weak registry of the progress objects of the runs going on now. The
callback is always compiled in; "off" is a `Progress` that shows nothing, and a key
that finds nothing (`NO_PROGRESS`, or a run already closed) is ignored. So the
compiled solver is the same with progress on or off, and a run with progress on
after one without reuses it.

`_OPEN` and its key counter `_KEYS` are the module's only mutable state: an entry
lives from `start` to `close` (or until its object dies), so no state outlives a run.
"""

from __future__ import annotations

import itertools
import sys
import weakref

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Int
from tqdm.auto import tqdm

NO_PROGRESS = -1  # the key of a solver run that shows nothing

_OPEN: "weakref.WeakValueDictionary[int, Progress]" = weakref.WeakValueDictionary()
_KEYS = itertools.count()  # never reused, so a stale key finds nothing rather than another run


class Progress:
    """Progress of one solver run at a time; this base shows nothing.

    Subclass and override `show` to send progress somewhere (`ProgressBar`: tqdm
    on stderr). `start` and `close` register the object under a fresh `key` and
    remove it again; an override must call them.
    """

    def __init__(self):
        self._key = NO_PROGRESS

    @property
    def key(self) -> Int[Array, ""]:
        """The runtime argument a compiled solver passes back to its callback."""
        return jnp.asarray(self._key, dtype=jnp.int32)

    def start(self, total: int, desc: str) -> None:
        """A run of at most `total` steps, described by `desc`, begins."""
        self.close()
        self._key = next(_KEYS)
        _OPEN[self._key] = self

    def show(self, step: int, text: str) -> None:
        """Step `step` of the run reached; `text`: the solver's figures there."""

    def note(self, text: str) -> None:
        """A line about the fit between solver runs (what was read, the steps chosen, the time taken)."""

    def close(self) -> None:
        _OPEN.pop(self._key, None)
        self._key = NO_PROGRESS

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class ProgressBar(Progress):
    """A transient tqdm bar on stderr: steps done, and the solver's figures as its postfix."""

    def __init__(self):
        super().__init__()
        self._bar = None

    def start(self, total: int, desc: str) -> None:
        super().start(total, desc)
        self._bar = tqdm(total=total, desc=desc, unit="step", leave=False)

    def show(self, step: int, text: str) -> None:
        if self._bar is not None:
            self._bar.n = step
            self._bar.set_postfix_str(text, refresh=False)
            self._bar.refresh()

    def note(self, text: str) -> None:
        tqdm.write(text, file=sys.stderr)
        sys.stderr.flush()

    def close(self) -> None:
        super().close()
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def as_progress(progress: bool | Progress | None) -> Progress:
    """`True`: a `ProgressBar`; `False` or `None`: a `Progress` that shows nothing; a `Progress`: itself."""
    if isinstance(progress, Progress):
        return progress
    return ProgressBar() if progress else Progress()


def lookup(key) -> Progress | None:
    """The progress object running under `key` (host side, from a callback), if any.

    Under `vmap` (multi-start) the key may come as an array of one value per start.
    """
    k = np.ravel(np.asarray(key))
    return _OPEN.get(int(k[0])) if k.size else None
