"""XLA flags added only where XLA knows them: an unknown flag aborts the child, not us;
the answer is kept per jaxlib version; a flag the caller set, or a started backend, is left alone."""

from __future__ import annotations

import json
import os

import jax.numpy as jnp

from twfbip_jax.integration import xla_flags


def test_an_unknown_flag_is_refused_by_the_child_not_fatal_here():
    assert not xla_flags.accepted(("--xla_no_such_flag_in_any_xla=true",))


def test_the_answer_is_kept_per_jaxlib_version(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(xla_flags, "accepted", lambda flags, **_: calls.append(flags) or True)
    monkeypatch.setattr(xla_flags, "backend_started", lambda: False)
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
    record = tmp_path / "cache" / "xla-flags.json"
    assert xla_flags.use_fast_compile(record)
    assert os.environ["XLA_FLAGS"].split() == ["--xla_force_host_platform_device_count=2", *xla_flags.FAST_COMPILE_FLAGS]
    # The child was asked about the whole set it would run with.
    assert calls == [("--xla_force_host_platform_device_count=2", *xla_flags.FAST_COMPILE_FLAGS)]
    (key, value), = json.loads(record.read_text()).items()
    assert value is True and xla_flags._jaxlib_version() in key
    # The next process reads the record: no child.
    monkeypatch.setenv("XLA_FLAGS", "")
    assert xla_flags.use_fast_compile(record) and len(calls) == 1
    # A refusal is kept too, and leaves XLA_FLAGS as it was.
    record.write_text(json.dumps({key: False}))
    monkeypatch.setenv("XLA_FLAGS", "")
    assert not xla_flags.use_fast_compile(record) and os.environ["XLA_FLAGS"] == "" and len(calls) == 1


def test_the_callers_flag_and_a_started_backend_are_left_alone(monkeypatch):
    monkeypatch.setattr(xla_flags, "accepted", lambda *a, **k: (_ for _ in ()).throw(AssertionError("no child")))
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=true")
    assert not xla_flags.use_fast_compile()
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_use_fusion_emitters=true"
    jnp.zeros(1).block_until_ready()  # this process's backend runs
    assert xla_flags.backend_started()
    monkeypatch.setenv("XLA_FLAGS", "")
    assert not xla_flags.use_fast_compile() and os.environ["XLA_FLAGS"] == ""
