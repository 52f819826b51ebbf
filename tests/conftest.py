"""Shared fixtures. Float64 is switched on by importing twfbip_jax."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
# Two host devices, so that the ensemble tests exercise shard_map; set before JAX starts.
if "--xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
# Two pytest workers share two cores. Worker processes crashed (SIGSEGV, SIGABRT) inside
# XLA compiles late in a full run, never in a file run alone; the cause is not known
# and races are the suspects, so XLA's parallel code generation and OpenBLAS's own
# thread pool (under XLA's threads) are both off here (docs/errors.md); neither buys
# time on two busy cores.
if "--xla_cpu_parallel_codegen_split_count" not in os.environ["XLA_FLAGS"]:
    os.environ["XLA_FLAGS"] += " --xla_cpu_parallel_codegen_split_count=1"
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# The CLI's persistent compilation cache stays off in tests (no writes to the home folder).
os.environ.setdefault("TWFBIP_NO_CACHE", "1")

import pytest

import twfbip_jax as tj

# Tight tolerances shared by the reference runs (one compiled solve for all of them).
TIGHT = tj.SolverOptions(rtol=1e-10, atol=1e-12)


@pytest.fixture(scope="session")
def paper2():
    return tj.Params.paper(2)


@pytest.fixture(scope="session")
def paper1():
    """One mode per beam: the control tests' size (their compiles are the cost)."""
    return tj.Params.paper(1)


@pytest.fixture(scope="session")
def straight_run(paper2):
    """The straight scenario, 2 s, tight tolerances (shared: one compile)."""
    return tj.simulate(paper2, tj.Step(1.0), tj.PaperLaw(), t1=2.0, n_samples=101, options=TIGHT)


@pytest.fixture(scope="session")
def turn_run(paper2):
    """The turn scenario with the same static structure as `straight_run`."""
    return tj.simulate(paper2, tj.Step([1.0, 0.9]), tj.PaperLaw(), t1=2.0, n_samples=101, options=TIGHT)


@pytest.fixture(scope="session")
def quick_reproduce(tmp_path_factory):
    """One `twfbip reproduce --quick` for every test that reads its files (its compiles are the cost).

    While it runs, each figure is checked as it is saved: `label_problems` (axes
    without a labelled unit) and the warnings its drawing raised (layout warnings
    among them), recorded per file name for `tests/test_figures.py`.
    """
    import json
    import warnings

    from experiments import output, plotting
    from twfbip_cli.main import main as twfbip

    out = tmp_path_factory.mktemp("reproduce")
    figures = {}
    save = output.save_figure

    def checked_save(fig, path, *args, **kwargs):
        problems = plotting.label_problems(fig)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result = save(fig, path, *args, **kwargs)
        figures[os.path.basename(path)] = {"labels": problems, "warnings": [str(w.message) for w in caught]}
        return result

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(output, "save_figure", checked_save)
        assert twfbip(["reproduce", "--quick", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    report = (out / "report.md").read_text()
    return {"out": out, "summary": summary, "report": report, "figures": figures}
