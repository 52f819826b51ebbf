"""Log files as a lab has them: MATLAB `.mat`, Parquet and HDF5, read into the CSV reader's rows.

Each format holds named columns, the names and SI units of the CSV log
(docs/log_format.md):

- `.mat` (`scipy.io.loadmat`): one variable per column (`t`, `V1`, `w1_tip`, ...), or
  a single struct whose fields are the columns (`log.t`, `log.w1_tip`, ...);
  MATLAB v7.3 files are HDF5 and are read as `.h5`;
- `.parquet` (the `pyarrow` extra): one column per log column;
- `.h5` / `.hdf5` (the `h5py` extra): one 1-D dataset per column, at the file's root
  or in its single group.

`read_rows` turns the file into the rows the CSV reader parses (`sysid.data.logs`): a
header row of names and one row of numbers per sample, so every format passes the
same validation and gives the same one-line errors (sample `k`, from 1, is row
`k + 1`, as in a CSV file with its header). The optional packages are imported only
when a file needs them; a missing one is a one-line error naming the extra to install.
"""

from __future__ import annotations

import os

import numpy as np

#: Suffixes this module reads (a CSV is read by `sysid.data.logs` itself).
SUFFIXES = (".mat", ".parquet", ".h5", ".hdf5")
EXTRAS = {"pyarrow": "parquet", "h5py": "hdf5"}


class FormatError(ValueError):
    """A log file in one of these formats cannot be read; the message names the file."""


def _require(module: str, path: str):
    try:
        return __import__(module, fromlist=["_"])
    except ImportError:
        raise FormatError(
            f"{path}: reading {os.path.splitext(path)[1]} logs needs the optional package {module.split('.')[0]!r}: "
            f"pip install 'twfbip-jax[{EXTRAS[module.split('.')[0]]}]' (or save the log as CSV)"
        ) from None


def _column(path: str, name: str, value) -> np.ndarray:
    """One column as a 1-D float array (a MATLAB row or column vector is fine)."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise FormatError(f"{path}: column {name!r}: not numeric; expected a vector of numbers") from None
    a = np.squeeze(a)
    if a.ndim == 0:
        a = a.reshape(1)
    if a.ndim != 1:
        raise FormatError(f"{path}: column {name!r}: shape {np.shape(value)}; expected a vector (one value per sample)")
    return a


def _mat_columns(path: str) -> dict:
    from scipy.io import loadmat
    from scipy.io.matlab import MatReadError

    try:
        data = loadmat(path, squeeze_me=True, struct_as_record=False)
    except NotImplementedError:  # MATLAB v7.3: an HDF5 file
        return _h5_columns(path)
    except (MatReadError, ValueError, OSError) as e:
        raise FormatError(f"{path}: not a readable MATLAB .mat file: {str(e)[:80]}") from None
    variables = {k: v for k, v in data.items() if not k.startswith("__")}
    if len(variables) == 1:
        (name, value), = variables.items()
        if hasattr(value, "_fieldnames"):  # one struct: its fields are the columns
            return {f: getattr(value, f) for f in value._fieldnames}
        if isinstance(value, np.ndarray) and value.dtype.names:
            return {f: value[f] for f in value.dtype.names}
    return variables


def _parquet_columns(path: str) -> dict:
    pq = _require("pyarrow.parquet", path)
    try:
        table = pq.read_table(path)
    except Exception as e:  # pyarrow raises its own error types for a damaged file
        raise FormatError(f"{path}: not a readable Parquet file: {str(e)[:80]}") from None
    return {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}


def _h5_columns(path: str) -> dict:
    h5py = _require("h5py", path)
    try:
        with h5py.File(path, "r") as f:
            root = f
            groups = [k for k in f if isinstance(f[k], h5py.Group)]
            datasets = [k for k in f if isinstance(f[k], h5py.Dataset)]
            if not datasets and len(groups) == 1:
                root = f[groups[0]]
            return {k: root[k][()] for k in root if isinstance(root[k], h5py.Dataset)}
    except OSError as e:
        raise FormatError(f"{path}: not a readable HDF5 file: {str(e)[:80]}") from None


READERS = {".mat": _mat_columns, ".parquet": _parquet_columns, ".h5": _h5_columns, ".hdf5": _h5_columns}


def read_rows(path: str | os.PathLike) -> list[list[str]]:
    """The header and sample rows of a `.mat`, `.parquet` or `.h5` log, as the CSV reader's cells."""
    path = os.fspath(path)
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in READERS:
        raise FormatError(f"{path}: unknown log format {suffix!r}; expected .csv, {', '.join(SUFFIXES)}")
    if not os.path.exists(path):
        raise FormatError(f"{path}: no such file")
    if os.path.isdir(path):
        raise FormatError(f"{path}: is a directory, expected a log file")
    raw = READERS[suffix](path)
    if not raw:
        raise FormatError(f"{path}: no columns; expected columns such as t, V1, w1_tip")
    columns = {str(name): _column(path, str(name), value) for name, value in raw.items()}
    lengths = {name: a.size for name, a in columns.items()}
    first = next(iter(columns))
    for name, n in lengths.items():
        if n != lengths[first]:
            raise FormatError(f"{path}: column {name!r} has {n} samples, column {first!r} has {lengths[first]}; "
                              "every column needs one value per sample")
    names = list(columns)
    values = np.stack([columns[n] for n in names], axis=1)
    return [names] + [[repr(float(v)) for v in row] for row in values]
