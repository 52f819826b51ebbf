"""Monte Carlo ensembles: thousands of parameter draws, batched and spread over devices.

`simulate_ensemble` cuts the batch into chunks of `chunk_size` runs per device; each
chunk runs through one compiled function that `shard_map`s the vmapped solve over a
1-D mesh of the devices (measured faster than `jit` with a `NamedSharding` for
batched solves on 2 host devices), with a progress bar over the chunks. The last
chunk is padded with copies of the final draw, which are dropped from the result.
On a CPU machine, `XLA_FLAGS=--xla_force_host_platform_device_count=K` (set before
JAX starts) gives K host devices. Over more than one device the model's LAPACK
Cholesky is replaced by `SHARDED_LINEAR_SOLVE` (pure XLA, `small_linalg`): the batched
LAPACK call deadlocks there (tests/test_ensemble_no_hang.py, BENCHMARKS.md).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from .model import Model
from .options import SolverOptions
from .params import Params
from .policies import NoMotor
from .signals import Zero
from .simulate import DEFAULT_MODEL, DEFAULT_OPTIONS, Simulation, SimulationError, simulate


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


# `Model.linear_solve` used in place of "lapack" when the ensemble runs on several devices.
SHARDED_LINEAR_SOLVE = "loop"


@functools.lru_cache(maxsize=None)
def _sharded_runner(n_devices: int, model: Model, options: SolverOptions, t1, n_samples: int):
    mesh = jax.make_mesh((n_devices,), ("draws",), devices=jax.devices()[:n_devices])
    if n_devices > 1 and model.linear_solve == "lapack":
        # LAPACK's batched Cholesky waits on intra-op threads that another device holds.
        model = dataclasses.replace(model, linear_solve=SHARDED_LINEAR_SOLVE)
    # The event's root finder does not trace inside shard_map (equinox closure
    # conversion); the fall is then reported at the end of the crossing step.
    options = dataclasses.replace(options, locate_fall=False)

    def run_shard(params, piezo, motor):
        one = lambda p: simulate(p, piezo, motor, model=model, options=options, t1=t1, n_samples=n_samples, check=False)
        return jax.vmap(one)(params)

    spec = PartitionSpec("draws")
    sharded = jax.shard_map(
        run_shard, mesh=mesh, in_specs=(spec, PartitionSpec(), PartitionSpec()), out_specs=spec, check_vma=False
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
) -> Simulation:
    """Run every draw of a stacked `params` (`sample_params`, `stack_params`).

    `chunk_size` runs per device per compiled call bounds memory; `n_devices` defaults to
    all devices. `model`, `options`, `t1` and `n_samples` are those of `simulate`.
    Runs that fail in the solver raise `SimulationError`; runs that fall are kept, with
    `fell` set.
    """
    piezo = Zero() if piezo is None else piezo
    motor = NoMotor() if motor is None else motor
    n_total = int(np.shape(params.L)[0])
    n_devices = len(jax.devices()) if n_devices is None else int(n_devices)
    if not 1 <= n_devices <= len(jax.devices()):
        raise ValueError(f"n_devices must be in 1..{len(jax.devices())}, got {n_devices}")
    per_call = chunk_size * n_devices
    mesh, runner = _sharded_runner(n_devices, model, options, float(t1), int(n_samples))
    pieces = []
    starts = range(0, n_total, per_call)
    if progress:
        from tqdm.auto import tqdm

        starts = tqdm(starts, desc=f"ensemble ({n_total} draws, {n_devices} device(s))", unit="chunk")
    for start in starts:
        stop = min(start + per_call, n_total)
        idx = np.minimum(np.arange(start, start + per_call), n_total - 1)  # pad with the last draw
        chunk = jax.tree_util.tree_map(lambda x: x[idx], params)
        chunk = jax.device_put(chunk, NamedSharding(mesh, PartitionSpec("draws")))
        inputs = jax.device_put((piezo, motor), NamedSharding(mesh, PartitionSpec()))
        out = runner(chunk, *inputs)
        pieces.append(jax.tree_util.tree_map(lambda x: np.asarray(x)[: stop - start], out))
    result = jax.tree_util.tree_map(lambda *xs: jnp.asarray(np.concatenate(xs)), *pieces)
    failed = ~np.asarray(result.valid).all(axis=-1) & ~np.asarray(result.fell)
    if failed.any():
        raise SimulationError(
            f"{int(failed.sum())} of {n_total} runs failed in the solver (first: draw {int(np.argmax(failed))}); "
            "raise max_steps or loosen rtol/atol"
        )
    return result
