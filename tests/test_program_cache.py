"""The stored-program cache (`program_cache.py`): same results as a traced run, one file per
static structure, nothing stored under tracing, a damaged file replaced; a planted pickle
never runs, a program of another structure is rebuilt, an unusable folder is one warning."""

import importlib
import os
import pickle
import stat

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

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
    _, y0_r, t1, ts, tol, _ = simulate_module._prepare(p, None, tj.Model(), tj.SolverOptions(), 0.05, None, 6, None)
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


# --- what a stored file may and may not do (a small function: compiles in a moment) ---------

class _Scale(eqx.Module):
    """A static part (the factor) and an array part, like simulate's arguments."""

    factor: float = eqx.field(static=True)
    x: jax.Array


def _toy(s: _Scale):
    return {"y": s.factor * jnp.sin(s.x)}, jnp.sum(s.x)


def _toy_call(x, factor=2.0):
    args = (_Scale(factor, jnp.asarray(x)),)
    got = program_cache.cached_call("toy", _toy, args)
    want = _toy(*args)
    return got, want, program_cache._key("toy", *_split(args))


def _assert_same(got, want):
    assert got is not None
    np.testing.assert_allclose(np.asarray(got[0]["y"]), np.asarray(want[0]["y"]), rtol=1e-15, atol=0)
    np.testing.assert_allclose(np.asarray(got[1]), np.asarray(want[1]), rtol=1e-15, atol=0)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv(program_cache.ENVIRONMENT, str(tmp_path / "programs"))
    monkeypatch.setattr(program_cache, "_off", {})
    program_cache._usable.cache_clear()
    program_cache._load.cache_clear()
    yield tmp_path / "programs"
    program_cache._usable.cache_clear()
    program_cache._load.cache_clear()


class _Planted:
    """A pickle whose loading creates a file: the side effect a planted program would have."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_a_planted_pickle_never_runs(cache, tmp_path):
    _, _, key = _toy_call(np.linspace(0, 1, 5))  # makes the folder and the file
    path = cache / f"toy-{key}.jaxexport"
    marker = tmp_path / "pwned"
    path.write_bytes(pickle.dumps(_Planted(str(marker))))
    assert not marker.exists()  # pickling it did not run it either
    got, want, _ = _toy_call(np.linspace(0, 1, 5))
    _assert_same(got, want)
    assert not marker.exists()
    # Replaced by a real program, which jax.export reads back.
    assert jax.export.deserialize(bytearray(path.read_bytes())).fun_name == f"toy_{key}"


def test_a_program_of_another_structure_is_rebuilt(cache):
    _, _, key3 = _toy_call(np.linspace(0, 1, 3))
    _, _, key4 = _toy_call(np.linspace(0, 1, 4))
    _, _, key_f = _toy_call(np.linspace(0, 1, 4), factor=3.0)
    three, four = cache / f"toy-{key3}.jaxexport", cache / f"toy-{key4}.jaxexport"
    other_factor = cache / f"toy-{key_f}.jaxexport"
    # Another shape under the key, then another static part with the same shapes.
    for planted in (three, other_factor):
        four.write_bytes(planted.read_bytes())
        program_cache._load.cache_clear()
        got, want, _ = _toy_call(np.linspace(0, 1, 4))
        _assert_same(got, want)
        assert jax.export.deserialize(bytearray(four.read_bytes())).fun_name == f"toy_{key4}"


def test_files_others_can_write_are_not_used_and_shared_folders_get_private_files(cache):
    _, _, key = _toy_call(np.linspace(0, 1, 5))
    path = cache / f"toy-{key}.jaxexport"
    assert not path.stat().st_mode & (stat.S_IWGRP | stat.S_IWOTH)
    os.chmod(path, 0o666)
    got, want, _ = _toy_call(np.linspace(0, 1, 5))  # not trusted: exported anew
    _assert_same(got, want)
    assert not path.stat().st_mode & (stat.S_IWGRP | stat.S_IWOTH)
    # A link planted under the key (to a file of the user's) is not followed, nor written through.
    victim = cache.parent / "victim.txt"
    victim.write_bytes(b"the user's file")
    path.unlink()
    path.symlink_to(victim)
    got, want, _ = _toy_call(np.linspace(0, 1, 5))
    _assert_same(got, want)
    assert victim.read_bytes() == b"the user's file" and not path.is_symlink()
    os.chmod(cache, 0o777)  # a shared folder: the owner alone reads what is written there
    path.unlink()
    _toy_call(np.linspace(0, 1, 5))
    assert stat.S_IMODE(path.stat().st_mode) == 0o600


@pytest.mark.parametrize("where", ["file", "proc", "read-only"])
def test_an_unusable_folder_is_one_warning_and_a_run_without_the_cache(tmp_path, monkeypatch, capsys, where):
    if where == "read-only" and os.geteuid() == 0:
        pytest.skip("root writes in a read-only folder")
    folder = {"file": tmp_path / "a-file", "proc": "/proc/twfbip-programs", "read-only": tmp_path / "ro"}[where]
    if where == "file":
        folder.write_bytes(b"old")
    if where == "read-only":
        folder.mkdir()
        os.chmod(folder, 0o500)
    monkeypatch.setenv(program_cache.ENVIRONMENT, str(folder))
    monkeypatch.setattr(program_cache, "_off", {})
    program_cache._usable.cache_clear()
    for _ in range(2):
        assert program_cache.cached_call("toy", _toy, (_Scale(2.0, jnp.ones(3)),)) is None
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(folder) in err[0] and "running without it" in err[0], err
    if where == "file":
        assert folder.read_bytes() == b"old"
    program_cache._usable.cache_clear()


def test_a_full_disk_is_one_warning_and_the_result(cache, monkeypatch, capsys):
    def full(path, data):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(program_cache, "_write", full)
    for n in (5, 6):
        got, want, _ = _toy_call(np.linspace(0, 1, n))
        if n == 5:
            _assert_same(got, want)
        else:  # the cache is off for the rest of the process
            assert got is None
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "No space left on device" in err[0], err
    assert not list(cache.glob("*.jaxexport"))


class _Pair(eqx.Module):
    """An output `jax.export` cannot serialize by itself (an equinox module)."""

    y: jax.Array
    total: jax.Array


def _apply(scale_fn, x):
    return _Pair(scale_fn(x), jnp.sum(x))


def _double(x):
    return 2.0 * x


def test_a_module_output_and_a_named_function_are_stored(cache):
    x = jnp.linspace(0.0, 1.0, 4)
    like = _Pair(jnp.zeros(4), jnp.zeros(()))
    got = program_cache.cached_call("pair", _apply, (_double, x), out_like=like)
    assert isinstance(got, _Pair)
    np.testing.assert_array_equal(np.asarray(got.y), 2.0 * np.asarray(x))
    assert len(list(cache.glob("pair-*.jaxexport"))) == 1
    again = program_cache.cached_call("pair", _apply, (_double, x + 1), out_like=like)  # the stored program
    np.testing.assert_array_equal(np.asarray(again.y), 2.0 * (np.asarray(x) + 1))
    assert len(list(cache.glob("pair-*.jaxexport"))) == 1
    # A lambda has no name that says what it computes: no key, so no stored program.
    assert program_cache.cached_call("pair", _apply, (lambda v: 3.0 * v, x), out_like=like) is None
