"""Progress of a running solver, shown from the host between its iterations.

A `Progress` is passed to the solver explicitly. The compiled Levenberg-Marquardt
loop holds no host callback (so that the persistent compilation cache can store it);
`sysid.solvers.loop.drive` runs it one step per call and shows the figures between
calls. "Off" is a `Progress` that shows nothing; progress on or off, and any progress
object, run the same compiled loop.
"""

from __future__ import annotations

import sys

from tqdm.auto import tqdm


class Progress:
    """Progress of one solver run at a time; this base shows nothing.

    Subclass and override `show` to send progress somewhere (`ProgressBar`: tqdm
    on stderr); an override of `start` or `close` must call this one's.
    """

    def __init__(self):
        self.running = False

    def start(self, total: int, desc: str) -> None:
        """A run of at most `total` steps, described by `desc`, begins."""
        self.close()
        self.running = True

    def show(self, step: int, text: str) -> None:
        """Step `step` of the run reached; `text`: the solver's figures there."""

    def note(self, text: str) -> None:
        """A line about the fit between solver runs (what was read, the steps chosen, the time taken)."""

    def close(self) -> None:
        self.running = False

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
