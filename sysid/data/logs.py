"""Test logs: loading and validating the CSV files the lab records.

A log is a CSV file with a header row, SI units (docs/log_format.md): a time column
`t`, input columns `V1, V2` (piezo volts; a missing one is 0 V) and optionally
`Va1, Va2` (motor volts), and any non-empty subset of the output columns. Empty or
NaN output cells are missing samples; in `t` or an input they are an error. Every
error names the file, and the row (line number of the file, the header is row 1)
and column where it applies, with what was expected. The other columns that
`twfbip simulate` writes (torques, energy, modal coordinates, rates) are known and
ignored, so its CSV is a log as it stands; `outputs=` picks the fitted columns, and
with it named a column the project does not know is ignored too. Lines starting with
`#` are comments (NumPy's `savetxt` header among them).
MATLAB `.mat`, Parquet and HDF5 files with the same columns are read by
`sysid.data.formats` into the same rows, and validated the same way.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import re
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
from jaxtyping import Float

from twfbip_jax.files import atomic_path, special_kind
from twfbip_jax.structure.outputs import INPUT_CHANNELS, LIMITS, MEASURED_OUTPUTS, output_table
from twfbip_jax.physics.params import MAX_MODES

from sysid.data import formats

TIME_COLUMN = "t"
INPUT_COLUMNS = INPUT_CHANNELS
PIEZO_COLUMNS, MOTOR_COLUMNS = INPUT_COLUMNS[:2], INPUT_COLUMNS[2:]
# Output columns, their units and how they are simulated: `twfbip_jax.structure.outputs`.
OUTPUT_COLUMNS = MEASURED_OUTPUTS
KNOWN_COLUMNS = (TIME_COLUMN,) + INPUT_COLUMNS + OUTPUT_COLUMNS
# Columns `twfbip simulate` writes that a log may carry and the fit ignores.
SIMULATED_COLUMNS = tuple(c for c in output_table(MAX_MODES) if c not in KNOWN_COLUMNS)
MISSING_TOKENS = ("", "nan", "NaN", "NAN", "na", "NA")
# The slowest beam mode of every rig at the paper's parameters (the clamped beam's first
# bending mode, `twfbip modes --rig clamped`) and the longest median sample interval a log
# in seconds may have: sampled slower than 4 Hz, a log sees no beam dynamics at all, and
# its `t` is far more likely in milliseconds (1 kHz in ms: an interval of exactly 1). A log
# of a few rows (an example typed by hand) is not a recording: checked from 100 samples.
SLOWEST_BEAM_HZ = 7.0
MAX_SAMPLE_INTERVAL_S = 0.25
SLOW_SAMPLING_MIN_SAMPLES = 100
# Times within this fraction of a sample interval of a uniform grid are rounded timestamps of a
# uniform clock, read on the grid (`uniform_times`).
ROUNDED_TIMES = 1e-3


class LogError(ValueError):
    """A log file cannot be used; the message names the file, row and column."""


class UnknownColumnError(LogError):
    """A header names columns the project does not know (`unknown`); they are ignored
    only when the fitted outputs are named (`load_log(..., outputs=...)`)."""

    def __init__(self, message: str, unknown: Sequence[str]):
        super().__init__(message)
        self.unknown = tuple(unknown)


@dataclass(frozen=True, eq=False)
class Log:
    """A validated log: samples at times `t`, inputs filled, outputs with NaN gaps.

    `t` `(K,)` strictly increasing [s]; `piezo` `(K, 2)` [V] (zeros for a missing
    column); `motor` `(K, 2)` [V] or None when the log has no `Va` columns;
    `outputs` maps each fitted output column to `(K,)` values, NaN where missing;
    `inputs`: the input columns the file has (None: not from a file, V1 and V2);
    `ignored`: known columns of the file that are not used; `retimed`: how far (a fraction of
    the sample interval) the logged times were from the uniform grid `t` holds instead, 0 for
    times as logged (`uniform_times`).
    """

    path: str
    t: Float[np.ndarray, " K"]
    piezo: Float[np.ndarray, "K 2"]
    motor: Float[np.ndarray, "K 2"] | None
    outputs: dict[str, Float[np.ndarray, " K"]] = field(default_factory=dict)
    inputs: tuple[str, ...] | None = None
    ignored: tuple[str, ...] = ()
    retimed: float = 0.0

    @property
    def name(self) -> str:
        return os.path.basename(self.path)

    @property
    def output_names(self) -> tuple[str, ...]:
        return tuple(self.outputs)

    def __post_init__(self):
        # Built from arrays as much as from a file: the same checks on the values.
        col = {TIME_COLUMN: np.asarray(self.t), **{c: np.asarray(self.piezo)[:, j] for j, c in enumerate(PIEZO_COLUMNS)}}
        if self.motor is not None:
            col.update({c: np.asarray(self.motor)[:, j] for j, c in enumerate(MOTOR_COLUMNS)})
        for name, v in self.outputs.items():
            if np.shape(v) != np.shape(self.t):
                raise LogError(f"{self.path}: column {name!r} has shape {np.shape(v)}, expected {np.shape(self.t)} like 't'")
            col[name] = np.asarray(v)
        # The time-unit check is the readers' (`load_log`, `log_from_arrays`), which can be told to skip it.
        _check_columns(self.path, col, lambda i: f"sample {i}", allow_slow_sampling=True)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @classmethod
    def from_arrays(cls, t, inputs=None, outputs=None, *, name: str = "<arrays>", fitted=None,
                    allow_slow_sampling: bool = False) -> "Log":
        """`log_from_arrays`: a log from arrays, validated as a file is."""
        return log_from_arrays(t, inputs, outputs, name=name, fitted=fitted, allow_slow_sampling=allow_slow_sampling)

    @classmethod
    def from_dataframe(cls, df, *, name: str = "<DataFrame>", fitted=None, allow_slow_sampling: bool = False) -> "Log":
        """`log_from_dataframe`: a log from a pandas DataFrame with a log file's columns."""
        return log_from_dataframe(df, name=name, fitted=fitted, allow_slow_sampling=allow_slow_sampling)


