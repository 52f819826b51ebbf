"""Bad inputs of `twfbip fit` and the log reader.

Every bad input must exit with status 2 and one line on stderr that names the
file, row or column (or the parameter) and what was expected. None of these
tests simulates anything.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from twfbip_cli.main import main as twfbip
from sysid.problem.free import FreeParameterError, parse_free, split_names
from sysid.data.logs import LogError, load_log, write_log

GOOD = "t,V1,V2,w1_tip,w2_tip\n0.0,0,0,0,0\n0.01,1,1,1e-6,2e-6\n0.02,1,1,2e-6,\n0.03,1,1,NaN,3e-6\n"


def write(tmp_path, text, name="log.csv"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def main(argv):
    """`twfbip fit ARGV`."""
    return twfbip(["fit", *argv])


def run_fit(capsys, *argv):
    rc = main(list(argv))
    err = capsys.readouterr().err.strip()
    return rc, err


def assert_one_line_error(rc, err, *fragments):
    assert rc == 2, err
    assert err and "\n" not in err, f"expected one line on stderr, got {err!r}"
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in err, f"{fragment!r} not in {err!r}"


def fit_args(path, *extra, free="zeta,gamma", rig="clamped"):
    return (path, "--rig", rig, "--free", free, "--quiet", *extra)


# --- bad logs ---------------------------------------------------------------------------

def test_missing_file(tmp_path, capsys):
    path = str(tmp_path / "nope.csv")
    rc, err = run_fit(capsys, *fit_args(path))
    assert_one_line_error(rc, err, "nope.csv", "no such file")


def test_empty_file(tmp_path, capsys):
    path = write(tmp_path, "")
    rc, err = run_fit(capsys, *fit_args(path))
    assert_one_line_error(rc, err, path, "empty file", "header")


def test_blank_lines_only_is_empty(tmp_path, capsys):
    path = write(tmp_path, "\n\n  \n")
    rc, err = run_fit(capsys, *fit_args(path))
    assert_one_line_error(rc, err, path, "empty file")


def test_no_time_column(tmp_path, capsys):
    path = write(tmp_path, "V1,w1_tip\n0,0\n1,1e-6\n1,2e-6\n")
    rc, err = run_fit(capsys, *fit_args(path))
    assert_one_line_error(rc, err, path, "row 1", "no column 't'")


def test_non_increasing_time(tmp_path, capsys):
    path = write(tmp_path, "t,V1,w1_tip\n0.0,0,0\n0.02,1,1e-6\n0.02,1,2e-6\n0.03,1,3e-6\n")
    rc, err = run_fit(capsys, *fit_args(path))
    assert_one_line_error(rc, err, path, "row 4", "column 't'", "strictly increasing")


def test_decreasing_time(tmp_path, capsys):
    path = write(tmp_path, "t,V1,w1_tip\n0.0,0,0\n0.02,1,1e-6\n0.01,1,2e-6\n")
    rc, err = run_fit(capsys, *fit_args(path))
    assert_one_line_error(rc, err, path, "row 4", "column 't'")


@pytest.mark.parametrize("cell", ["NaN", "nan", ""])
def test_nan_in_input(tmp_path, capsys, cell):
    path = write(tmp_path, f"t,V1,V2,w1_tip\n0.0,0,0,0\n0.01,1,{cell},1e-6\n0.02,1,1,2e-6\n")
    rc, err = run_fit(capsys, *fit_args(path))
    assert_one_line_error(rc, err, path, "row 3", "column 'V2'", "input")


def test_nan_in_time(tmp_path, capsys):
    path = write(tmp_path, "t,V1,w1_tip\n0.0,0,0\nnan,1,1e-6\n0.02,1,2e-6\n")
    rc, err = run_fit(capsys, *fit_args(path))
    assert_one_line_error(rc, err, path, "row 3", "column 't'")


def test_non_numeric_cell(tmp_path, capsys):
    path = write(tmp_path, "t,V1,w1_tip\n0.0,0,0\n0.01,1,abc\n0.02,1,2e-6\n")
    rc, err = run_fit(capsys, *fit_args(path))
    assert_one_line_error(rc, err, path, "row 3", "column 'w1_tip'", "'abc' is not a number")


def test_infinite_input(tmp_path, capsys):
    path = write(tmp_path, "t,V1,w1_tip\n0.0,0,0\n0.01,inf,1e-6\n0.02,1,2e-6\n")
    rc, err = run_fit(capsys, *fit_args(path))
    assert_one_line_error(rc, err, path, "row 3", "column 'V1'", "finite")


def test_unknown_column(tmp_path, capsys):
    path = write(tmp_path, "t,V1,w1_tip,theta3\n0.0,0,0,0\n0.01,1,1e-6,0\n0.02,1,2e-6,0\n")
    rc, err = run_fit(capsys, *fit_args(path))
    assert_one_line_error(rc, err, path, "row 1", "column 4", "unknown column 'theta3'", "w1_tip", "--outputs")


def test_the_labs_own_columns_are_ignored_once_the_outputs_are_named(tmp_path):
    text = "t,sample,V1,w1_tip,temperature\n0.0,0,0,0,21.5\n0.01,1,1,1e-6,21.5\n0.02,2,1,2e-6,21.6\n"
    with pytest.raises(LogError, match=r"row 1: unknown columns 'sample' \(column 2\), 'temperature' \(column 5\)"):
        load_log(write(tmp_path, text))
    log = load_log(write(tmp_path, text), ("w1_tip",))
    assert log.output_names == ("w1_tip",) and log.ignored == ("sample", "temperature")
    np.testing.assert_array_equal(log.outputs["w1_tip"], [0, 1e-6, 2e-6])
    # A misspelt fitted output is still an error, not a column silently left out.
    with pytest.raises(LogError, match=r"no column 'w1tip' for the fitted outputs"):
        load_log(write(tmp_path, text), ("w1tip",))


def test_the_time_column_under_another_name_is_named(tmp_path, capsys):
    path = write(tmp_path, GOOD.replace("t,", "time,", 1))
    rc, err = run_fit(capsys, *fit_args(path))
    assert_one_line_error(rc, err, path, "row 1", "unknown column 'time'", "the time column is named 't'")


def test_comment_lines_and_numpy_savetxt_headers(tmp_path):
    """A DAQ's `#` preamble and notes are skipped (line numbers kept in messages), and the
    header NumPy's `savetxt(header=...)` writes as a comment is the header."""
    t = np.arange(5) / 100.0
    data = np.stack([t, np.ones_like(t), 1e-6 * t], axis=1)
    path = str(tmp_path / "savetxt.csv")
    np.savetxt(path, data, delimiter=",", header="t,V1,w1_tip")
    log = load_log(path)
    np.testing.assert_array_equal(log.t, t)
    np.testing.assert_array_equal(log.outputs["w1_tip"], 1e-6 * t)
    text = "# rig 3, 1 kHz\n# operator: A\nt,V1,w1_tip\n0.0,0,0\n# paused\n0.01,1,1e-6\n0.02,x,2e-6\n"
    with pytest.raises(LogError, match=r"row 7, column 'V1': 'x' is not a number"):
        load_log(write(tmp_path, text))
    log = load_log(write(tmp_path, text.replace(",x,", ",1,")))
    np.testing.assert_array_equal(log.t, [0.0, 0.01, 0.02])
    samples = "0.0,0,0\n0.01,1,1e-6\n0.02,1,2e-6\n"
    with pytest.raises(LogError, match=r"row 1: holds numbers, not column names"):
        load_log(write(tmp_path, samples))
    with pytest.raises(LogError, match=r"row 2: holds numbers, not column names"):
        load_log(write(tmp_path, "# rig 3, 1 kHz\n" + samples))


