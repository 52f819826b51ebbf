"""`experiments.control_tuning`'s table and files, from hand-made tuning results (no simulation)."""

import json

import numpy as np

from experiments.control_tuning import markdown, start_policy, table_rows, write
from twfbip_jax.inputs.policies import LinearFeedback
from twfbip_jax.control.tuning import TuneResult, naive_gain


def _result(costs, held):
    best = int(np.argmin(costs))
    return TuneResult(LinearFeedback(naive_gain(1), limits=[12.0, 12.0], smooth=True), costs, (held[0], held[best]),
                      best, held, [5.0 + k for k in range(len(costs))])


def test_table_and_files(tmp_path, paper1):
    results = {"lqr": _result([3.0, 1.0, 2.0], [4.0, 1.5, 1.7]), "naive": _result([5.0, 2.0], [9.0, 3.0])}
    rows = write(str(tmp_path), results, {"n_modes": 1})
    assert rows["lqr"] == {"train_start": 3.0, "train_tuned": 1.0, "held_out_start": 4.0, "held_out_tuned": 1.5,
                           "steps": 3, "best_iteration": 1, "wall_s": 7.0, "first_iteration_s": 5.0}
    assert table_rows(results) == rows and markdown(rows).count("\n") == 3
    data = json.loads((tmp_path / "tuning.json").read_text())
    assert data["curves"]["naive"]["held_out"] == [9.0, 3.0]
    for name in ("cost_curves.png", "tuning.md", "gains_lqr.json", "gains_naive.json"):
        assert (tmp_path / name).stat().st_size > 0
    assert start_policy(paper1, "naive").gain.shape == (2, 14)