def _parse_cell(text: str, path: str, row: int, column: str, required: bool) -> float:
    s = text.strip()
    if s in MISSING_TOKENS:
        if required:
            what = "empty cell" if s == "" else f"{s!r} (missing value)"
            kind = "time" if column == TIME_COLUMN else "input"
            raise LogError(
                f"{path}: row {row}, column {column!r}: {what}; the {kind} column {column!r} needs a "
                "finite number on every row (only output cells may be empty or NaN)"
            )
        return math.nan
    try:
        value = float(s)
    except ValueError:
        raise LogError(f"{path}: row {row}, column {column!r}: {s!r} is not a number") from None
    if not math.isfinite(value):
        if not required and math.isnan(value):
            return math.nan
        raise LogError(f"{path}: row {row}, column {column!r}: {s!r} is not a finite number")
    return value


def _short(text: str, length: int = 40) -> str:
    """A header cell as a message quotes it: at most `length` characters (a binary file's
    "column name" can be kilobytes of NUL bytes)."""
    return repr(text) if len(text) <= length else repr(text[:length]) + f"... ({len(text)} characters)"


# Said after an unknown column: a file that also carries the lab's own columns (a sample
# counter, a temperature) is read once its fitted outputs are named.
_NAME_THE_OUTPUTS = "; a file with other columns is read when its fitted outputs are named: the others are then ignored"
# What a time column is often called instead of `t`.
_TIME_NAMES = ("time", "times", "t_s", "time_s", "timestamp", "seconds", "sec", "s")


