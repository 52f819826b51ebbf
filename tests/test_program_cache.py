"""The stored-program cache (`program_cache.py`): same results as a traced run, one file per
static structure, nothing stored under tracing, and a damaged file replaced."""

import importlib

import equinox as eqx
import jax
import numpy as np

import twfbip_jax as tj
from twfbip_jax.integration import program_cache

simulate_module = importlib.import_module("twfbip_jax.integration.simulate")
RUN = dict(t1=0.05, n_samples=6)


def _run(model=tj.Model()):
    sim = tj.simulate(tj.Params.paper(1), tj.Step(1.0), tj.PaperLaw(), model=model, **RUN)
    return np.asarray(sim.q), np.asarray(sim.motor_current)


def _as_the_command_line(monkeypatch):
    # The command line sets EQX_ON_ERROR=nan before equinox loads (a runtime check is a host
    # callback, which neither caches nor exports); equinox reads it once, into this name.
    import equinox._errors

    monkeypatch.setattr(equinox._errors, "EQX_ON_ERROR", "nan")


def test_stored_program_gives_the_traced_result(tmp_path, monkeypatch):
    _as_the_command_line(monkeypatch)
    monkeypatch.delenv(program_cache.ENVIRONMENT, raising=False)
    plain = _run()
    monkeypatch.setenv(program_cache.ENVIRONMENT, str(tmp_path))
    exported = _run()  # exports and writes
    files = sorted(tmp_path.glob("simulate-*.jaxexport"))
    assert len(files) == 1
    program_cache._load.cache_clear()
    loaded = _run()  # reads the file
    for a, b, c in zip(plain, exported, loaded):
        np.testing.assert_allclose(b, a, rtol=1e-13, atol=0)
        np.testing.assert_allclose(c, a, rtol=1e-13, atol=0)
    # A damaged file is exported anew, not trusted.
    files[0].write_bytes(b"not a program")
    program_cache._load.cache_clear()
    np.testing.assert_allclose(_run()[0], plain[0], rtol=1e-13, atol=0)
    assert files[0].stat().st_size > 1000


def test_no_folder_no_cache(monkeypatch):
    monkeypatch.delenv(program_cache.ENVIRONMENT, raising=False)
    assert program_cache.cached_call("simulate", lambda *a: 1 / 0, (tj.Model(),)) is None


def test_static_structure_and_tracing(tmp_path, monkeypatch):
    _as_the_command_line(monkeypatch)
    monkeypatch.setenv(program_cache.ENVIRONMENT, str(tmp_path))
    p = tj.Params.paper(1)
    y0_r, t1, ts, tol = simulate_module._prepare(p, tj.Model(), tj.SolverOptions(), 0.05, None, 6, None)
    args = lambda model: (model, tj.SolverOptions(), p, tj.Step(1.0), tj.PaperLaw(), y0_r, ts, t1, tol)
    key = lambda model: program_cache._key("simulate", *_split(args(model)))
    # Another modelling switch is another program; the same one, the same key.
    assert key(tj.Model()) == key(tj.Model()) != key(tj.Model(motor_reaction=True))
    # Under tracing nothing is stored and the caller traces as usual.
    jax.jit(lambda g: tj.simulate(eqx.tree_at(lambda r: r.gamma, p, g), tj.Step(1.0), tj.PaperLaw(), check=False, **RUN).q)(p.gamma)
    assert not list(tmp_path.glob("*.jaxexport"))


def _split(args):
    dynamic, static = eqx.partition(args, eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(dynamic)
    return static, treedef, leaves
