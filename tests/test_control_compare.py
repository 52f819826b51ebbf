"""experiments/control_compare.py: the per-run summary (one set of formulas for a run and an
ensemble), the table, the parameter spread, the worst draw, the four-input form of a motor law.

No solves: hand-made runs with known answers. The comparison itself runs inside the session's
`reproduce --quick` (tests/test_reproduce.py).
"""

import math
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import twfbip_jax as tj
from experiments import control_compare as cc


def _run(fell_after=None, K=11):
    """Tilts `0.1 exp(-5 t)` on both bases over 1 s, 2 V and 0.5 A on each motor, 1 mm tips."""
    t = np.linspace(0.0, 1.0, K)
    q = np.zeros((K, 7))
    q[:, 3] = q[:, 4] = 0.1 * np.exp(-5 * t)
    valid = np.ones(K, bool) if fell_after is None else np.arange(K) <= fell_after
    nan = lambda a: np.where(valid.reshape((-1,) + (1,) * (a.ndim - 1)), a, np.nan)
    return types.SimpleNamespace(
        t=jnp.asarray(t), q=jnp.asarray(nan(q)), valid=jnp.asarray(valid), fell=jnp.asarray(fell_after is not None),
        motor_voltage=jnp.asarray(nan(np.full((K, 2), 2.0))), motor_current=jnp.asarray(nan(np.full((K, 2), 0.5))),
        piezo_voltage=jnp.asarray(nan(np.zeros((K, 2)))), tip_deflection=jnp.asarray(nan(np.full((K, 2), 1e-3))))


def test_run_summary_of_a_known_run():
    r = cc.run_summary(_run(), None)
    assert list(r) == list(cc.COLUMNS)
    # 0.1 exp(-5 t) > 5 % of 0.1 until t = ln(20) / 5 = 0.599 s: the sample after the last one outside is 0.6 s.
    assert r["settling_s"] == pytest.approx(0.6)
    assert r["peak_tilt_rad"] == pytest.approx(0.1) and r["peak_motor_V"] == 2.0 and r["peak_piezo_V"] == 0.0
    assert r["tip_rms_m"] == pytest.approx(1e-3) and r["motor_energy_J"] == pytest.approx(2.0)  # 2 W for 1 s
    assert r["fell"] == 0.0


def test_a_fallen_run_has_no_settling_and_counts_only_its_valid_samples():
    r = cc.run_summary(_run(fell_after=5), None)
    assert math.isnan(r["settling_s"]) and r["fell"] == 1.0
    assert r["motor_energy_J"] == pytest.approx(1.0)  # 2 W over the 0.5 s before the fall
    assert math.isfinite(r["tip_rms_m"]) and r["peak_tilt_rad"] == pytest.approx(0.1)


def test_run_metrics_vmaps_as_the_ensemble_runs_it():
    runs = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), vars(_run()), vars(_run(fell_after=5)))
    m = jax.vmap(lambda fields: cc.run_metrics(types.SimpleNamespace(**fields), None))(runs)
    assert m["fell"].tolist() == [0.0, 1.0] and m["motor_energy_J"] == pytest.approx([2.0, 1.0])


def test_markdown_table():
    rows = {"a": cc.run_summary(_run(), None), "b": cc.run_summary(_run(fell_after=5), None)}
    lines = cc.markdown_table(rows, {"a": 1.0, "b": 0.25}).splitlines()
    assert lines[0].startswith("| controller | settling_s [s] | peak_tilt_rad [rad]") and lines[0].endswith("stays_up [-] |")
    assert len(lines) == 4 and lines[1] == "|" + "---|" * (len(cc.COLUMNS) + 2)
    assert lines[2].startswith("| a | 0.6 | 0.1 | 2 | 0 | 0.001 | 2 | 0 | 1 |")
    assert lines[3].startswith("| b | nan |") and lines[3].endswith("| 1 | 0.25 |")
    assert "stays_up" not in cc.markdown_table(rows)


def test_relative_spread_and_the_worst_draw():
    p = tj.Params.paper(2)
    varies = cc.relative_varies(p, {"K_t": 0.2, "zeta": 0.3})
    assert [v.label for v in varies] == ["K_t", "zeta[0,0]", "zeta[0,1]", "zeta[1,0]", "zeta[1,1]"]
    assert varies[0].distribution.lo == pytest.approx(0.016) and varies[0].distribution.hi == pytest.approx(0.024)
    z = np.asarray(p.zeta)
    assert varies[2].distribution.lo == pytest.approx(0.7 * z[0, 1]) and varies[2].distribution.hi == pytest.approx(1.3 * z[0, 1])
    # Equal peaks (a law that never leans past the start): the one that settles last.
    assert cc.worst_draw([0.1, 0.1, 0.1], [3.0, 3.5, 3.2]) == 1
    assert cc.worst_draw([0.1, 0.12, 0.1], [3.0, 2.0, 3.9]) == 1


def test_four_inputs_is_the_same_law():
    gain = np.arange(28.0).reshape(2, 14) / 10
    law = tj.LinearFeedback(gain, limits=12.0)
    four = cc.four_inputs(law)
    assert four.inputs == ("V1", "V2", "Va1", "Va2") and four.gain.shape == (4, 14)
    rng = np.random.default_rng(0)
    for _ in range(3):
        q, qd = jnp.asarray(rng.normal(size=7) * 0.1), jnp.asarray(rng.normal(size=7))
        piezo, motor = four.voltages(0.0, q, qd, None)
        assert np.all(np.asarray(piezo) == 0) and np.allclose(motor, law.voltages(0.0, q, qd, None)[1], rtol=1e-14, atol=1e-15)
    assert cc.four_inputs(four) is four and isinstance(cc.four_inputs(tj.PaperLaw()), tj.PaperLaw)