def _hint(names: list[str]) -> str:
    """What an unknown header most likely is, as a clause for the error: another separator,
    names with their units attached, or the time column under another name."""
    if len(names) == 1:
        for sep, title in ((";", "';'"), ("\t", "tabs"), ("|", "'|'")):
            if sep in names[0]:
                return f" (the header reads as one column: the file looks separated by {title}; a log is comma separated)"
    if TIME_COLUMN not in names:
        for name in names:
            bare = re.split(r"\s*[\[(]", name, maxsplit=1)[0].strip()
            if bare.lower() in _TIME_NAMES:
                return f" (the time column is named {TIME_COLUMN!r}, in seconds: {name!r} -> {TIME_COLUMN!r})"
    known = KNOWN_COLUMNS + SIMULATED_COLUMNS
    stripped = {name: re.split(r"\s*[\[(]", name, maxsplit=1)[0].strip() for name in names}
    with_units = [f"{name!r} -> {bare!r}" for name, bare in stripped.items() if bare != name and bare in known]
    if with_units:
        return f" (names carry no units, every column is in SI units: {', '.join(with_units[:4])})"
    return ""


def _check_header(header: list[str], path: str, row: int = 1, *, other_columns: bool = False) -> list[str]:
    """The header's names; `LogError` naming the row and column of an empty, repeated or unknown
    one. With `other_columns` (the fitted outputs named) an unknown column is not an error:
    it is ignored like the known ones that are not fitted."""
    names = [h.strip() for h in header]
    if not any(names):
        raise LogError(f"{path}: row {row}: the header row is empty; expected column names such as t, V1, w1_tip")
    seen: set[str] = set()
    unknown = [(k, name) for k, name in enumerate(names, start=1) if name and name not in KNOWN_COLUMNS + SIMULATED_COLUMNS]
    if other_columns:
        unknown = []
    if len(unknown) > 1:
        listed = ", ".join(f"{_short(name)} (column {k})" for k, name in unknown[:20])
        more = f" and {len(unknown) - 20} more" if len(unknown) > 20 else ""
        raise UnknownColumnError(
            f"{path}: row {row}: unknown columns {listed}{more}{_hint(names)}; expected {TIME_COLUMN}, "
            f"inputs {', '.join(INPUT_COLUMNS)} or outputs {', '.join(OUTPUT_COLUMNS)}{_NAME_THE_OUTPUTS}",
            [name for _, name in unknown],
        )
    for k, name in enumerate(names, start=1):
        if name == "":
            raise LogError(f"{path}: row {row}, column {k}: empty column name")
        if name not in KNOWN_COLUMNS + SIMULATED_COLUMNS and not other_columns:
            raise UnknownColumnError(
                f"{path}: row {row}, column {k}: unknown column {_short(name)}{_hint(names)}; expected {TIME_COLUMN}, "
                f"inputs {', '.join(INPUT_COLUMNS)} or outputs {', '.join(OUTPUT_COLUMNS)}{_NAME_THE_OUTPUTS}",
                [name],
            )
        if name in seen:
            raise LogError(f"{path}: row {row}, column {k}: column {_short(name)} appears twice")
        seen.add(name)
    if TIME_COLUMN not in seen:
        raise LogError(f"{path}: row {row}: no column {TIME_COLUMN!r} (time in seconds){_hint(names)}; header is "
                       f"{_short(', '.join(names), 120)}")
    if not any(name in seen for name in OUTPUT_COLUMNS):
        raise LogError(
            f"{path}: row {row}: no output column; expected at least one of {', '.join(OUTPUT_COLUMNS)}"
        )
    return names


def _check_time_unit(t: np.ndarray, path: str) -> None:
    """`LogError` for a log of `SLOW_SAMPLING_MIN_SAMPLES` or more whose median sample
    interval exceeds `MAX_SAMPLE_INTERVAL_S`."""
    dt = float(np.median(np.diff(t)))
    if t.size >= SLOW_SAMPLING_MIN_SAMPLES and dt > MAX_SAMPLE_INTERVAL_S:
        raise LogError(
            f"{path}: column {TIME_COLUMN!r}: the median sample interval is {dt:g} s over {t.size} samples (a "
            f"{t[-1] - t[0]:g} s log), longer than the period of every beam mode of the rigs (the slowest, "
            f"{SLOWEST_BEAM_HZ:g} Hz, lasts {1 / SLOWEST_BEAM_HZ:.2f} s): is t in milliseconds? t is in seconds "
            "(docs/log_format.md); a log really sampled this slowly: --allow-slow-sampling"
        )


