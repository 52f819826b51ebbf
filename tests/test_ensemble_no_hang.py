"""`simulate_ensemble` at chunk 64 on two forced host devices finishes (no LAPACK deadlock).

Batched LAPACK custom calls in the vector field deadlock there at chunk sizes >= 8 (a
model that factored `M` with LAPACK was killed at the timeout), so the vector field makes
no LAPACK call: block elimination on the robot, the pure-XLA Cholesky of `small_linalg`
on the other rigs; the script also checks that no sharded program of either has a LAPACK
call. Run in a fresh interpreter (the device count is fixed when JAX starts) with a
timeout, so that a hang fails the test instead of stalling the suite.
"""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

SCRIPT = textwrap.dedent(
    """
    import jax, numpy as np
    import twfbip_jax as tj
    from twfbip_jax.ensembles import ensemble
    assert len(jax.devices()) == 2, jax.devices()
    p, inputs = tj.Params.paper(1), (tj.Step(1.0), tj.PaperLaw())
    draws = tj.sample_params(p, 6, {"zeta": 0.2, "K_t": 0.2}, seed=0)
    options = tj.SolverOptions(rtol=1e-6, atol=1e-9)
    s = tj.simulate_ensemble(draws, *inputs, chunk_size=64, progress=False, options=options, t1=0.05, n_samples=201)
    assert s.q.shape == (6, 201, 7) and np.all(np.isfinite(np.asarray(s.q)))
    def hlo(k, model):
        mesh, runner = ensemble._sharded_runner(tuple(jax.local_devices()[:k]), model, options, 0.05, 201,
                                                ensemble._keep_simulation)
        put = lambda x, spec: jax.device_put(x, jax.sharding.NamedSharding(mesh, spec))
        chunk = put(jax.tree_util.tree_map(lambda x: x[np.arange(64 * k) % 6], draws), jax.P("draws"))
        y0 = tj.full_state(tj.Robot(), 1, {})
        return runner.lower(chunk, *put((*inputs, y0), jax.P())).as_text()
    # Neither the block elimination (robot) nor the factor of M (other rigs) calls LAPACK.
    assert "lapack" not in hlo(2, tj.Model()) and "lapack" not in hlo(2, tj.Model(rig=tj.Planar()))
    print("ok")
    """
)


def test_ensemble_chunk_64_two_host_devices_does_not_hang():
    root = Path(__file__).resolve().parents[1]
    from conftest import xla_flags

    env = dict(os.environ, XLA_FLAGS=xla_flags(2), JAX_PLATFORMS="cpu")
    env["PYTHONPATH"] = str(root) + os.pathsep + env.get("PYTHONPATH", "")
    # Compile takes ~30 s on a loaded 2-core machine; a hang is forever.
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().endswith("ok")
