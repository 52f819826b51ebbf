"""Every failure is one clear line, checked before the work, and nothing is lost (docs/errors.md).

The command-line cases check what a user sees: exit status, at most three lines on
standard error, no traceback, and an existing result file byte-for-byte unchanged. The
cases about the process itself (a signal, Ctrl-C, the cache folder the console sets up,
a refusal end to end) run `twfbip` in a subprocess; the refusals of bad input and bad
outputs run the console's `main` in this process, with the warnings a shell would show
added to standard error, since a subprocess would spend its time importing JAX. Library
cases run in-process.
"""

import contextlib
import io
import math
import os
import signal
import stat
import subprocess
import sys
import time
import warnings

import equinox as eqx
import jax
import numpy as np
import pytest

import twfbip_jax as tj
from sysid.data.logs import write_log

OLD = b'{"an": "old result"}\n'


def twfbip_process(*argv, timeout=120):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop("TWFBIP_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "twfbip_cli.main", *argv], capture_output=True, text=True,
                          timeout=timeout, env=env)


# Python's default filters hide these from a shell; every other warning reaches its stderr.
HIDDEN_WARNINGS = (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning)


def twfbip(*argv):
    """`twfbip argv` by the console's `main` in this process: its exit status, its standard
    output, and its standard error with the warnings raised on the way."""
    from twfbip_cli.main import main

    out, err = io.StringIO(), io.StringIO()
    debug = os.environ.pop("TWFBIP_DEBUG", None)
    try:
        with warnings.catch_warnings(record=True) as caught, contextlib.redirect_stdout(out), \
                contextlib.redirect_stderr(err):
            warnings.simplefilter("default")
            status = main(list(argv))
    finally:
        if debug is not None:
            os.environ["TWFBIP_DEBUG"] = debug
    shown = "".join(warnings.formatwarning(w.message, w.category, w.filename, w.lineno)
                    for w in caught if not issubclass(w.category, HIDDEN_WARNINGS))
    return subprocess.CompletedProcess(list(argv), status, out.getvalue(), err.getvalue() + shown)


def assert_clean_failure(proc, status, *fragments):
    err = proc.stderr.strip()
    assert proc.returncode == status, (proc.returncode, err)
    assert err and len(err.splitlines()) <= 3, err
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in err, (fragment, err)


@pytest.fixture
def old_result(tmp_path):
    path = tmp_path / "res.json"
    path.write_bytes(OLD)
    return path


def clamped_log(tmp_path, name, w1, w2):
    t = np.linspace(0.0, 0.1, 11)
    path = tmp_path / name
    write_log(path, t, {"w1_tip": w1 * np.ones_like(t), "w2_tip": w2 * np.ones_like(t)}, piezo=np.ones((11, 2)))
    return str(path)


def test_nonsense_logs_are_refused_and_the_old_result_survives(tmp_path, old_result):
    huge = clamped_log(tmp_path, "huge.csv", 1e300, 1e295)
    proc = twfbip("fit", huge, "--rig", "clamped", "--free", "zeta,gamma", "--out", str(old_result))
    assert_clean_failure(proc, 2, "huge.csv", "w1_tip", "physical range")
    zeros = clamped_log(tmp_path, "zeros.csv", 0.0, 0.0)
    proc = twfbip("fit", zeros, "--rig", "clamped", "--free", "zeta,gamma", "--out", str(old_result))
    assert_clean_failure(proc, 2, "constant", "no information")
    assert old_result.read_bytes() == OLD


@pytest.mark.parametrize(
    "argv, fragments",
    [
        (["--rtol", "inf", "--atol", "inf"], ["--rtol", "finite"]),
        (["--max-steps", "0"], ["--max-steps", ">= 1"]),
        (["--samples", "100000000"], ["--samples", "GiB"]),
        (["--set", "K_t=true"], ["--set K_t", "number"]),
        (["--t1", "nan"], ["--t1", "finite"]),
    ],
)
def test_simulate_bad_settings(tmp_path, argv, fragments):
    out = tmp_path / "old.csv"
    out.write_bytes(OLD)
    proc = twfbip("simulate", "--scenario", "straight", "--out", str(out), *argv)
    assert_clean_failure(proc, 2, *fragments)
    assert out.read_bytes() == OLD


def test_unwritable_outputs_fail_before_the_work(tmp_path, old_result):
    proc = twfbip("simulate", "--scenario", "straight", "--out", str(tmp_path))
    assert_clean_failure(proc, 2, "--out", "is a folder")
    log = clamped_log(tmp_path, "log.csv", 1e-5, 2e-5)
    # /proc takes no new files, even for root (a chmod-ed folder would not stop root).
    proc = twfbip("fit", log, "--rig", "clamped", "--free", "gamma", "--out", "/proc/twfbip-res.json")
    assert_clean_failure(proc, 2, "--out", "cannot write")
    proc = twfbip("reproduce", "--quick", "--out", "/proc/twfbip-results")
    assert_clean_failure(proc, 2, "--out")
    proc = twfbip("study", "convergence", "--out", str(old_result))
    assert_clean_failure(proc, 2, "not a folder")
    assert old_result.read_bytes() == OLD