def _is_comment(cells: list[str]) -> bool:
    return bool(cells) and cells[0].lstrip().startswith("#")


def _numeric(cells: list[str]) -> bool:
    try:
        [float(c) for c in cells if c.strip() not in MISSING_TOKENS]
    except ValueError:
        return False
    return True


def _header(numbered: list[tuple[int, list[str]]], path: str) -> tuple[int, list[str], list[tuple[int, list[str]]]]:
    """The header's line number and cells, and the rows below it without comments.

    Lines whose first cell starts with `#` are comments (a DAQ's preamble, notes between
    samples). NumPy's `savetxt(..., header="t,V1,w1_tip")` writes the header itself as a
    comment, `# t,V1,w1_tip`: when the first row that is not a comment holds numbers, the
    comment just above it is the header."""
    rows = [(k, r) for k, r in numbered if not _is_comment(r)]
    if not rows:
        raise LogError(f"{path}: only comment lines (starting with '#'); expected a header row (t, inputs, outputs) "
                       "and samples")
    first, cells = rows[0]
    if not _numeric(cells):
        return first, cells, rows[1:]
    above = [(k, r) for k, r in numbered if k < first]
    if above:
        k, comment = above[-1]
        names = [comment[0].lstrip().lstrip("#").strip(), *comment[1:]]
        if TIME_COLUMN in (n.strip() for n in names):  # a commented header, not a note
            return k, names, rows
    raise LogError(f"{path}: row {first}: holds numbers, not column names; the first row that is not a comment "
                   f"is the header (names such as t, V1, w1_tip)")


def read_rows(path: str, expected: str) -> list[list[str]]:
    """The rows of a log file (CSV, or `.mat`/`.parquet`/`.h5` read as the same rows); a file
    that cannot be read is a `LogError` naming it (`expected`: what it should have been)."""
    try:
        if os.path.splitext(path)[1].lower() in formats.SUFFIXES:
            return formats.read_rows(path)
        with open(path, newline="", encoding="utf-8-sig") as fh:
            return list(csv.reader(fh))
    except formats.FormatError as e:
        raise LogError(str(e)) from None
    except FileNotFoundError:
        raise LogError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise LogError(f"{path}: is a directory, expected {expected}") from None
    except UnicodeDecodeError:
        raise LogError(f"{path}: not a text (UTF-8) CSV file") from None
    except OSError as e:
        raise LogError(f"{path}: cannot read: {e.strerror}") from None
    except csv.Error as e:
        raise LogError(f"{path}: not a valid CSV file: {_short(str(e), 80)}") from None


