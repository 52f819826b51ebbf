"""Input files: the input columns of a CSV, to be played (`twfbip simulate --input`).

An input file is a log without the need for outputs: a time column `t` and any of
the input columns `V1, V2, Va1, Va2` (docs/log_format.md), one row per sample, such
as the `design.csv` that `twfbip design` writes. A measured log is an input file
too: its output and derived columns are known and ignored. Every input cell must
be a finite number; errors name the file, row and column as `load_log`'s do.
How the samples are read between sample times is the reader's choice
(`sysid.data.inputs.channel_kinds`, as `fit --intersample`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
from jaxtyping import Float

from sysid.data.logs import (
    INPUT_COLUMNS,
    KNOWN_COLUMNS,
    MOTOR_COLUMNS,
    PIEZO_COLUMNS,
    SIMULATED_COLUMNS,
    TIME_COLUMN,
    LogError,
    _parse_cell,
    _short,
    read_rows,
)
from twfbip_jax.structure.outputs import LIMITS, output_table


@dataclass(frozen=True, eq=False)
class InputFile:
    """Input samples: `t` `(K,)` strictly increasing [s]; `piezo` `(K, 2)` [V] (0 for a
    missing column); `motor` `(K, 2)` [V] or None without `Va` columns; `columns`: the
    input columns the file has."""

    path: str
    t: Float[np.ndarray, " K"]
    piezo: Float[np.ndarray, "K 2"]
    motor: Float[np.ndarray, "K 2"] | None
    columns: tuple[str, ...]

    @property
    def times(self) -> Float[np.ndarray, " K"]:
        """Sample times from the first one (a played file starts at its first row)."""
        return self.t - self.t[0]


def load_inputs(path: str | os.PathLike) -> InputFile:
    """Read the input columns of a CSV file; `LogError` names the file, row and column."""
    path = os.fspath(path)
    rows = [(k, r) for k, r in enumerate(read_rows(path, "a CSV input file"), start=1) if any(c.strip() for c in r)]
    if not rows:
        raise LogError(f"{path}: empty file; expected a header row (t and input columns) and samples")
    names = [h.strip() for h in rows[0][1]]
    for k, name in enumerate(names, start=1):
        if name not in KNOWN_COLUMNS + SIMULATED_COLUMNS:
            raise LogError(f"{path}: row 1, column {k}: unknown column {_short(name)}; expected {TIME_COLUMN} and "
                           f"inputs {', '.join(INPUT_COLUMNS)}")
        if names.index(name) != k - 1:
            raise LogError(f"{path}: row 1, column {k}: column {_short(name)} appears twice")
    if TIME_COLUMN not in names:
        raise LogError(f"{path}: row 1: no column {TIME_COLUMN!r} (time in seconds)")
    columns = tuple(c for c in INPUT_COLUMNS if c in names)
    if not columns:
        raise LogError(f"{path}: row 1: no input column; expected at least one of {', '.join(INPUT_COLUMNS)}")
    if any(c in columns for c in MOTOR_COLUMNS) and not all(c in columns for c in MOTOR_COLUMNS):
        missing = next(c for c in MOTOR_COLUMNS if c not in columns)
        raise LogError(f"{path}: row 1: column {missing!r} missing; motor voltages need both {', '.join(MOTOR_COLUMNS)}")
    data = rows[1:]
    if len(data) < 2:
        raise LogError(f"{path}: {len(data)} sample row(s); expected at least 2 rows of samples below the header")
    used = (TIME_COLUMN,) + columns
    col = {name: np.empty(len(data)) for name in used}
    for i, (row, cells) in enumerate(data):
        if len(cells) != len(names):
            raise LogError(f"{path}: row {row}: {len(cells)} cells, expected {len(names)} (one per header column)")
        for name in used:
            col[name][i] = _parse_cell(cells[names.index(name)], path, row, name, True)
    t = col[TIME_COLUMN]
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise LogError(f"{path}: row {data[i][0]}, column {TIME_COLUMN!r}: {t[i]:g} does not exceed the previous time "
                       f"{t[i - 1]:g}; t must be strictly increasing")
    for name in columns:
        beyond = np.flatnonzero(np.abs(col[name]) > LIMITS.get(name, np.inf))
        if beyond.size:
            i, unit = int(beyond[0]), output_table(1)[name].unit
            raise LogError(f"{path}: row {data[i][0]}, column {name!r}: {col[name][i]:g} {unit} is outside the physical "
                           f"range of the rig (|{name}| <= {LIMITS[name]:g} {unit})")
    piezo = np.stack([col.get(c, np.zeros_like(t)) for c in PIEZO_COLUMNS], axis=1)
    motor = np.stack([col[c] for c in MOTOR_COLUMNS], axis=1) if MOTOR_COLUMNS[0] in columns else None
    return InputFile(path=path, t=t, piezo=piezo, motor=motor, columns=columns)
