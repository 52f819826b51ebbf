"""A fit's result file read back: what `compare`, `posterior` and `profile` share.

Each takes `RESULT.json` (a `twfbip fit --out` file) and logs; `posterior` and
`profile` rebuild the fit itself from them (`sysid.uncertainty.rebuild`), and a
result or log that does not hold together is bad input (exit 2).
"""

from __future__ import annotations

import argparse
from typing import Sequence

from sysid.data.logs import LogError
from sysid.problem.experiment import ExperimentError
from sysid.problem.fitted import FittedModelError
from sysid.problem.free import FreeParameterError

from .args import UsageError

# What makes a result file and its logs bad input, whichever command reads them.
RESULT_ERRORS = (FittedModelError, LogError, ExperimentError, FreeParameterError)


def add_result_arguments(p: argparse.ArgumentParser, logs_help: str = "the fit's logs, in the fit's order") -> None:
    """The positional `RESULT.json LOG.csv [LOG2.csv ...]`."""
    p.add_argument("result", metavar="RESULT.json", help="result file of `twfbip fit --out`")
    p.add_argument("logs", nargs="+", metavar="LOG.csv", help=logs_help)


def rebuild_fit(result: str, logs: Sequence[str]):
    """The fit of `result` on `logs` (`sysid.uncertainty.rebuild.Rebuilt`); `UsageError` when they
    do not make one."""
    from sysid.uncertainty.rebuild import rebuild

    try:
        return rebuild(result, logs)
    except RESULT_ERRORS as e:
        raise UsageError(str(e)) from None