def load_log(
    path: str | os.PathLike, outputs: tuple[str, ...] | None = None, *, allow_slow_sampling: bool = False
) -> Log:
    """Read and validate one log file; raises `LogError` naming file, row and column.

    `outputs`: the output columns to fit (default every one the file has); the
    file's other output columns are then ignored like its derived ones.
    `allow_slow_sampling`: accept a log of 100 samples or more whose median sample
    interval is longer than `MAX_SAMPLE_INTERVAL_S` (refused by default as a `t` in
    milliseconds).
    """
    path = os.fspath(path)
    if special_kind(path) not in (None, "a FIFO (named pipe)"):  # /dev/zero would be read forever
        raise LogError(f"{path}: is {special_kind(path)}, not a regular file; expected a CSV log file")
    rows = read_rows(path, "a CSV log file")
    # Blank lines carry no samples; keep the file's line numbers for messages.
    numbered = [(k, r) for k, r in enumerate(rows, start=1) if any(c.strip() for c in r)]
    if not numbered:
        raise LogError(f"{path}: empty file; expected a header row (t, inputs, outputs) and samples")
    header_row, header, numbered = _header(numbered, path)
    names = _check_header(header, path, header_row, other_columns=outputs is not None)
    if outputs is not None:
        missing = [name for name in outputs if name not in names]
        if missing:
            present = [n for n in names if n in OUTPUT_COLUMNS]
            raise LogError(
                f"{path}: row {header_row}: no column {', '.join(map(repr, missing))} for the fitted outputs; "
                f"the file has outputs {', '.join(present) or 'none'}"
            )
    fitted = tuple(n for n in names if n in OUTPUT_COLUMNS and (outputs is None or n in outputs))
    data = numbered
    if len(data) < 2:
        raise LogError(f"{path}: {len(data)} sample row(s); expected at least 2 rows of samples below the header")
    required = {TIME_COLUMN, *INPUT_COLUMNS}
    used = [k for k, name in enumerate(names) if name in required or name in fitted]
    ignored = tuple(name for name in names if name not in required and name not in fitted)
    values = np.empty((len(data), len(names)))
    for i, (row, cells) in enumerate(data):
        if len(cells) != len(names):
            raise LogError(f"{path}: row {row}: {len(cells)} cells, expected {len(names)} (one per header column)")
        for k in used:
            values[i, k] = _parse_cell(cells[k], path, row, names[k], names[k] in required)
    names = [names[k] for k in used]
    values = values[:, used]
    col = {name: values[:, k] for k, name in enumerate(names)}
    return _validated(path, col, lambda i: f"row {data[i][0]}", fitted, ignored, allow_slow_sampling)


def _check_columns(path: str, col: dict[str, np.ndarray], row, allow_slow_sampling: bool = False) -> None:
    """Strictly increasing `t` in seconds, outputs with values, every value within the rig's physical range."""
    t = col[TIME_COLUMN]
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise LogError(
            f"{path}: {row(i)}, column {TIME_COLUMN!r}: {t[i]:g} does not exceed the previous time "
            f"{t[i - 1]:g}; t must be strictly increasing"
        )
    if not allow_slow_sampling:
        _check_time_unit(t, path)
    for name in OUTPUT_COLUMNS:
        if name in col and not np.any(np.isfinite(col[name])):
            raise LogError(f"{path}: column {name!r}: no values (every cell empty or NaN); drop the column or fill it")
    for name in col:
        limit = LIMITS.get(name, np.inf)
        beyond = np.flatnonzero(np.abs(np.nan_to_num(col[name])) > limit)
        if beyond.size:
            i = int(beyond[0])
            unit = output_table(1)[name].unit
            raise LogError(
                f"{path}: {row(i)}, column {name!r}: {col[name][i]:g} {unit} is outside the physical range of "
                f"the rig (|{name}| <= {limit:g} {unit}); check the column's unit (SI, docs/log_format.md)"
            )


def uniform_times(t: Float[np.ndarray, " K"]) -> tuple[Float[np.ndarray, " K"], float]:
    """`(times, retimed)`: the uniform grid through `t`'s ends and the largest distance of `t` from
    it in sample intervals, when that is at most `ROUNDED_TIMES` but more than round-off;
    else `(t, 0.0)`.

    A DAQ samples on a uniform clock; timestamps written with a few decimals, or stored in
    float32, put the samples up to half a unit of the last digit off it (six decimals at
    300 Hz: 1.5e-4 of an interval; float32 at 1 kHz over 10 s: 4.8e-4). Read on the grid, the
    fit takes the exact solution of the linear rig, reads the inputs by index and can cut
    the log into multiple shooting's segments; an output's error from the change is below
    `2 pi f / fs` times it, 3e-4 of its amplitude at 20 samples per period.
    """
    t = np.asarray(t, float)
    if t.size < 3:
        return t, 0.0
    grid, off = uniform_grid(t)
    return (grid, off) if 1e-9 < off <= ROUNDED_TIMES else (t, 0.0)