@pytest.mark.parametrize("sep, said", [(";", "separated by ';'"), ("\t", "separated by tabs")])
def test_another_separator_is_named(tmp_path, capsys, sep, said):
    path = write(tmp_path, GOOD.replace(",", sep))
    rc, err = run_fit(capsys, *fit_args(path))
    assert_one_line_error(rc, err, path, "row 1", "column 1", said, "comma separated")


def test_units_in_the_names_are_named(tmp_path, capsys):
    path = write(tmp_path, GOOD.replace("t,V1,V2,w1_tip", "t [s],V1 (V),V2,w1_tip [mm]", 1))
    rc, err = run_fit(capsys, *fit_args(path))
    assert_one_line_error(rc, err, path, "row 1", "'t [s]' (column 1)", "names carry no units", "SI units",
                          "'w1_tip [mm]' -> 'w1_tip'")


def test_unknown_free_parameter(tmp_path, capsys):
    path = write(tmp_path, GOOD)
    rc, err = run_fit(capsys, *fit_args(path, free="zeta,gama"))
    assert_one_line_error(rc, err, "unknown free parameter 'gama'", "gamma")


def test_no_output_column(tmp_path, capsys):
    path = write(tmp_path, "t,V1,V2\n0.0,0,0\n0.01,1,1\n0.02,1,1\n")
    rc, err = run_fit(capsys, *fit_args(path))
    assert_one_line_error(rc, err, path, "row 1", "no output column", "w1_tip")


