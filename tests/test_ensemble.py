"""Monte Carlo ensembles sharded over (host) devices equal single runs."""

import jax
import numpy as np
import pytest

import twfbip_jax as tj


def test_sample_params_spread_and_errors(paper2):
    d = tj.sample_params(paper2, 4000, {"zeta": 0.2, "K_t": 0.1}, seed=1)
    assert d.zeta.shape == (4000, 2, 2) and d.L.shape == (4000,)
    np.testing.assert_allclose(np.mean(d.K_t) / float(paper2.K_t), 1.0, atol=0.01)
    np.testing.assert_allclose(np.std(np.log(np.asarray(d.zeta)), axis=0), 0.2, rtol=0.05)
    assert np.all(np.asarray(d.L) == float(paper2.L))
    with pytest.raises(ValueError, match="unknown parameter.*'mass'"):
        tj.sample_params(paper2, 3, {"mass": 0.1})


def test_sharded_ensemble_equals_single_runs(paper2):
    assert len(jax.devices()) == 2, "conftest asks XLA for two host devices"
    draws = tj.sample_params(paper2, 7, {"zeta": 0.3, "gamma": 0.1, "K_t": 0.2}, seed=3)
    kw = dict(t1=1.0, n_samples=11)
    # 7 draws, 2 per device per call: two calls, the last padded.
    ens = tj.simulate_ensemble(draws, tj.Step(1.0), tj.PaperLaw(), chunk_size=2, progress=False, **kw)
    assert ens.q.shape == (7, 11, 9)
    for i in (0, 4, 6):
        one = jax.tree_util.tree_map(lambda x: x[i], draws)
        ref = tj.simulate(one, tj.Step(1.0), tj.PaperLaw(), **kw)
        np.testing.assert_allclose(ens.q[i], ref.q, rtol=1e-9, atol=1e-16)
    assert np.ptp(np.asarray(ens.tip_deflection[:, -1, 0])) > 0