def uniform_grid(t: Float[np.ndarray, " K"]) -> tuple[Float[np.ndarray, " K"], float]:
    """The uniform grid through the first and last of the times `t` (at least 2), and the
    largest distance of `t` from it in sample intervals."""
    dt = (t[-1] - t[0]) / (t.size - 1)
    grid = t[0] + np.arange(t.size) * dt
    grid[-1] = t[-1]
    return grid, float(np.max(np.abs(t - grid)) / dt)


def _validated(path: str, col: dict[str, np.ndarray], row, fitted: tuple[str, ...], ignored: tuple[str, ...],
               allow_slow_sampling: bool = False) -> Log:
    """The checks on the values that every log passes, read from a file or given as arrays:
    `col` maps column names to `(K,)` values; `row(i)` names sample `i` in a message. Times
    within rounding of a uniform grid are read on it (`uniform_times`)."""
    _check_columns(path, col, row, allow_slow_sampling)
    t, retimed = uniform_times(col[TIME_COLUMN])
    piezo = np.stack([col.get(c, np.zeros_like(t)) for c in PIEZO_COLUMNS], axis=1)
    if any(c in col for c in MOTOR_COLUMNS):
        missing = [c for c in MOTOR_COLUMNS if c not in col]
        if missing:
            raise LogError(
                f"{path}: row 1: column {missing[0]!r} missing; motor voltages need both {', '.join(MOTOR_COLUMNS)}"
            )
        motor = np.stack([col[c] for c in MOTOR_COLUMNS], axis=1)
    else:
        motor = None
    outputs = {name: col[name] for name in OUTPUT_COLUMNS if name in fitted}
    inputs = tuple(c for c in INPUT_COLUMNS if c in col)
    return Log(path=path, t=t, piezo=piezo, motor=motor, outputs=outputs, inputs=inputs, ignored=ignored,
               retimed=retimed)


def log_from_arrays(
    t, inputs: Mapping[str, Any] | None = None, outputs: Mapping[str, Any] | None = None, *, name: str = "<arrays>",
    fitted: Sequence[str] | None = None, allow_slow_sampling: bool = False,
) -> Log:
    """A log from arrays, validated as `load_log` validates a file (`LogError` naming the column
    and the sample): `t` `(K,)` [s]; `inputs` `{V1, V2, Va1, Va2: (K,)}` [V]; `outputs` `{column: (K,)}`
    in SI units, NaN where missing; `name` stands for the file in messages; `fitted`: the outputs
    to fit (default all); `allow_slow_sampling` as `load_log`'s."""
    inputs, outputs = dict(inputs or {}), dict(outputs or {})
    col: dict[str, np.ndarray] = {}
    for kind, group, known, required in (("time", {TIME_COLUMN: t}, (TIME_COLUMN,), True),
                                         ("input", inputs, INPUT_COLUMNS, True),
                                         ("output", outputs, OUTPUT_COLUMNS, False)):
        for key, values in group.items():
            if key not in known:
                raise LogError(f"{name}: unknown {kind} column {key!r}; expected one of {', '.join(known)}")
            try:
                v = np.asarray(values, dtype=float)
            except (TypeError, ValueError):
                raise LogError(f"{name}: column {key!r}: not an array of numbers") from None
            if v.ndim != 1:
                raise LogError(f"{name}: column {key!r}: expected a 1-d array, got shape {v.shape}")
            if required and not np.all(np.isfinite(v)):
                i = int(np.flatnonzero(~np.isfinite(v))[0])
                raise LogError(f"{name}: sample {i}, column {key!r}: {v[i]!r}; the {kind} column {key!r} needs a "
                               "finite number at every sample (only outputs may be NaN)")
            if not required and np.any(np.isinf(v)):
                i = int(np.flatnonzero(np.isinf(v))[0])
                raise LogError(f"{name}: sample {i}, column {key!r}: {v[i]!r} is not a finite number")
            col[key] = v
    K = col[TIME_COLUMN].shape[0]
    for key, v in col.items():
        if v.shape != (K,):
            raise LogError(f"{name}: column {key!r} has {v.shape[0]} samples, expected {K} like 't'")
    if K < 2:
        raise LogError(f"{name}: {K} sample(s); expected at least 2")
    if not outputs:
        raise LogError(f"{name}: no output column; expected at least one of {', '.join(OUTPUT_COLUMNS)}")
    if fitted is not None:
        missing = [c for c in fitted if c not in outputs]
        if missing:
            raise LogError(f"{name}: no column {', '.join(map(repr, missing))} for the fitted outputs; "
                           f"the log has outputs {', '.join(outputs)}")
    chosen = tuple(c for c in OUTPUT_COLUMNS if c in outputs and (fitted is None or c in fitted))
    ignored = tuple(c for c in outputs if c not in chosen)
    return _validated(name, col, lambda i: f"sample {i}", chosen, ignored, allow_slow_sampling)