def test_binary_file_gives_a_short_line(tmp_path):
    path = tmp_path / "nul.csv"
    path.write_bytes(b"\0" * 8192)
    proc = twfbip_process("fit", str(path), "--rig", "clamped", "--free", "gamma")
    assert_clean_failure(proc, 2, "nul.csv")
    # The bad "column name" is quoted by a short prefix; the rest of the line lists the valid columns.
    assert "\\x00" * 41 not in proc.stderr and len(proc.stderr) < 1000


def test_interrupt_exits_130_with_one_line(tmp_path, old_result):
    t = np.linspace(0.0, 1.0, 301)
    path = tmp_path / "sweep.csv"
    write_log(path, t, {"w1_tip": 1e-5 * np.sin(40 * t), "w2_tip": 1e-5 * np.cos(40 * t)},
              piezo=np.stack([np.sin(40 * t), np.cos(40 * t)], axis=1))
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "twfbip_cli.main", "fit", str(path), "--rig", "clamped", "--free", "zeta,gamma",
         "--out", str(old_result)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )
    # Wait until the fit has started (its first progress line), then press Ctrl-C.
    deadline = time.monotonic() + 120
    first = proc.stderr.readline()
    assert first and time.monotonic() < deadline, first
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    _, rest = proc.communicate(timeout=120)
    lines = [line for line in rest.strip().splitlines() if "interrupted" in line or "Traceback" in line]
    assert proc.returncode == 130, rest
    assert lines == ["twfbip fit: interrupted; no partial files written"], rest
    assert old_result.read_bytes() == OLD
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".res.json")]


def test_simulate_csv_has_the_umask_permissions(tmp_path, straight_run):
    from twfbip_cli.main import main

    out = tmp_path / "run.csv"
    old = os.umask(0o022)
    try:
        # Same static structure as the conftest straight run: no new compile.
        assert main(["simulate", "--scenario", "straight", "--t1", "2", "--samples", "101",
                     "--rtol", "1e-10", "--atol", "1e-12", "--out", str(out)]) == 0
    finally:
        os.umask(old)
    assert out.stat().st_mode & 0o777 == 0o644


# --- special files, memory, units of time, the cache folder, signals ------------------------

def assert_one_line(proc, status, *fragments):
    """Exit `status`, exactly one line on standard error, holding every fragment."""
    err = proc.stderr.strip()
    assert proc.returncode == status, (proc.returncode, err)
    assert len(err.splitlines()) == 1, err
    for fragment in fragments:
        assert fragment in err, (fragment, err)


def _nodes(tmp_path):
    """A FIFO, and a copy of /dev/full where mknod is allowed: `{name: (path, what it is)}`."""
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    nodes = {"fifo": (fifo, "FIFO")}
    device = tmp_path / "full"
    try:
        os.mknod(device, 0o666 | stat.S_IFCHR, os.makedev(1, 7))
        nodes["device"] = (device, "character device")
    except (PermissionError, OSError):
        pass
    return nodes


def _same_node(path, before):
    after = os.lstat(path)
    return stat.S_IFMT(after.st_mode) == stat.S_IFMT(before.st_mode) and after.st_rdev == before.st_rdev


def test_outputs_onto_special_files_are_refused_before_the_work(tmp_path, old_result):
    nodes = _nodes(tmp_path)
    if "device" not in nodes:
        print("mknod not allowed here: the device-node case is skipped, the FIFO case runs")
    log = clamped_log(tmp_path, "log.csv", 1e-5, 2e-5)
    link = tmp_path / "link.json"
    link.symlink_to(nodes["fifo"][0])
    cases = [(["simulate", "--scenario", "straight", "--out"], nodes["fifo"][0], "--out"),
             (["fit", log, "--rig", "clamped", "--free", "gamma", "--out", str(old_result), "--plot"], link, "--plot")]
    if "device" in nodes:
        cases.append((["fit", log, "--rig", "clamped", "--free", "gamma", "--out"], nodes["device"][0], "--out"))
    for argv, target, option in cases:
        before = os.lstat(target)
        proc = twfbip(*argv, str(target))
        assert_one_line(proc, 2, option, str(target), "not a regular file")
        assert _same_node(target, before) and link.is_symlink()
    assert old_result.read_bytes() == OLD
    # Inside an output folder: montecarlo's summary.json a FIFO.
    out = tmp_path / "mc"
    out.mkdir()
    os.mkfifo(out / "summary.json")
    before = os.lstat(out / "summary.json")
    proc = twfbip("montecarlo", "--scenario", "straight", "--draws", "4", "--vary", "K_t~normal(0.03,0.001)",
                  "--out", str(out))
    assert_one_line(proc, 2, "summary.json", "FIFO")
    assert _same_node(out / "summary.json", before) and sorted(p.name for p in out.iterdir()) == ["summary.json"]
    proc = twfbip("study", "convergence", "--out", str(out))  # its file names vary: any special file
    assert_one_line(proc, 2, "summary.json", "FIFO")
    assert _same_node(out / "summary.json", before) and sorted(p.name for p in out.iterdir()) == ["summary.json"]


