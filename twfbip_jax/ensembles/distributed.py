"""Ensembles over several processes or hosts, on JAX's own distributed runtime.

`initialize` joins `jax.distributed` from explicit arguments or the environment
(`TWFBIP_COORDINATOR`, `TWFBIP_NUM_PROCESSES`, `TWFBIP_PROCESS_ID`; with none of
them JAX's own auto-detection, e.g. SLURM, is tried only when asked). Each process
then runs its share of an ensemble's chunks on its local devices
(`ensemble.simulate_ensemble`) and `gather_chunks` puts every process's chunks
together, in draw order, on every process (a collective all-gather: no scheduler
of our own). On CPU the collectives use gloo.
"""

from __future__ import annotations

import os

import jax
import numpy as np


def _env_int(name: str, lowest: int) -> int:
    """An integer environment variable, `ValueError` naming it."""
    text = os.environ[name]
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"{name}={text!r}: expected an integer >= {lowest}") from None
    if value < lowest:
        raise ValueError(f"{name}={text!r}: expected an integer >= {lowest}")
    return value


def initialize(coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None,
               *, auto: bool = False) -> bool:
    """Join the distributed runtime; returns True when running as several processes.

    Arguments left None come from `TWFBIP_COORDINATOR` (host:port of process 0),
    `TWFBIP_NUM_PROCESSES` and `TWFBIP_PROCESS_ID`. With none given and `auto`,
    `jax.distributed.initialize()` detects a cluster (SLURM, Open MPI, ...).
    Call before any other JAX work.
    """
    env = os.environ
    coordinator = coordinator or env.get("TWFBIP_COORDINATOR")
    if num_processes is None and env.get("TWFBIP_NUM_PROCESSES"):
        num_processes = _env_int("TWFBIP_NUM_PROCESSES", 1)
    if process_id is None and env.get("TWFBIP_PROCESS_ID"):
        process_id = _env_int("TWFBIP_PROCESS_ID", 0)
    if num_processes is not None and process_id is not None and process_id >= num_processes:
        raise ValueError(f"process id {process_id} is not below the number of processes {num_processes}")
    given = [v is not None for v in (coordinator, num_processes, process_id)]
    if not any(given) and not auto:
        return False
    if any(given) and not all(given):
        raise ValueError("a distributed run needs the coordinator address, the number of processes and this "
                         "process's id (all three, or none for auto-detection)")
    # CPU processes need a collectives backend to gather results (no effect on GPUs);
    # asking for the backend here would start it before the runtime is joined.
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if all(given):
        jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)
    else:
        jax.distributed.initialize()
    return jax.process_count() > 1


def gather_chunks(local, n_chunks: int, n_total: int):
    """Every process's chunks (a pytree of `(n_local, per_call, ...)` arrays, this process's
    chunks `k, k + P, ...`) as one pytree of `(n_total, ...)` arrays in draw order."""
    n_proc = jax.process_count()
    if n_proc > 1:
        from jax.experimental import multihost_utils

        local = multihost_utils.process_allgather(local)  # (P, n_local, per_call, ...)

        def order(x):
            x = np.asarray(x)
            # chunk c sits at [c % P, c // P]
            x = np.swapaxes(x, 0, 1).reshape((-1,) + x.shape[2:])
            return x
    else:
        order = np.asarray

    def flatten(x):
        x = order(x)[:n_chunks]
        return x.reshape((-1,) + x.shape[2:])[:n_total]

    return jax.tree_util.tree_map(flatten, local)
