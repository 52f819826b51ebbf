"""`simulate_ensemble` at chunk 64 on two forced host devices finishes (no LAPACK deadlock).

Batched LAPACK custom calls in the vector field used to deadlock there at chunk sizes
>= 8. Run in a fresh interpreter (the device count is fixed when JAX starts) with a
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
    assert len(jax.devices()) == 2, jax.devices()
    p = tj.Params.paper(1)
    draws = tj.sample_params(p, 6, {"zeta": 0.2, "K_t": 0.2}, seed=0)
    s = tj.simulate_ensemble(draws, tj.Step(1.0), tj.PaperLaw(), chunk_size=64, progress=False,
                             t1=0.05, n_samples=201, rtol=1e-6, atol=1e-9)
    assert s.q.shape == (6, 201, 7) and np.all(np.isfinite(np.asarray(s.q)))
    print("ok")
    """
)


def test_ensemble_chunk_64_two_host_devices_does_not_hang():
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    env["PYTHONPATH"] = str(root) + os.pathsep + env.get("PYTHONPATH", "")
    # Compile takes ~30 s on a loaded 2-core machine; a hang is forever.
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().endswith("ok")
