"""The sidecar `LOG.json`: what it gives a fit, and one clear line for each kind of bad content.

No simulation runs here: `twfbip fit` reads the sidecars before it builds the problem,
so a bad one ends the command (exit 2, one line naming the file and the key) before
anything compiles.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from sysid.data.logs import write_log
from sysid.data.sidecar import Sidecar, SidecarError, load_sidecar, sidecar_path
from twfbip_cli.main import main as twfbip


@pytest.fixture
def log(tmp_path):
    t = np.arange(11) / 100.0
    path = tmp_path / "run.csv"
    write_log(path, t, {"w1_tip": np.sin(t), "w2_tip": np.cos(t)}, piezo=np.ones((t.size, 2)))
    return path


def _side(log, content):
    path = log.with_suffix(".json")
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    return str(path)


def test_no_sidecar_is_none(log):
    assert sidecar_path(log) == str(log.with_suffix(".json"))
    assert load_sidecar(log) is None


def test_sidecar_content_is_read(log):
    _side(log, {"rig": "clamped", "params": {"L": 0.27},
                "channels": {"V1": {"unit": "V", "intersample": "zoh"}, "w1_tip": {"unit": "m", "noise": 2e-8}}})
    side = load_sidecar(log)
    assert isinstance(side, Sidecar)
    assert side.rig == "clamped" and side.params == {"L": 0.27}
    assert side.intersample == {"V1": "zoh"} and side.noise == {"w1_tip": 2e-8}
    assert side.units == {"V1": "V", "w1_tip": "m"}


BAD = [
    ("not json", "{rig: clamped", ["not valid JSON", "line 1"]),
    ("not an object", "[1, 2]", ["expected a JSON object", "rig, params, channels"]),
    ("unknown key", {"rigg": "clamped"}, ["key 'rigg': unknown", "rig, params, channels"]),
    ("unknown rig", {"rig": "table"}, ["key 'rig'", "'table'", "clamped"]),
    ("params not an object", {"params": [1]}, ["key 'params'", "expected an object"]),
    ("unknown parameter", {"params": {"Lx": 1.0}}, ["key 'params'", "Lx"]),
    ("bad parameter value", {"params": {"L": -1.0}}, ["key 'params'", "L"]),
    ("channels not an object", {"channels": ["V1"]}, ["key 'channels'", "expected an object"]),
    ("unknown channel", {"channels": {"V3": {}}}, ["key 'channels.V3'", "unknown channel", "V1"]),
    ("channel not an object", {"channels": {"V1": "zoh"}}, ["key 'channels.V1'", "expected an object"]),
    ("unknown channel key", {"channels": {"V1": {"hold": "zoh"}}}, ["key 'channels.V1.hold'", "unknown"]),
    ("wrong unit", {"channels": {"w1_tip": {"unit": "mm"}}}, ["channels.w1_tip.unit", "'mm'", "'m'", "convert"]),
    ("intersample on an output", {"channels": {"w1_tip": {"intersample": "zoh"}}}, ["w1_tip is an output"]),
    ("unknown intersample", {"channels": {"V1": {"intersample": "cubic"}}}, ["channels.V1.intersample", "'cubic'", "zoh"]),
    ("noise on an input", {"channels": {"V1": {"noise": 0.1}}}, ["channels.V1.noise", "V1 is an input"]),
    ("zero noise", {"channels": {"w1_tip": {"noise": 0}}}, ["channels.w1_tip.noise", "> 0", "got 0"]),
    ("noise as text", {"channels": {"w1_tip": {"noise": "1e-8"}}}, ["channels.w1_tip.noise", "'1e-8'"]),
    ("noise true", {"channels": {"w1_tip": {"noise": True}}}, ["channels.w1_tip.noise", "True"]),
]


@pytest.mark.parametrize("case, content, words", BAD, ids=[b[0] for b in BAD])
def test_bad_sidecar_gives_one_line_naming_file_and_key(log, capsys, case, content, words):
    side = _side(log, content)
    before = sorted(p.name for p in log.parent.iterdir())
    rc = twfbip(["fit", str(log), "--rig", "clamped", "--free", "zeta", "--out", str(log.parent / "out.json"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("twfbip fit: ") and side in lines[0], err
    for word in words:
        assert word in lines[0], (word, lines[0])
    assert sorted(p.name for p in log.parent.iterdir()) == before  # nothing written


def test_unreadable_sidecar_is_a_sidecar_error(log):
    log.with_suffix(".json").write_bytes(b"\xff\xfe\x00 not utf-8")
    with pytest.raises(SidecarError, match="cannot read"):
        load_sidecar(log)


def test_a_design_summary_beside_its_csv_is_no_sidecar(log):
    """`twfbip design` writes `design.json` beside `design.csv`: a summary of the input, not of a test."""
    _side(log, {"written_by": "twfbip design", "criterion": "D", "stderr": {"design": {}, "baseline": {}}})
    assert load_sidecar(log) is None
    _side(log, {"written_by": "someone else", "criterion": "D"})
    with pytest.raises(SidecarError, match="key 'written_by': unknown"):
        load_sidecar(log)
