"""Shared fixtures. Float64 is switched on by importing twfbip_jax."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
# Two host devices, so that the ensemble tests exercise shard_map; set before JAX starts.
if "--xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()

import pytest

import twfbip_jax as tj

# Tight tolerances shared by the reference runs (one compiled solve for all of them).
TIGHT = tj.SolverOptions(rtol=1e-10, atol=1e-12)


@pytest.fixture(scope="session")
def paper2():
    return tj.Params.paper(2)


@pytest.fixture(scope="session")
def straight_run(paper2):
    """The straight scenario, 2 s, tight tolerances (shared: one compile)."""
    return tj.simulate(paper2, tj.Step(1.0), tj.PaperLaw(), t1=2.0, n_samples=101, options=TIGHT)


@pytest.fixture(scope="session")
def turn_run(paper2):
    """The turn scenario with the same static structure as `straight_run`."""
    return tj.simulate(paper2, tj.Step([1.0, 0.9]), tj.PaperLaw(), t1=2.0, n_samples=101, options=TIGHT)
