"""Every failure is one clear line, checked before the work, and nothing is lost (docs/errors.md).

The command-line cases run `twfbip` in a subprocess, as a user does: exit status, at
most three lines on standard error, no traceback, and an existing result file
byte-for-byte unchanged. Library cases run in-process.
"""

import math
import os
import signal
import subprocess
import sys
import time

import equinox as eqx
import jax
import numpy as np
import pytest

import twfbip_jax as tj
from sysid.data.logs import write_log

OLD = b'{"an": "old result"}\n'


def twfbip(*argv, cwd=None, timeout=120):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop("TWFBIP_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "twfbip_cli.main", *argv], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, env=env)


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
    proc = twfbip("fit", str(path), "--rig", "clamped", "--free", "gamma")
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
