"""Logs as a lab has them (`sysid.data.formats`): `.mat` with variables or one struct, Parquet
and HDF5 when their extras are installed; the same validation and one-line errors as a CSV."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from scipy.io import savemat

from sysid.data.logs import LogError, load_log, write_log

T = np.arange(50) / 500.0
COLUMNS = {"t": T, "V1": np.sin(20 * T), "V2": np.cos(20 * T), "w1_tip": 1e-5 * np.sin(30 * T),
           "strain1": 1e-6 * np.cos(30 * T)}


def same_log(a, b):
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.piezo, b.piezo)
    assert a.output_names == b.output_names
    for n in a.output_names:
        np.testing.assert_array_equal(a.outputs[n], b.outputs[n])


@pytest.fixture
def csv_log(tmp_path):
    path = tmp_path / "ref.csv"
    write_log(path, T, {"w1_tip": COLUMNS["w1_tip"], "strain1": COLUMNS["strain1"]},
              piezo=np.stack([COLUMNS["V1"], COLUMNS["V2"]], axis=1))
    return load_log(path)


def test_mat_variables_and_struct_read_as_the_csv(tmp_path, csv_log):
    savemat(tmp_path / "vars.mat", {k: v[:, None] for k, v in COLUMNS.items()})  # column vectors
    savemat(tmp_path / "struct.mat", {"log": COLUMNS})
    same_log(load_log(tmp_path / "vars.mat"), csv_log)
    same_log(load_log(tmp_path / "struct.mat"), csv_log)


def test_mat_gives_the_csv_errors(tmp_path):
    bad = dict(COLUMNS, t=T.copy())
    bad["t"][10] = bad["t"][9]
    savemat(tmp_path / "time.mat", bad)
    with pytest.raises(LogError, match=r"time.mat: row 12, column 't': .* t must be strictly increasing"):
        load_log(tmp_path / "time.mat")
    savemat(tmp_path / "unit.mat", dict(COLUMNS, w1_tip=1e3 * COLUMNS["w1_tip"] + 20.0))
    with pytest.raises(LogError, match=r"unit.mat: row 2, column 'w1_tip': .* outside the physical range"):
        load_log(tmp_path / "unit.mat")
    savemat(tmp_path / "name.mat", dict(COLUMNS, w1tip=COLUMNS["w1_tip"]))
    with pytest.raises(LogError, match=r"name.mat: row 1, column 6: unknown column 'w1tip'"):
        load_log(tmp_path / "name.mat")
    savemat(tmp_path / "short.mat", dict(COLUMNS, strain1=COLUMNS["strain1"][:-1]))
    with pytest.raises(LogError, match=r"short.mat: column 'strain1' has 49 samples, column 't' has 50"):
        load_log(tmp_path / "short.mat")
    (tmp_path / "junk.mat").write_bytes(b"not a mat file at all" * 10)
    with pytest.raises(LogError, match=r"junk.mat: not a readable MATLAB .mat file"):
        load_log(tmp_path / "junk.mat")
    with pytest.raises(LogError, match=r"none.mat: no such file"):
        load_log(tmp_path / "none.mat")


OPTIONAL = [(".parquet", "pyarrow"), (".h5", "h5py")]


def write_optional(path, suffix, columns):
    """`columns` written as a lab's Parquet table or HDF5 group would hold them."""
    if suffix == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq
        pq.write_table(pa.table(columns), path)
    else:
        import h5py
        with h5py.File(path, "w") as f:
            g = f.create_group("log")
            for k, v in columns.items():
                g[k] = v


@pytest.mark.parametrize("suffix, module", OPTIONAL)
def test_optional_format_missing_package(tmp_path, suffix, module):
    if importlib.util.find_spec(module) is not None:
        pytest.skip(f"{module} is installed")
    path = tmp_path / f"log{suffix}"
    path.write_bytes(b"\0" * 16)
    with pytest.raises(LogError, match=rf"needs the optional package '{module}': pip install"):
        load_log(path)


@pytest.mark.parametrize("suffix, module", OPTIONAL)
def test_optional_format_round_trip(tmp_path, csv_log, suffix, module):
    pytest.importorskip(module)
    path = tmp_path / f"log{suffix}"
    write_optional(path, suffix, COLUMNS)
    same_log(load_log(path), csv_log)
    # The CSV's validation and one-line errors, through the same reader.
    bad = dict(COLUMNS, t=T.copy())
    bad["t"][10] = bad["t"][9]
    write_optional(tmp_path / f"time{suffix}", suffix, bad)
    with pytest.raises(LogError, match=rf"time{suffix}: row 12, column 't': .* t must be strictly increasing"):
        load_log(tmp_path / f"time{suffix}")
    if suffix == ".h5":  # a Parquet table cannot hold columns of unequal length
        write_optional(tmp_path / "short.h5", suffix, dict(COLUMNS, strain1=COLUMNS["strain1"][:-1]))
        with pytest.raises(LogError, match=r"short.h5: column 'strain1' has 49 samples, column '\w+' has 50"):
            load_log(tmp_path / "short.h5")
    (tmp_path / f"junk{suffix}").write_bytes(b"not a table at all" * 10)
    with pytest.raises(LogError, match=rf"junk{suffix}: "):
        load_log(tmp_path / f"junk{suffix}")
