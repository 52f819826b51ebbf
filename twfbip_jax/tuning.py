"""Gradient tuning of a linear feedback through the nonlinear simulation (optax, reverse mode).

The cost of one run is the time average of weighted squares of the tilt, the tip
deflections, the forward-speed error and the input voltages (`CostWeights`), plus a
penalty for the part of the horizon lost to a fall. `batch_cost` averages it over a
batch of initial states and parameter draws (`distributions.draw_params`), vmapped
through `simulate`; `jax.grad` of it goes back through diffrax
(`SolverOptions(adjoint=diffrax.RecursiveCheckpointAdjoint())`, the default). The
gain is tuned in relative coordinates, `K = K0 + theta * scale` with `scale ~ |K0|`,
so that one learning rate suits entries that differ by orders of magnitude; the
columns of `Y` (uncontrollable) stay zero. `tune` runs Adam from the LQR gain and
keeps the best iterate on the training batch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float

from .coordinates import n_coordinates
from .options import SolverOptions
from .params import Params
from .policies import LinearFeedback
from .simulate import simulate


@dataclass(frozen=True)
class CostWeights:
    """Weights of the running cost (per SI unit squared): tilt [1/rad^2], tip [1/m^2],
    speed error [s^2/m^2], voltage [1/V^2] (motor and piezo alike), fall: the cost of
    falling at t = 0 (scaled by the fraction of the horizon lost)."""

    tilt: float = 100.0
    tip: float = 1e7
    speed: float = 1.0
    voltage: float = 1e-3
    fall: float = 10.0


def run_cost(sim, weights: CostWeights, t1) -> Float[Array, ""]:
    """The time-averaged cost of one `Simulation` (valid samples; a fall adds its penalty)."""
    valid = sim.valid
    n_valid = jnp.maximum(jnp.sum(valid), 1)
    forward = jnp.cos(sim.q[:, 2]) * sim.q_dot[:, 0] + jnp.sin(sim.q[:, 2]) * sim.q_dot[:, 1]
    running = (
        weights.tilt * jnp.sum(sim.q[:, 3:5] ** 2, axis=1)
        + weights.tip * jnp.sum(sim.tip_deflection**2, axis=1)
        + weights.speed * forward**2
        + weights.voltage * (jnp.sum(sim.motor_voltage**2, axis=1) + jnp.sum(sim.piezo_voltage**2, axis=1))
    )
    mean = jnp.sum(jnp.where(valid, running, 0.0)) / n_valid
    lost = jnp.where(sim.fell, 1.0 - jnp.minimum(sim.t_fall, t1) / t1, 0.0)
    return mean + weights.fall * lost


class Batch(eqx.Module):
    """Initial full states `(B, 2N)` and stacked parameters (leading axis `B`) of the tuning runs."""

    y0: Float[Array, "B S"]
    params: Params


def make_batch(params: Params, tilts, seed: int = 0, varies=()) -> Batch:
    """One run per initial tilt (both bases tilted by it), parameters drawn with `varies`."""
    from .distributions import draw_params

    n = params.n_modes
    tilts = np.asarray(tilts, dtype=float)
    y0 = np.zeros((tilts.size, 2 * n_coordinates(n)))
    y0[:, 3] = y0[:, 4] = tilts
    stacked, _ = draw_params(params, list(varies), tilts.size, seed=seed)
    return Batch(jnp.asarray(y0), stacked)


def _gain(theta, K0, scale):
    return K0 + theta * scale


def gain_scale(K0) -> np.ndarray:
    """Per-entry scale of the tuning coordinates: `|K0|` plus a floor per row, zero on the `Y` columns."""
    K0 = np.asarray(K0)
    scale = np.abs(K0) + 1e-3 * np.max(np.abs(K0), axis=1, keepdims=True)
    N = K0.shape[1] // 2
    scale[:, [1, N + 1]] = 0.0
    return scale


def batch_cost_fn(start: LinearFeedback, *, t1: float, n_samples: int, options: SolverOptions,
                  weights: CostWeights = CostWeights(), piezo=None) -> Callable:
    """`cost(theta, batch)`: the mean run cost of the feedback with gain `K0 + theta * scale` (jit it once)."""
    K0, scale = jnp.asarray(start.gain), jnp.asarray(gain_scale(start.gain))

    def one(policy, p, y0):
        sim = simulate(p, piezo, policy, options=options, t1=t1, n_samples=n_samples, y0=y0, check=False)
        return run_cost(sim, weights, t1)

    def cost(theta, batch: Batch):
        policy = eqx.tree_at(lambda f: f.gain, start, _gain(theta, K0, scale))
        return jnp.mean(jax.vmap(one, in_axes=(None, 0, 0))(policy, batch.params, batch.y0))

    return cost


@dataclass
class TuneResult:
    policy: LinearFeedback
    costs: list[float]          # training cost per iteration (before the step)
    held_out: tuple[float, float]  # (start, tuned) on the held-out batch, if one was given
    best_iteration: int


def tune(start: LinearFeedback, train: Batch, *, t1: float, n_samples: int, options: SolverOptions,
         weights: CostWeights = CostWeights(), steps: int = 20, learning_rate: float = 0.05,
         held_out: Batch | None = None, progress: Callable | None = None) -> TuneResult:
    """Adam on the gain from `start` (the LQR); returns the best iterate on `train`.

    `progress(i, cost)` is called after every iteration (a progress bar).
    """
    cost = batch_cost_fn(start, t1=t1, n_samples=n_samples, options=options, weights=weights)
    value_and_grad = eqx.filter_jit(jax.value_and_grad(cost))
    opt = optax.adam(learning_rate)
    theta = jnp.zeros_like(start.gain)
    state = opt.init(theta)
    costs, best = [], (np.inf, theta, 0)
    for i in range(steps):
        c, g = value_and_grad(theta, train)
        c = float(c)
        costs.append(c)
        if c < best[0]:
            best = (c, theta, i)
        if progress is not None:
            progress(i, c)
        g = jnp.where(jnp.isfinite(g), g, 0.0)  # a diverged run's NaN must not poison the gain
        updates, state = opt.update(g, state)
        theta = optax.apply_updates(theta, updates)
    K0, scale = jnp.asarray(start.gain), jnp.asarray(gain_scale(start.gain))
    tuned = eqx.tree_at(lambda f: f.gain, start, _gain(best[1], K0, scale))
    scores = (np.nan, np.nan)
    if held_out is not None:
        forward = eqx.filter_jit(cost)
        scores = (float(forward(jnp.zeros_like(theta), held_out)), float(forward(best[1], held_out)))
    return TuneResult(tuned, costs, scores, best[2])
