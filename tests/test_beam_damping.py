"""The per-mode damping table of `experiments.beam_damping` (eigenvalues of the closed loops)."""

import numpy as np

import twfbip_jax as tj
from experiments.beam_damping import beam_modes, damping_table, markdown, patch_effort
from twfbip_jax.control.lqr import BEAM_DAMPING_WEIGHTS, linear_model
from twfbip_jax.inputs.policies import INPUTS


def test_beam_modes_picks_the_oscillatory_pairs_above_the_cut():
    w1, w2 = 2 * np.pi * 7.0, 2 * np.pi * 43.0
    eig = np.array([-0.5 + 1j * w2, -0.5 - 1j * w2, -3.2, 3.2, -0.1 + 1j, -0.1 - 1j, -0.4 + 1j * w1, -0.4 - 1j * w1])
    modes = beam_modes(eig)
    assert len(modes) == 2
    np.testing.assert_allclose(modes, [(7.0, 0.4), (43.0, 0.5)])


def test_patch_loop_speeds_the_first_beam_mode_on_the_linearisation():
    rows = damping_table(tj.Params.paper(1))
    assert [r["mode"] for r in rows] == [1, 2]  # one bending mode per beam, two beams
    for r in rows:
        assert 5.0 < r["freq_off_hz"] < 12.0 and abs(r["freq_on_hz"] / r["freq_off_hz"] - 1) < 0.05
        assert r["rate_off"] > 0 and r["ratio"] >= 3.0, r
    assert markdown(rows).count("\n") == 3


def test_beam_damping_weights_reach_the_second_modes_within_the_patch_limit():
    p = tj.Params.paper(2)
    linear = linear_model(p, INPUTS)
    rows = damping_table(p, BEAM_DAMPING_WEIGHTS, linear)
    assert [r["mode"] for r in rows] == [1, 2, 3, 4]
    assert all(r["freq_off_hz"] > 30 for r in rows[2:])  # modes 3-4: the second bending order
    assert all(r["ratio"] >= 3.0 for r in rows), rows  # the second modes too, not only the first
    # A 1 mm tip deflection in either bending order stays inside the 100 V patch limit.
    assert max(patch_effort(p, BEAM_DAMPING_WEIGHTS, linear)) < 100.0
