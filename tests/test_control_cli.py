"""`twfbip control lqr` writes a gains file `simulate --policy` reads; bad input exits 2."""

import json

import numpy as np
import pytest

from twfbip_cli.main import main
from twfbip_jax.control.gains import load_policy, policy_from_json, policy_to_json
from twfbip_jax.inputs.policies import INPUTS, LinearFeedback


def test_control_lqr_writes_gains(tmp_path, capsys):
    out = tmp_path / "gains.json"
    assert main(["control", "lqr", "--modes", "1", "--with-piezo", "--limit", "V1=50", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["format"] == "twfbip-gains/1" and data["inputs"] == list(INPUTS) and data["limits_v"]["V1"] == 50.0
    policy = load_policy(out, 1)
    assert policy.gain.shape == (4, 14) and policy.inputs == INPUTS
    assert "slowest closed-loop decay" in capsys.readouterr().out


def test_gains_round_trip_and_digital_file():
    policy = LinearFeedback(np.arange(28.0).reshape(2, 14), limits=[12.0, np.inf])
    back = policy_from_json(json.loads(json.dumps(policy_to_json(policy, 1))), 1)
    np.testing.assert_array_equal(back.gain, policy.gain)
    assert back.limits[0] == 12.0 and np.isinf(back.limits[1])
    digital = {k: v for k, v in policy_to_json(policy, 1).items() if k not in ("limits_v", "inputs", "kind")}
    digital.update(rate_hz=200.0, saturation_v=10.0)
    assert np.all(np.asarray(policy_from_json(digital, 1).limits) == 10.0)


@pytest.mark.parametrize("argv, words", [
    (["simulate", "--scenario", "straight", "--speed", "1"], "--speed applies to --scenario drive"),
    (["control", "lqr", "--out", "g.json", "--limit", "Vz=3"], "--limit"),
    (["simulate", "--scenario", "rest", "--with-piezo"], "--with-piezo applies to --scenario drive"),
    (["control", "tune", "--modes", "1", "--start", "naive", "--with-piezo", "--out", "g.json"], "--start naive"),
    (["control", "tune", "--modes", "1", "--start", "pid", "--out", "g.json"], "--start"),
])
def test_bad_control_arguments_exit_2(argv, words, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1


def test_policy_for_other_modes_exits_2(tmp_path, capsys):
    path = tmp_path / "g.json"
    path.write_text(json.dumps(policy_to_json(LinearFeedback(np.zeros((2, 14))), 1)))
    assert main(["simulate", "--scenario", "rest", "--modes", "2", "--policy", str(path)]) == 2
    assert "does not match 2 mode(s)" in capsys.readouterr().err