def test_a_device_as_an_input_file_is_refused(tmp_path, old_result):
    # /dev/zero read as a log or a JSON file would never end (it fills the memory).
    proc = twfbip("fit", "/dev/zero", "--rig", "clamped", "--free", "gamma", "--out", str(old_result))
    assert_one_line(proc, 2, "/dev/zero", "character device", "not a regular file")
    proc = twfbip("simulate", "--scenario", "straight", "--params", "/dev/zero", "--out", str(old_result))
    assert_one_line(proc, 2, "--params /dev/zero", "character device")
    assert old_result.read_bytes() == OLD


def test_a_symlink_is_written_through(tmp_path):
    from twfbip_jax.files import check_writable, write_json

    target = tmp_path / "real.json"
    target.write_bytes(OLD)
    link = tmp_path / "link.json"
    link.symlink_to(target)
    check_writable(link, "--out")
    write_json(link, {"new": 1})
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert target.read_text() == '{\n  "new": 1\n}\n'


@pytest.mark.parametrize("argv", [
    ["montecarlo", "--scenario", "straight", "--draws", "1000000000", "--vary", "K_t~normal(0.03,0.001)"],
    ["sweep", "--scenario", "straight", "--grid", "K_t=0.01:0.04:100000", "--grid", "zeta[0,0]=0.01:0.02:100000"],
])
def test_an_ensemble_that_cannot_fit_in_memory_is_refused_at_once(tmp_path, argv):
    out = tmp_path / "mc"
    out.mkdir()
    (out / "summary.json").write_bytes(OLD)
    started = time.monotonic()
    proc = twfbip(*argv, "--out", str(out))
    assert_one_line(proc, 2, "GiB", "memory available", "fewer")
    assert time.monotonic() - started < 60  # no draw made, nothing compiled
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"] and (out / "summary.json").read_bytes() == OLD


def test_ensemble_memory_estimate_counts_draws_and_runs_in_flight():
    from experiments.montecarlo import Study, ensemble_bytes
    from twfbip_jax.structure.outputs import output_bytes

    base = tj.Params.paper(2)
    study = Study("straight", tj.Model(), tj.SolverOptions(), 1.0, 101, ("theta1",))
    per_draw = ensemble_bytes(study, base, 2, 1, 1) - ensemble_bytes(study, base, 1, 1, 1)
    assert per_draw >= 3 * 8 * 101  # every draw's band is kept (pieces, stack, gathered)
    many = ensemble_bytes(study, base, 10**6, 64, 2)
    assert many - ensemble_bytes(study, base, 10**6 - 1, 64, 2) == per_draw
    # In flight: chunk x devices runs, each its whole simulation (simulate's estimate).
    assert many - ensemble_bytes(study, base, 10**6, 32, 2) == 64 * output_bytes(2, 101)
    assert ensemble_bytes(study, base, 3, 64, 2) - 3 * per_draw == ensemble_bytes(study, base, 4, 64, 2) - 4 * per_draw


def test_a_log_in_milliseconds_is_refused(tmp_path, old_result):
    t = np.arange(4001.0)  # 0, 1, ... 4000: milliseconds read as seconds
    path = tmp_path / "ms.csv"
    write_log(path, t, {"w1_tip": 1e-5 * np.sin(t / 50)}, piezo=np.stack([np.sin(t / 50)] * 2, axis=1))
    proc = twfbip("fit", str(path), "--rig", "clamped", "--free", "gamma", "--out", str(old_result))
    assert_one_line(proc, 2, "ms.csv", "column 't'", "is t in milliseconds?", "--allow-slow-sampling")
    assert old_result.read_bytes() == OLD
    from sysid.data.logs import LogError, load_log

    with pytest.raises(LogError, match="milliseconds"):
        load_log(path)
    assert len(load_log(path, allow_slow_sampling=True)) == 4001
    assert len(load_log(clamped_log(tmp_path, "s.csv", 1e-5, 2e-5))) == 11  # 100 Hz in seconds: fine


