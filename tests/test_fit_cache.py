"""A second identical `twfbip fit` compiles nothing: the fit's programs come from the caches.

Counted, not timed: JAX reports every persistent-cache miss (`JAX_EXPLAIN_CACHE_MISSES`)
and every program it will not store (one with a host callback). The first run stores the
Levenberg-Marquardt loop (it holds no callback); the second finds every program that
took long enough to compile to be stored, and gives the same estimates to the last bit.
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
    # The fit's loop is stored: no host callback keeps it out of the cache.
    assert not re.search(r"Not writing persistent cache entry for '[^']*_advance[^']*' because it uses host", first)
    assert re.search(r"CACHE MISS for '[^']*_advance", first)  # compiled, the first time
    second = _fit(tmp_path / "log.csv", tmp_path / "two.json", cache)
    quick = set(re.findall(r"Not writing persistent cache entry for '([^']+)' because it took <", first))
    missed = set(re.findall(r"CACHE MISS for '([^']+)'", second))
    # A miss the second time is only a program too quick to compile to have been stored.
    assert missed <= quick, missed - quick
    one, two = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("one", "two"))
    assert one["estimates"] == two["estimates"] and one["stderr"] == two["stderr"]
    assert one["steps"][0]["kind"] == "exact"