# --- further bad inputs -------------------------------------------------------------------

def test_output_column_without_values(tmp_path, capsys):
    path = write(tmp_path, "t,V1,w1_tip,w2_tip\n0.0,0,0,\n0.01,1,1e-6,NaN\n0.02,1,2e-6,\n")
    rc, err = run_fit(capsys, *fit_args(path))
    assert_one_line_error(rc, err, path, "column 'w2_tip'", "no values")


def test_wrong_number_of_cells(tmp_path, capsys):
    path = write(tmp_path, "t,V1,w1_tip\n0.0,0,0\n0.01,1\n0.02,1,2e-6\n")
    rc, err = run_fit(capsys, *fit_args(path))
    assert_one_line_error(rc, err, path, "row 3", "2 cells, expected 3")


def test_duplicate_column(tmp_path, capsys):
    path = write(tmp_path, "t,V1,w1_tip,V1\n0.0,0,0,0\n0.01,1,1e-6,1\n0.02,1,2e-6,1\n")
    rc, err = run_fit(capsys, *fit_args(path))
    assert_one_line_error(rc, err, path, "column 4", "'V1' appears twice")


def test_one_motor_column_only(tmp_path, capsys):
    path = write(tmp_path, "t,Va1,X\n0.0,0,0\n0.01,1,1e-3\n0.02,1,2e-3\n")
    rc, err = run_fit(capsys, *fit_args(path, rig="robot", free="K_t"))
    assert_one_line_error(rc, err, path, "'Va2' missing")


def test_output_that_the_rig_locks(tmp_path, capsys):
    path = write(tmp_path, "t,V1,theta1\n0.0,0,0\n0.01,1,1e-3\n0.02,1,2e-3\n")
    rc, err = run_fit(capsys, *fit_args(path))
    assert_one_line_error(rc, err, path, "column 'theta1'", "always zero on the 'clamped' rig")
    # With columns the rig does move, the refusal says how to fit them alone.
    path = write(tmp_path, "t,V1,theta1,w1_tip,X\n0.0,0,0,0,0\n0.01,1,1e-3,1e-6,0\n0.02,1,2e-3,2e-6,0\n", "mixed.csv")
    rc, err = run_fit(capsys, *fit_args(path))
    assert_one_line_error(rc, err, path, "column 'X'", "always zero", "--outputs w1_tip")
    assert err.endswith("--outputs w1_tip")