def test_an_unusable_cache_folder_is_one_warning_and_the_run_goes_on(tmp_path):
    cache = tmp_path / "a-file"
    cache.write_bytes(OLD)
    env = dict(os.environ, TWFBIP_CACHE_DIR=str(cache))
    env.pop("TWFBIP_NO_CACHE", None)
    env.pop("TWFBIP_PROGRAM_CACHE", None)
    proc = subprocess.run([sys.executable, "-m", "twfbip_cli.main", "modes", "--rig", "clamped", "--modes", "1"],
                          capture_output=True, text=True, timeout=300, env=env)
    assert_one_line(proc, 0, "TWFBIP_CACHE_DIR", str(cache), "running without the cache")
    assert "natural frequencies" in proc.stdout
    assert cache.read_bytes() == OLD


@pytest.mark.parametrize("name, status, word", [("SIGTERM", 143, "terminated"), ("SIGHUP", 129, "hung up")])
def test_a_stop_signal_during_a_write_leaves_the_old_file_and_no_temporary(tmp_path, old_result, name, status, word):
    # The handler the console installs, a write under way, then the signal.
    code = (
        "import os, signal, sys\n"
        "from twfbip_cli.main import _exit_on_interrupt\n"
        "from twfbip_jax.files import atomic_path\n"
        "_exit_on_interrupt('fit')\n"
        f"with atomic_path({str(old_result)!r}) as tmp:\n"
        "    open(tmp, 'w').write('half')\n"
        f"    os.kill(os.getpid(), signal.{name})\n"
        "    import time; time.sleep(30)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert_one_line(proc, status, "twfbip fit:", word, "no partial files written")
    assert old_result.read_bytes() == OLD
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res.json"]


# --- the library ------------------------------------------------------------------------------

@pytest.mark.parametrize("t1", [-1.0, 0.0, math.nan, math.inf])
def test_simulate_refuses_end_times_it_cannot_honour(paper2, t1):
    with pytest.raises(ValueError, match="t1"):
        tj.simulate(paper2, t1=t1)


def test_simulate_refuses_bad_sample_times(paper2):
    with pytest.raises(ValueError, match="ts"):
        tj.simulate(paper2, ts=np.array([0.0, 0.2, 0.1]))
    with pytest.raises(ValueError, match="ts"):
        tj.simulate(paper2, t1=1.0, ts=np.array([0.0, 2.0]))


def test_solver_options_are_checked():
    for bad in (dict(rtol=math.inf), dict(atol=-1.0), dict(max_steps=0), dict(tilt_limit=math.nan), dict(dt0=0.0)):
        with pytest.raises(tj.OptionsError, match=next(iter(bad))):
            tj.SolverOptions(**bad)
    with pytest.raises(tj.OptionsError, match="solver"):
        tj.SolverOptions(solver="dopri8")
    with pytest.raises(tj.OptionsError, match="unknown solver"):
        tj.SolverOptions.from_names("euler")


def test_json_true_is_not_a_number(paper2):
    with pytest.raises(tj.ParameterError, match="K_t"):
        paper2.replace(K_t=True)
    with pytest.raises(tj.ParameterError, match="zeta"):
        paper2.replace(zeta=[[True, 0.01], [0.01, 0.01]])


def test_parameters_set_past_the_constructor_are_caught(paper2):
    bad = eqx.tree_at(lambda p: p.m_b, paper2, -1.0)
    started = time.perf_counter()
    with pytest.raises(tj.ParameterError, match="m_b"):
        tj.simulate(bad, tj.Step(1.0), tj.PaperLaw())
    with pytest.raises(tj.ParameterError, match="m_b"):
        tj.linearize(bad)
    with pytest.raises(tj.ParameterError, match="m_b"):
        tj.natural_frequencies(bad)
    assert time.perf_counter() - started < 5.0  # refused at entry, not at the step limit


def test_invalid_elements_of_a_vmapped_batch_are_marked_not_integrated(paper2):
    good = paper2
    batch = tj.stack_params([good, good, good])
    batch = eqx.tree_at(lambda p: p.m_b, batch, batch.m_b.at[1].set(-1.0))
    model = tj.Model(rig=tj.Clamped())
    run = jax.jit(jax.vmap(lambda p: tj.simulate(p, tj.Step(1.0), None, model=model, t1=0.05, n_samples=3, check=False)))
    out = run(batch)
    valid = np.asarray(out.valid)
    assert valid[0].all() and valid[2].all() and not valid[1].any()
    assert np.all(np.isnan(np.asarray(out.tip_deflection[1])))
    np.testing.assert_allclose(out.tip_deflection[0], out.tip_deflection[2], rtol=0, atol=0)
    # Concrete batches are checked at entry, before any compile.
    with pytest.raises(tj.ParameterError, match="m_b"):
        tj.simulate_batch(batch, tj.Step(1.0), None, model=model, t1=0.05, n_samples=3, chunk_size=3)
