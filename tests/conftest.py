"""Shared fixtures, the compilation cache of the run and the order files run in.

Float64 is switched on by importing twfbip_jax. The suite runs as `python -m pytest -q
-n 2 --dist loadgroup --no-loadscope-reorder` (README): two worker processes, each taking
whole groups of tests; see `pytest_collection_modifyitems` for what a group is.
"""

import collections
import gc
import json
import os
import pathlib

# A worker keeps every compiled function and its traces alive for the whole run, and each of
# Python's full collections scans that heap: 35-37 of them took 28-31 s of each worker's
# ~520 s in a full run. Collecting the young generation every 20,000 allocations rather than
# 700 (and the older ones after 20 of those) leaves the long-lived heap alone; on four fit
# and simulation files in one process, side by side with cold compilation caches, GC time
# went from 9.9 s to 2.1 s and the run from 208.8 s to 197.8 s of CPU, peak memory the same.
gc.set_threshold(20_000, 20, 20)

os.environ.setdefault("MPLBACKEND", "Agg")
# Two host devices, so that the ensemble tests exercise shard_map; set before JAX starts.
if "--xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
# The suite's time is XLA's compiles, and its runs are short: XLA's backend without LLVM's
# costly optimisations, with the elemental emitters below, compiles a run with about half the
# CPU of the emitters alone, and runs it 1.2-1.3x slower (BENCHMARKS.md, Compile cost of a
# run). Users' runs keep XLA's backend defaults; the numbers differ at most in the last bits.
if "--xla_backend_optimization_level" not in os.environ["XLA_FLAGS"]:
    os.environ["XLA_FLAGS"] += " --xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"

# The CLI's persistent compilation cache stays off in tests (no writes to the home folder,
# and no `EQX_ON_ERROR=nan` or stored programs changing what the tests run).
os.environ.setdefault("TWFBIP_NO_CACHE", "1")

ROOT = pathlib.Path(__file__).resolve().parents[1]

# JAX's persistent compilation cache, one folder for both workers and every `twfbip`
# subprocess they start (JAX reads these variables when it loads, so children inherit
# them): a program compiled by one process is loaded by the others, and by the next run.
# The key is the program's HLO, the JAX version and the flags, so a changed program
# compiles afresh. Executables with host callbacks (equinox's runtime checks, the fits'
# progress) are not cached by JAX; the small ones and the callback-free solves are.
# The folder grows with changed code: delete `.pytest_cache` to empty it.
_CACHE_DIR = ROOT / ".pytest_cache" / "jax-compilation-cache"
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _CACHE_DIR.mkdir(parents=True, exist_ok=True)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(_CACHE_DIR)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.1")

import pytest

import twfbip_jax as tj

# XLA:CPU's elemental emitters where this XLA knows the flag: the same programs compile with
# 35-38 % less CPU (twfbip_jax.integration.xla_flags). The workers inherit the flag.
tj.use_fast_compile(ROOT / ".pytest_cache" / "xla-flags.json")


def _atomic_cache_writes() -> None:
    """JAX writes a cache entry in place (`write_bytes`), so a process reading it while
    another still writes would load a truncated entry (JAX then warns and compiles). The
    tests' processes write each entry beside its name and rename it over, as
    `twfbip_jax.files` does; without this private class (another JAX) they leave it as is."""
    try:
        from jax._src import lru_cache

        suffix, original = lru_cache._CACHE_SUFFIX, lru_cache.LRUCache.put
    except (ImportError, AttributeError):
        return

    def put(self, key: str, value: bytes) -> None:
        if self.eviction_enabled or not key:
            return original(self, key, value)
        path = pathlib.Path(str(self.path)) / f"{key}{suffix}"
        if path.exists():
            return
        partial = path.with_name(f".{path.name}.{os.getpid()}.partial")
        partial.write_bytes(value)
        os.replace(partial, path)

    lru_cache.LRUCache.put = put


_atomic_cache_writes()

# Every compiled XLA executable holds about six memory mappings (its code and data), and
# JAX keeps every executable it compiled. A pytest worker running many files in one
# process reached 61,000 mappings, against Linux's default vm.max_map_count of 65,530:
# the next compile's mmap failed and the worker died in XLA (SIGSEGV or SIGABRT, in
# whichever test was compiling; never in a file run alone). Past MAX_MAPPINGS, the
# compiled functions are dropped between test files (`jax.clear_caches` unmaps them);
# below it they stay shared across files.
MAX_MAPPINGS = 25_000