def test_second_log_is_checked_too(tmp_path, capsys):
    good = write(tmp_path, GOOD, "a.csv")
    bad = write(tmp_path, "t,V1,w1_tip\n0.0,0,0\n0.01,x,1e-6\n0.02,1,2e-6\n", "b.csv")
    rc, err = run_fit(capsys, good, bad, "--rig", "clamped", "--free", "gamma", "--quiet")
    assert_one_line_error(rc, err, "b.csv", "row 3", "column 'V1'")


@pytest.mark.parametrize(
    "free, fragments",
    [
        ("zeta[2,0]", ("zeta[2,0]", "out of range", "(2, 2)")),
        ("zeta[0]", ("zeta[0]", "out of range")),
        ("K_t[0]", ("K_t[0]", "scalar")),
        ("gamma,gamma[1]", ("gamma[1]", "twice")),
        ("y0.theta1", ("theta1", "locked")),
        ("y0.theta7", ("unknown initial state",)),
        (",", ("no free parameter",)),
    ],
)
def test_bad_free_lists(tmp_path, capsys, free, fragments):
    path = write(tmp_path, GOOD)
    rc, err = run_fit(capsys, *fit_args(path, free=free))
    assert_one_line_error(rc, err, *fragments)


@pytest.mark.parametrize(
    "extra, fragments",
    [
        (("--set", "zeta=[[0.01,0.02],[0.01"), ("--set zeta", "not valid JSON")),
        (("--set", "zeta"), ("--set 'zeta'", "NAME=VALUE")),
        (("--set", "K_x=1"), ("unknown parameter 'K_x'",)),
        (("--set", "R_a=-1"), ("'R_a'", "> 0")),
        (("--set", "gamma=[1,2,3]"), ("'gamma'", "shape (2,)")),
        (("--set", "zeta=[[0.01,0.02,0.03],[0.01,0.02,0.03]]", "--modes", "2"), ("3 modes", "--modes is 2")),
        (("--init", "K_t=0.03"), ("--init K_t", "not free")),
        (("--init", "gamma=[1e-5]"), ("--init gamma", "shape (2,)")),
        (("--init", "zeta=0"), ("zeta[0,0]", "above 0")),
        (("--modes", "9"), ("--modes", "got 9", "1..8")),
        (("--starts", "0"), ("--starts", "got 0")),
        (("--optimizer", "bfgs"), ("--optimizer", "bfgs")),
        (("--plot", "fit.txt"), ("--plot fit.txt", "unsupported format")),
        (("--out", "/no/such/folder/result.json"), ("--out", "does not exist")),
        (("--y0", "X=0.1"), ("'X'", "locked")),
    ],
)
def test_bad_options(tmp_path, capsys, extra, fragments):
    path = write(tmp_path, GOOD)
    rc, err = run_fit(capsys, *fit_args(path, *extra))
    assert_one_line_error(rc, err, *fragments)


def test_missing_required_options(tmp_path, capsys):
    path = write(tmp_path, GOOD)
    rc, err = run_fit(capsys, path, "--free", "gamma")
    assert_one_line_error(rc, err, "--rig")
    rc, err = run_fit(capsys, path, "--rig", "clamped")
    assert_one_line_error(rc, err, "--free")


def test_help_exits_zero(capsys):
    assert main(["--help"]) == 0
    assert "--free" in capsys.readouterr().out


# --- the reader itself ----------------------------------------------------------------------

def test_load_good_log(tmp_path):
    log = load_log(write(tmp_path, GOOD))
    assert len(log) == 4
    np.testing.assert_array_equal(log.t, [0.0, 0.01, 0.02, 0.03])
    assert log.piezo.shape == (4, 2) and log.motor is None
    assert log.output_names == ("w1_tip", "w2_tip")
    assert math.isnan(log.outputs["w2_tip"][2]) and math.isnan(log.outputs["w1_tip"][3])
    assert log.outputs["w2_tip"][3] == 3e-6


