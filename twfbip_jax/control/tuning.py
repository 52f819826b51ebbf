"""Gradient tuning of a linear feedback through the nonlinear simulation (optax, reverse mode).

The cost of one run is the time average of weighted squares of the tilt, the tip
deflections, the forward-speed error and the input voltages (`CostWeights`), plus a
penalty for the part of the horizon lost to a fall. `batch_cost` averages it over a
batch of initial states and parameter draws (`distributions.draw_params`), vmapped
through `simulate`; `jax.grad` of it goes back through diffrax
(`SolverOptions(adjoint=diffrax.RecursiveCheckpointAdjoint())`, the default). The
gain is tuned in relative coordinates, `K = K0 + theta * scale` with `scale ~ |K0|`,
so that one learning rate suits entries that differ by orders of magnitude; the
columns of `Y` (uncontrollable) stay zero. `tune` runs Adam from a start gain (the LQR,
or `naive_policy`: a hand-picked PD on the tilts alone) and keeps the best iterate on the
training batch, with the held-out cost of every iterate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float

from twfbip_jax.structure.coordinates import n_coordinates, state_names
from twfbip_jax.integration.options import SolverOptions
from twfbip_jax.physics.params import Params
from twfbip_jax.inputs.policies import LinearFeedback
from twfbip_jax.integration.simulate import simulate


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
    from twfbip_jax.ensembles.distributions import draw_params

    n = params.n_modes
    tilts = np.asarray(tilts, dtype=float)
    y0 = np.zeros((tilts.size, 2 * n_coordinates(n)))
    y0[:, 3] = y0[:, 4] = tilts
    stacked, _ = draw_params(params, list(varies), tilts.size, seed=seed)
    return Batch(jnp.asarray(y0), stacked)


# The naive start: each motor pushes its wheel under its own base's lean, a PD on that tilt
# alone (no travel, heading, cross-tilt or beam terms). 100 V/rad reaches the 12 V supply at
# 0.12 rad, the largest tuning tilt. Not stabilising for good: on the linearisation (n = 1)
# a slow oscillation grows at 0.26 1/s, the travel left to drift; from 0.05 and 0.12 rad
# the nonlinear robot stays up 4 s (rolling up to 1 m), past the tuning horizon.
NAIVE_TILT_GAIN = 100.0  # V/rad
NAIVE_TILT_RATE_GAIN = 5.0  # V s/rad
# The LQR's entries are all nonzero, so a small floor on |K0| suffices; the naive gain is
# zero on most states, and at 1e-3 of its row those entries could hardly move.
SCALE_FLOOR = {"lqr": 1e-3, "naive": 0.1}


def naive_gain(n: int, tilt_gain: float = NAIVE_TILT_GAIN,
               rate_gain: float = NAIVE_TILT_RATE_GAIN) -> Float[np.ndarray, "2 M"]:
    """`(2, 2N)` gain of `V_aj = tilt_gain theta_j + rate_gain theta_j_dot` (`u = -K y`), zero elsewhere."""
    names = state_names(n)
    K = np.zeros((2, len(names)))
    for j in range(2):
        K[j, names.index(f"theta{j + 1}")] = -tilt_gain
        K[j, names.index(f"theta{j + 1}_dot")] = -rate_gain
    return K


def naive_policy(n: int, *, limit_V: float = 12.0, smooth: bool = True) -> LinearFeedback:
    """The naive start (`naive_gain`) on the motors, saturating at `limit_V` (smooth: for the tuner)."""
    return LinearFeedback(naive_gain(n), limits=[limit_V, limit_V], smooth=smooth)


def gain_scale(K0, floor: float = SCALE_FLOOR["lqr"]) -> np.ndarray:
    """Per-entry scale of the tuning coordinates: `|K0|` plus `floor` x the row's largest entry,
    zero on the `Y` columns."""
    K0 = np.asarray(K0)
    scale = np.abs(K0) + floor * np.max(np.abs(K0), axis=1, keepdims=True)
    N = K0.shape[1] // 2
    scale[:, [1, N + 1]] = 0.0
    return scale


class BatchCost(eqx.Module):
    """`cost(theta, batch)`: the mean run cost of `start` with its gain set to `K0 + theta * scale`.

    A module, so that `value` and `value_and_grad` (compiled once per structure) are shared
    by every `BatchCost` of the same horizon, samples, options and weights.
    """

    start: LinearFeedback
    scale: Float[Array, "m M"]
    options: SolverOptions
    t1: float = eqx.field(static=True)
    n_samples: int = eqx.field(static=True)
    weights: CostWeights = eqx.field(static=True)

    def __init__(self, start: LinearFeedback, *, t1: float, n_samples: int, options: SolverOptions,
                 weights: CostWeights = CostWeights(), scale_floor: float = SCALE_FLOOR["lqr"]):
        self.start, self.scale = start, jnp.asarray(gain_scale(start.gain, scale_floor))
        self.options, self.t1, self.n_samples, self.weights = options, float(t1), int(n_samples), weights

    def policy(self, theta) -> LinearFeedback:
        return eqx.tree_at(lambda f: f.gain, self.start, self.start.gain + theta * self.scale)

    def __call__(self, theta, batch: Batch) -> Float[Array, ""]:
        policy = self.policy(theta)

        def one(p, y0):
            sim = simulate(p, None, policy, options=self.options, t1=self.t1, n_samples=self.n_samples, y0=y0,
                           check=False)
            return run_cost(sim, self.weights, self.t1)

        return jnp.mean(jax.vmap(one)(batch.params, batch.y0))


@eqx.filter_jit
def cost_value(cost: BatchCost, theta, batch: Batch):
    return cost(theta, batch)


@eqx.filter_jit
def cost_value_and_grad(cost: BatchCost, theta, batch: Batch):
    return jax.value_and_grad(cost)(theta, batch)


@dataclass
class TuneResult:
    policy: LinearFeedback
    costs: list[float]          # training cost per iteration (before the step)
    held_out: tuple[float, float]  # (start, tuned) on the held-out batch, if one was given
    best_iteration: int
    held_out_costs: list[float] = field(default_factory=list)  # held-out cost of each iterate (if given)
    wall_s: list[float] = field(default_factory=list)  # seconds since the start at the end of each iteration


def tune(cost: BatchCost, train: Batch, *, steps: int = 20, learning_rate: float = 0.05,
         held_out: Batch | None = None, progress: Callable | None = None) -> TuneResult:
    """Adam on the gain of `cost.start` (the LQR or the naive gain); returns the best iterate on `train`.

    With `held_out`, every iterate is also scored there (a forward solve, a tenth of a
    gradient's cost), so that both cost curves can be plotted. `progress(i, cost)` is
    called after every iteration (a progress bar).
    """
    opt = optax.adam(learning_rate)
    theta = jnp.zeros_like(cost.start.gain)
    state = opt.init(theta)
    costs, held, wall, best = [], [], [], (np.inf, theta, 0)
    t0 = time.perf_counter()
    for i in range(steps):
        c, g = cost_value_and_grad(cost, theta, train)
        c = float(c)
        costs.append(c)
        if held_out is not None:
            held.append(float(cost_value(cost, theta, held_out)))
        if c < best[0]:
            best = (c, theta, i)
        wall.append(time.perf_counter() - t0)
        if progress is not None:
            progress(i, c)
        g = jnp.where(jnp.isfinite(g), g, 0.0)  # a diverged run's NaN must not poison the gain
        updates, state = opt.update(g, state)
        theta = optax.apply_updates(theta, updates)
    scores = (held[0], held[best[2]]) if held else (np.nan, np.nan)
    return TuneResult(cost.policy(best[1]), costs, scores, best[2], held, wall)
