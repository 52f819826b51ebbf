"""Monte Carlo ensembles: thousands of parameter draws, batched and spread over devices.

`simulate_ensemble` cuts the batch into chunks of `chunk_size` runs per device; each
chunk runs through one compiled function that `shard_map`s the vmapped solve over a
1-D mesh of the devices (measured faster than `jit` with a `NamedSharding` for
batched solves on 2 host devices), with a progress bar over the chunks. The last
chunk is padded with copies of the final draw, which are dropped from the result.
On a CPU machine, `XLA_FLAGS=--xla_force_host_platform_device_count=K` (set before
JAX starts) gives K host devices; several processes or hosts join through
`jax.distributed` (`distributed.py`). The vector field makes no LAPACK call (block
elimination, or a pure-XLA Cholesky, `eom.dynamics`): LAPACK's batched call deadlocks
over several devices (tests/test_ensemble_no_hang.py).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from twfbip_jax.structure.model import Model
from twfbip_jax.integration.options import SolverOptions
from twfbip_jax.physics.params import Params
from twfbip_jax.inputs.policies import NoMotor
from twfbip_jax.inputs.signals import Zero
from twfbip_jax.structure.state import full_state
from twfbip_jax.integration.simulate import DEFAULT_MODEL, DEFAULT_OPTIONS, Simulation, SimulationError, simulate


def sample_params(
    base: Params, n_draws: int, spread: dict[str, float], seed: int = 0, distribution: str = "lognormal"
) -> Params:
    """`n_draws` draws around `base`, stacked on a leading axis.

    `spread` maps parameter names to a relative standard deviation (`{"zeta": 0.2,
    "K_t": 0.05}`); each element is drawn independently, lognormal by default so that
    positive parameters stay positive. Unlisted parameters keep their base values.
    """
    unknown = set(spread) - set(Params.names())
    if unknown:
        raise ValueError(f"unknown parameter(s) {sorted(unknown)} in spread; valid names: {', '.join(Params.names())}")
    if distribution not in ("lognormal", "normal"):
        raise ValueError(f"distribution must be 'lognormal' or 'normal', got {distribution!r}")
    rng = np.random.default_rng(seed)
    fields = {}
    for name in Params.names():
        value = np.asarray(getattr(base, name), dtype=float)
        tiled = np.broadcast_to(value, (n_draws,) + value.shape).copy()
        if name in spread:
            s = float(spread[name])
            z = rng.standard_normal(tiled.shape)
            tiled = tiled * (np.exp(s * z - s * s / 2) if distribution == "lognormal" else 1 + s * z)
        fields[name] = jnp.asarray(tiled)
    draws = Params(**fields)  # validated: a normal draw that goes non-physical is an error
    return draws


def _keep_simulation(sim: Simulation, params: Params) -> Simulation:
    return sim


@functools.lru_cache(maxsize=None)
def _sharded_runner(devices: tuple, model: Model, options: SolverOptions, t1, n_samples: int, reduce):
    mesh = Mesh(np.asarray(devices), ("draws",))
    # The event's root finder does not trace inside shard_map (equinox closure
    # conversion); the fall is then reported at the end of the crossing step.
    options = dataclasses.replace(options, locate_fall=False)

    def run_one(p, piezo, motor, y0):
        sim = simulate(p, piezo, motor, model=model, options=options, t1=t1, n_samples=n_samples, y0=y0, check=False)
        # A run either succeeded or fell; anything else is a solver failure the caller reports.
        ok = jnp.all(sim.valid) | sim.fell
        return reduce(sim, p), ok

    def run_shard(params, piezo, motor, y0):
        return jax.vmap(run_one, in_axes=(0, None, None, None))(params, piezo, motor, y0)

    spec = PartitionSpec("draws")
    sharded = jax.shard_map(
        run_shard, mesh=mesh, in_specs=(spec, PartitionSpec(), PartitionSpec(), PartitionSpec()), out_specs=spec,
        check_vma=False,
    )
    return mesh, jax.jit(sharded)


def simulate_ensemble(
    params: Params,
    piezo=None,
    motor=None,
    *,
    model: Model = DEFAULT_MODEL,
    options: SolverOptions = DEFAULT_OPTIONS,
    t1: float = 2.0,
    n_samples: int = 201,
    chunk_size: int = 64,
    n_devices: int | None = None,
    progress: bool = True,
    reduce: Callable | None = None,
    y0=None,
):
    """Run every draw of a stacked `params` (`sample_params`, `draw_params`, `stack_params`).

    `chunk_size` runs per device per compiled call bounds memory; `n_devices` defaults to
    all local devices. `model`, `options`, `t1` and `n_samples` are those of `simulate`.
    `reduce(sim, params)` (default: the whole `Simulation`) runs inside the compiled
    call, so that only what it returns (e.g. `metrics.run_metrics`) leaves the device:
    memory then grows with the draws, not with draws x samples.

    Under `jax.distributed` (several processes), process `k` runs chunks `k, k + P, ...`
    on its local devices and every process receives the whole result, in draw order
    (`distributed.py`). The draws are the caller's, made once from a seed, so the
    result does not depend on the number of devices or processes.

    `y0`: the initial state of every draw (a full state or a dict of named entries, as
    `simulate`'s; default rest), a runtime value.

    Runs that fail in the solver raise `SimulationError`; runs that fall are kept.
    """
    from twfbip_jax.ensembles.distributed import gather_chunks

    piezo = Zero() if piezo is None else piezo
    motor = NoMotor() if motor is None else motor
    params.validate()
    n_total = int(np.shape(params.L)[0])
    local = jax.local_devices()
    n_devices = len(local) if n_devices is None else int(n_devices)
    if not 1 <= n_devices <= len(local):
        raise ValueError(f"n_devices must be in 1..{len(local)}, got {n_devices}")
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    per_call = chunk_size * n_devices
    reduce = _keep_simulation if reduce is None else reduce
    mesh, runner = _sharded_runner(tuple(local[:n_devices]), model, options, float(t1), int(n_samples), reduce)
    n_chunks = -(-n_total // per_call)
    n_proc, me = jax.process_count(), jax.process_index()
    mine = range(me, n_chunks + (-n_chunks % n_proc), n_proc)  # equal counts: gathering needs equal shapes
    if progress:
        from tqdm.auto import tqdm

        mine = tqdm(mine, desc=f"ensemble ({n_total} draws, {n_devices} device(s)"
                    + (f", process {me + 1}/{n_proc}" if n_proc > 1 else "") + ")", unit="chunk")
    # A full state: the no-slip and rig checks of `full_state` run here, on the host.
    y0 = jnp.asarray(full_state(model.rig, params.n_modes, y0) if y0 is None or isinstance(y0, dict) else y0)
    inputs = jax.device_put((piezo, motor, y0), NamedSharding(mesh, PartitionSpec()))
    pieces = []
    for c in mine:
        # Pad with the last draw (the last chunk, and the chunks past the end of an uneven share).
        idx = np.minimum(np.arange(c * per_call, (c + 1) * per_call), n_total - 1)
        chunk = jax.tree_util.tree_map(lambda x: x[idx], params)
        chunk = jax.device_put(chunk, NamedSharding(mesh, PartitionSpec("draws")))
        pieces.append(jax.tree_util.tree_map(np.asarray, runner(chunk, *inputs)))
    stacked = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *pieces)
    result, ok = gather_chunks(stacked, n_chunks, n_total)
    failed = ~np.asarray(ok)
    if failed.any():
        raise SimulationError(
            f"{int(failed.sum())} of {n_total} runs failed in the solver (first: draw {int(np.argmax(failed))}); "
            "raise max_steps or loosen rtol/atol"
        )
    return jax.tree_util.tree_map(jnp.asarray, result) if reduce is _keep_simulation else result