def test_rounded_timestamps_are_read_on_their_uniform_grid(tmp_path):
    """float32 or six-decimal times of a uniform clock are read on the grid through their ends
    (`retimed` says how far off they were); times as logged stay bitwise, and a clock that is
    really uneven stays as it is."""
    exact = np.arange(3001) / 1000.0
    for stored, bound in ((exact.astype(np.float32).astype(float), 1e-3), (np.round(np.arange(901) / 300.0, 6), 3e-4)):
        path = tmp_path / "rounded.csv"
        path.write_text("t,V1,w1_tip\n" + "".join(f"{float(tk)!r},0.5,1e-6\n" for tk in stored))
        log = load_log(path)
        steps = np.diff(log.t)
        assert np.max(np.abs(steps - steps.mean())) < 1e-12 and log.t[0] == stored[0] and log.t[-1] == stored[-1]
        assert 1e-9 < log.retimed <= bound, log.retimed
    path = tmp_path / "exact.csv"
    path.write_text("t,V1,w1_tip\n" + "".join(f"{float(tk)!r},0.5,1e-6\n" for tk in exact))
    log = load_log(path)
    np.testing.assert_array_equal(log.t, exact)
    assert log.retimed == 0.0
    uneven = exact + 1e-5 * np.sin(np.arange(exact.size))  # 1 % of an interval: a clock's jitter, not rounding
    path.write_text("t,V1,w1_tip\n" + "".join(f"{float(tk)!r},0.5,1e-6\n" for tk in uneven))
    log = load_log(path)
    np.testing.assert_array_equal(log.t, uneven)
    assert log.retimed == 0.0


def test_missing_piezo_column_is_zero_volts_and_motor_columns_are_read(tmp_path):
    text = "t,Va1,Va2,V1,theta1\n0.0,0,0,1,0\n0.5,2,3,1,1e-3\n1.0,2,3,1,2e-3\n"
    log = load_log(write(tmp_path, text))
    np.testing.assert_array_equal(log.piezo[:, 1], 0.0)
    np.testing.assert_array_equal(log.piezo[:, 0], 1.0)
    np.testing.assert_array_equal(log.motor, [[0, 0], [2, 3], [2, 3]])


def test_write_log_round_trip(tmp_path):
    t = np.linspace(0.0, 1.0, 11)
    w = np.sin(t)
    w[3] = np.nan
    path = str(tmp_path / "rt.csv")
    write_log(path, t, {"w1_tip": w}, piezo=np.stack([t, 2 * t], axis=1))
    log = load_log(path)
    np.testing.assert_array_equal(log.t, t)
    np.testing.assert_array_equal(log.piezo[:, 1], 2 * t)
    np.testing.assert_array_equal(np.isnan(log.outputs["w1_tip"]), np.isnan(w))
    np.testing.assert_array_equal(log.outputs["w1_tip"][~np.isnan(w)], w[~np.isnan(w)])


def test_load_log_raises_log_error(tmp_path):
    with pytest.raises(LogError, match=r"row 3, column 'V1'"):
        load_log(write(tmp_path, "t,V1,X\n0,0,0\n1,?,1\n2,0,2\n"))


def test_free_names_split_and_parse():
    import twfbip_jax as tj

    assert split_names("zeta[0,1], gamma,K_t") == ["zeta[0,1]", "gamma", "K_t"]
    p = tj.Params.paper(2)
    labels = [e.label for e in parse_free("zeta[0,1],gamma,K_t,y0.q1_1_dot", p, n_experiments=2)]
    assert labels == ["zeta[0,1]", "gamma[0]", "gamma[1]", "K_t", "y0.q1_1_dot[0]", "y0.q1_1_dot[1]"]
    with pytest.raises(FreeParameterError, match="unknown free parameter 'L_x'"):
        parse_free("L_x", p)
