"""benchmarks/gpu.py runs on the CPU at a small size: its table, its chunk rule and its write.

The script is what runs on an accelerator; here it must produce finite figures, size the
chunk from memory as documented, and replace its section of a file in place.
"""

import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
import gpu  # noqa: E402


def test_chunk_is_the_largest_power_of_two_that_fits():
    assert gpu.chunk_for(draws=10**6, per_run=1e3, memory=10**9, fraction=0.5) == 2**18  # 5e5 runs fit
    assert gpu.chunk_for(draws=100, per_run=1e3, memory=10**9, fraction=0.5) == 128  # at most the draws, rounded up
    assert gpu.chunk_for(draws=10**6, per_run=1e12, memory=10**9, fraction=0.5) == 1  # nothing fits: one at a time


def test_small_run_writes_its_section_once(tmp_path):
    target = tmp_path / "BENCHMARKS.md"
    target.write_text("# Benchmarks\n\nkept text\n")
    argv = ["--draws", "8", "--modes", "1", "--t1", "0.2", "--samples", "21", "--no-fit", "--write", str(target)]
    body = gpu.main(argv)
    rows = [line for line in body.splitlines() if line.startswith("| 8 |")]
    assert len(rows) == 1
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    assert float(cells[3]) > 0 and float(cells[5]) > 0  # steady seconds, trajectories per second
    gpu.write_section(target, body)  # a second write replaces the section instead of adding one
    text = target.read_text()
    assert text.count(gpu.BEGIN) == 1 and text.count(gpu.END) == 1
    assert "kept text" in text