def log_from_dataframe(df, *, name: str = "<DataFrame>", fitted: Sequence[str] | None = None,
                       allow_slow_sampling: bool = False) -> Log:
    """A log from a pandas DataFrame with the columns of a log file (`t`, inputs, outputs),
    validated as `load_log` validates a file; `df` needs only `.columns` and `df[c].to_numpy()`.
    With `fitted` named, columns the project does not know are ignored, as in a file."""
    columns = [str(c) for c in df.columns]
    unknown = [c for c in columns if c not in KNOWN_COLUMNS + SIMULATED_COLUMNS]
    if unknown and fitted is None:
        raise UnknownColumnError(f"{name}: unknown column {unknown[0]!r}{_hint(columns)}; expected {TIME_COLUMN}, inputs "
                                 f"{', '.join(INPUT_COLUMNS)} or outputs {', '.join(OUTPUT_COLUMNS)}{_NAME_THE_OUTPUTS}",
                                 unknown)
    if TIME_COLUMN not in columns:
        raise LogError(f"{name}: no column {TIME_COLUMN!r} (time in seconds){_hint(columns)}")
    values = {c: df[c].to_numpy(dtype=float) for c in columns if c in KNOWN_COLUMNS}
    log = log_from_arrays(values.pop(TIME_COLUMN), {c: v for c, v in values.items() if c in INPUT_COLUMNS},
                          {c: v for c, v in values.items() if c in OUTPUT_COLUMNS}, name=name, fitted=fitted,
                          allow_slow_sampling=allow_slow_sampling)
    return dataclasses.replace(log, ignored=log.ignored + tuple(c for c in columns if c not in KNOWN_COLUMNS))


def write_log(
    path: str | os.PathLike,
    t: Float[np.ndarray, " K"],
    outputs: dict[str, Float[np.ndarray, " K"]],
    piezo: Float[np.ndarray, "K 2"] | None = None,
    motor: Float[np.ndarray, "K 2"] | None = None,
) -> None:
    """Write a log in the format `load_log` reads (atomically); NaN outputs become empty cells."""
    path = os.fspath(path)
    t = np.asarray(t, dtype=float)
    columns: dict[str, np.ndarray] = {TIME_COLUMN: t}
    if piezo is not None:
        piezo = np.asarray(piezo, dtype=float)
        columns.update(V1=piezo[:, 0], V2=piezo[:, 1])
    if motor is not None:
        motor = np.asarray(motor, dtype=float)
        columns.update(Va1=motor[:, 0], Va2=motor[:, 1])
    for name, v in outputs.items():
        if name not in OUTPUT_COLUMNS:
            raise LogError(f"{path}: unknown output column {name!r}; expected one of {', '.join(OUTPUT_COLUMNS)}")
        columns[name] = np.asarray(v, dtype=float)
    for name, v in columns.items():
        if v.shape != t.shape:
            raise LogError(f"{path}: column {name!r} has shape {v.shape}, expected {t.shape} like 't'")
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(columns))
        for k in range(t.shape[0]):
            w.writerow(["" if math.isnan(v[k]) else repr(float(v[k])) for v in columns.values()])
