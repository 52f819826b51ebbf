"""A second identical `twfbip fit` traces and compiles nothing: its programs come from the caches.

Counted, not timed: JAX reports every persistent-cache miss and every function it traces
(`JAX_EXPLAIN_CACHE_MISSES`), and every program it will not store (one with a host
callback). The first run stores the Levenberg-Marquardt loop as a traced program
(`program_cache`, it holds no callback) and every compiled program; the second traces
neither the loop nor the residuals, compiles nothing, and gives the same estimates to the
last bit.
"""

import json
import os
import re
import subprocess
import sys

import numpy as np

import twfbip_jax as tj
from tests.daq import daq_log

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _fit(log, out, cache):
    env = dict(os.environ, TWFBIP_CACHE_DIR=str(cache), JAX_EXPLAIN_CACHE_MISSES="1", PYTHONPATH=ROOT)
    env.pop("TWFBIP_NO_CACHE", None)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)  # the suite's own folder: this test needs an empty one
    proc = subprocess.run(
        [sys.executable, "-m", "twfbip_cli.main", "fit", str(log), "--rig", "clamped", "--free", "zeta",
         "--out", str(out), "--quiet"],
        capture_output=True, text=True, env=env, cwd=ROOT, timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stderr


def test_second_identical_fit_hits_the_caches(tmp_path):
    t = np.arange(301) / 1000.0
    truth = tj.Params.paper(2)
    truth = truth.replace(zeta=np.asarray(truth.zeta) * 1.2)
    daq_log(tmp_path / "log.csv", t, truth, tj.LinearChirp(60.0, 5.0, 80.0, 0.3), model=tj.Model(rig=tj.Clamped()),
            outputs=("w1_tip", "w2_tip"), noise=0.01, seed=3)
    cache = tmp_path / "cache"
    first = _fit(tmp_path / "log.csv", tmp_path / "one.json", cache)
    # The fit's loop is stored, traced and compiled: no host callback keeps it out.
    assert not re.search(r"Not writing persistent cache entry for '[^']*' because it uses host", first)
    assert len(list((cache / "programs").glob("lm-advance-*.jaxexport"))) == 1
    assert re.search(r"CACHE MISS for 'jit_call", first)  # compiled, the first time
    second = _fit(tmp_path / "log.csv", tmp_path / "two.json", cache)
    missed = set(re.findall(r"PERSISTENT COMPILATION CACHE MISS for '([^']+)'", second))
    assert not missed, missed
    # Where JAX traced a function: the loop, the exact solve and its factor of the modal mass
    # the first time; none of them the second.
    traced = lambda log: set(re.findall(r"TRACING CACHE MISS at \S*/(\w+/\w+)\.py", log))
    inner = {"solvers/loop", "integration/exact", "eom/small_linalg"}
    assert inner <= traced(first), traced(first)
    assert not inner & traced(second), traced(second)
    one, two = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("one", "two"))
    assert one["estimates"] == two["estimates"] and one["stderr"] == two["stderr"]
    assert one["steps"][0]["kind"] == "exact"
