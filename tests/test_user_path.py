"""The commands chain as a user runs them: simulate -> fit -> compare -> montecarlo --from-fit.

One CSV that `twfbip simulate` wrote on the clamped rig (one mode, a short chirp on the
patches), fitted by `twfbip fit`, checked by `twfbip compare` on the same log and carried
into `twfbip montecarlo --from-fit`, each a separate `twfbip` process as on a shell.
Sizes are tiny; the compiles are the cost.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import xla_flags

# One device, and the suite's compile settings (tests/conftest.py).
ENV = dict(os.environ, TWFBIP_NO_CACHE="1", XLA_FLAGS=xla_flags(1))
TRUE_ZETA, TRUE_GAMMA = 0.02, 8e-5


def twfbip(*argv: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "twfbip_cli.main", *argv], cwd=cwd, env=ENV, capture_output=True,
                          text=True, timeout=1200)


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    """The files of the chain and each command's completed process."""
    d = tmp_path_factory.mktemp("chain")
    runs = {}
    runs["simulate"] = twfbip("simulate", "--scenario", "sweep", "--rig", "clamped", "--modes", "1", "--t1", "0.4",
                              "--samples", "201", "--set", f"zeta=[[{TRUE_ZETA}],[{TRUE_ZETA}]]",
                              "--set", f"gamma=[{TRUE_GAMMA},{TRUE_GAMMA}]", "--out", "log.csv", cwd=d)
    runs["replay"] = twfbip("simulate", "--input", "log.csv", "--rig", "clamped", "--modes", "1",
                            "--set", f"zeta=[[{TRUE_ZETA}],[{TRUE_ZETA}]]", "--set", f"gamma=[{TRUE_GAMMA},{TRUE_GAMMA}]",
                            "--out", "replay.csv", cwd=d)
    # Without --outputs: the simulate CSV carries columns the clamped rig holds at zero.
    runs["refused"] = twfbip("fit", "log.csv", "--rig", "clamped", "--modes", "1", "--free", "zeta", "--quiet", cwd=d)
    runs["fit"] = twfbip("fit", "log.csv", "--rig", "clamped", "--modes", "1", "--free", "zeta,gamma",
                         "--outputs", "w1_tip,w2_tip", "--init", "zeta=0.03", "--quiet", "--out", "fit.json", cwd=d)
    runs["compare"] = twfbip("compare", "fit.json", "log.csv", "--outputs", "w1_tip,w2_tip", "--quiet",
                             "--out", "compare.json", cwd=d)
    runs["montecarlo"] = twfbip("montecarlo", "--scenario", "sweep", "--rig", "clamped", "--modes", "1", "--t1", "0.1",
                                "--samples", "11", "--from-fit", "fit.json", "--draws", "4", "--chunk", "2", "--quiet",
                                "--out", "mc", cwd=d)
    return d, runs


def test_simulate_writes_a_log_and_says_so(chain):
    d, runs = chain
    r = runs["simulate"]
    assert r.returncode == 0, r.stderr
    assert r.stdout == "" and "wrote log.csv" in r.stderr and "201 rows" in r.stderr
    rows = list(csv.DictReader((d / "log.csv").read_text().splitlines()))
    assert len(rows) == 201 and float(rows[-1]["t"]) == 0.4


def test_simulate_plays_its_own_csv_as_input(chain):
    d, runs = chain
    r = runs["replay"]
    assert r.returncode == 0, r.stderr
    log, replay = ([row for row in csv.DictReader((d / name).read_text().splitlines())] for name in ("log.csv", "replay.csv"))
    assert [row["t"] for row in replay] == [row["t"] for row in log]
    w_log, w_replay = (np.array([float(row["w1_tip"]) for row in rows]) for rows in (log, replay))
    # The same chirp, now read between its 500 Hz samples (`auto`: the spline) instead of
    # evaluated exactly.
    assert np.max(np.abs(w_replay - w_log)) < 1e-4 * np.max(np.abs(w_log))  # measured 4.1e-6 (pchip: 5.2e-5)


def test_fit_refuses_the_locked_columns_and_names_the_option(chain):
    r = chain[1]["refused"]
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert "always zero on the 'clamped' rig" in lines[0] and "--outputs" in lines[0]


def test_fit_recovers_the_log_from_away_from_the_truth(chain):
    d, runs = chain
    r = runs["fit"]
    assert r.returncode == 0, r.stderr
    result = json.loads((d / "fit.json").read_text())
    zeta, gamma = np.asarray(result["estimates"]["zeta"]), np.asarray(result["estimates"]["gamma"])
    np.testing.assert_allclose(zeta, TRUE_ZETA, rtol=5e-4)
    np.testing.assert_allclose(gamma, TRUE_GAMMA, rtol=2e-4)
    assert "wrote fit.json" in r.stderr
    # Long diagnostics are one short line; the detail is in the JSON (the residual analysis
    # of a noise-free log fails: its residuals are the solver's error).
    assert all(len(line) < 400 for line in (r.stdout + r.stderr).splitlines()), (r.stdout + r.stderr)
    assert result["residual_analysis"]["outputs"]


def test_compare_takes_the_same_log_and_outputs(chain):
    d, runs = chain
    r = runs["compare"]
    assert r.returncode == 0, r.stderr
    report = json.loads((d / "compare.json").read_text())
    assert report["fit_percent"]["w1_tip"] > 99.9 and set(report["fit_percent"]) == {"w1_tip", "w2_tip"}
    assert "wrote compare.json" in r.stderr


def test_montecarlo_draws_from_the_fit(chain):
    d, runs = chain
    r = runs["montecarlo"]
    assert r.returncode == 0, r.stderr
    summary = json.loads((d / "mc" / "summary.json").read_text())
    assert summary["n_draws"] == 4 and summary["from_fit"] == "fit.json"
    # The clamped rig neither travels, tilts nor falls: no such metric, printed or written.
    assert set(summary["metrics"]) == {"first_beam_hz", "tip_rms_m"}
    assert "final_X_m" not in r.stdout and "fell" not in r.stdout and "wrote mc/summary.json" in r.stdout
    assert summary["sensitivity"]["tip_rms_m"]["rank_correlation"]