def _mappings() -> int:
    try:
        with open("/proc/self/maps") as fh:
            return sum(1 for _ in fh)
    except OSError:  # not Linux
        return 0


@pytest.fixture(scope="module", autouse=True)
def _bounded_mappings():
    yield
    if _mappings() > MAX_MAPPINGS:
        import gc

        import jax

        jax.clear_caches()
        gc.collect()


# --- Which tests run together, and in which order --------------------------------------
#
# A group runs whole on one worker (`--dist loadgroup`): every file is its own group, so
# its module fixtures compile once, except that the files using one expensive session
# fixture form one group, so that the fixture runs once in the whole run, not once per
# worker. Groups run longest first (`--no-loadscope-reorder` keeps this order), so that
# the last group to start is a short one and both workers finish together. Each file's
# time is taken from the last full run (pytest's cache, `twfbip/file_seconds`); a file
# without one takes its `WITHOUT_A_RECORD` figure, else `NEW_FILE_SECONDS`, and runs early.
SHARED_SESSION_FIXTURES = ("quick_reproduce",)
COSTS_KEY = "twfbip/file_seconds"
NEW_FILE_SECONDS = 120.0
# Every file's seconds in a full run from a clean clone on the 2-core machine (copied from
# that run's `.pytest_cache/v/twfbip/file_seconds`), for a checkout with no record yet: a
# fresh clone starts its longest files first, and only a file added since runs early.
WITHOUT_A_RECORD = json.loads((ROOT / "tests" / "file_seconds.json").read_text())


def _file(nodeid: str) -> str:
    return nodeid.split("::")[0]


def _recorded(config) -> dict:
    cache = getattr(config, "cache", None)
    return dict(cache.get(COSTS_KEY, {})) if cache is not None else {}


def _saved_costs(config) -> dict:
    return {**WITHOUT_A_RECORD, **_recorded(config)}


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node):
    """The controller hands its one reading of the costs to each worker, so that both
    order the collection identically (xdist refuses differing collections)."""
    node.workerinput["twfbip_file_seconds"] = _saved_costs(node.config)


def pytest_collection_modifyitems(config, items):
    workerinput = getattr(config, "workerinput", None)
    costs = workerinput.get("twfbip_file_seconds", {}) if workerinput else _saved_costs(config)
    group = {}
    for item in items:
        name = _file(item.nodeid)
        group.setdefault(name, name)
        shared = [f for f in SHARED_SESSION_FIXTURES if f in item.fixturenames]
        if shared:
            group[name] = shared[0]
    seconds = collections.defaultdict(float)
    for name, g in group.items():
        seconds[g] += float(costs.get(name, NEW_FILE_SECONDS))
    first = {}
    for index, item in enumerate(items):
        first.setdefault(_file(item.nodeid), index)
    position = {id(item): index for index, item in enumerate(items)}

    def key(item):
        name = _file(item.nodeid)
        return (-seconds[group[name]], group[name], first[name], position[id(item)])

    items.sort(key=key)
    for item in items:
        item.add_marker(pytest.mark.xdist_group(group[_file(item.nodeid)]))


_measured = collections.defaultdict(float)


def pytest_runtest_logreport(report):
    # Under xdist the controller sees every worker's reports (and only it saves them).
    _measured[_file(report.nodeid)] += report.duration


def pytest_sessionfinish(session, exitstatus):
    config = session.config
    cache = getattr(config, "cache", None)
    full_run = (config.args_source == pytest.Config.ArgsSource.TESTPATHS and not config.option.keyword
                and not config.option.markexpr)
    if cache is None or hasattr(config, "workerinput") or not full_run or not _measured:
        return
    costs = _recorded(config)
    costs.update({name: round(seconds, 1) for name, seconds in _measured.items()})
    cache.set(COSTS_KEY, costs)


def xla_flags(devices: int) -> str:
    """The run's `XLA_FLAGS` (its compile settings above) with `devices` host devices: for
    the processes a test starts that set their own device count."""
    kept = [f for f in os.environ["XLA_FLAGS"].split() if not f.startswith("--xla_force_host_platform_device_count")]
    return " ".join([*kept, f"--xla_force_host_platform_device_count={devices}"])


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
