"""Digital control and held inputs: values that change only at ticks, and the solver told where.

A digital controller samples the state at its ticks `t_k = t0 + k / rate`, computes
a motor voltage and holds it until the next tick (zero-order hold). Two pieces:

- `Held`: a zero-order-hold signal of tick values (right-continuous: the value of
  tick k applies on `[t_k, t_{k+1})`). `integrate` hands its tick times to
  diffrax's step-size controller as `jump_ts`, so no step straddles a jump: the
  solver restarts at every tick instead of smearing the discontinuity, and the
  value on each side is exact. This is how a logged, held voltage is replayed.
- `DigitalController` and `simulate_digital`: the held voltage depends on the state
  at the tick, so it cannot be a signal known before the run. The loop is
  integrated tick to tick (`lax.scan` over ticks, one `diffeqsolve` per tick with
  the tick's voltage constant); the carry is the state. That is a pure function of
  arrays: it composes with `vmap` and with forward- and reverse-mode derivatives.

Output convention (both): the sample at a tick shows the voltage applied from that
tick on, as a controller's log writes "the voltage applied" at that time.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .coordinates import state_names
from .dynamics import System, vector_field
from .files import write_json
from .model import Model
from .options import SolverOptions
from .params import Params
from .policies import AbstractPolicy, GivenVoltages, LinearFeedback
from .signals import AbstractSignal, LinearChirp, Step, Zero
from .simulate import Simulation, _outputs
from .state import reduce_state

GAINS_FORMAT = "twfbip-gains/1"


class Held(AbstractSignal):
    """Zero-order hold of `values[k]` from `ticks[k]` on (before the first tick: the first value).

    `ticks` `(K,)` strictly increasing [s]; `values` `(K, 2)` [V]. The index is found by
    comparing with the very floats that `integrate` passes as jump times, so the
    solver's last evaluation before a jump (at the float just below it) sees the old
    value and its first after it the new one; no rounding of `(t - t0) / period` can
    put a tick on the wrong side.
    """

    ticks: Float[Array, " K"]
    values: Float[Array, "K 2"]

    def __call__(self, t):
        k = jnp.clip(jnp.searchsorted(self.ticks, t, side="right") - 1, 0, self.ticks.shape[0] - 1)
        return self.values[k]


def integrate(
    system: System, options: SolverOptions, y0_r: Float[Array, " R"], ts: Float[Array, " K"], t1,
    jump_ts: Float[Array, " J"] | None = None,
) -> tuple[Float[Array, "K R"], Float[Array, " R"], Array]:
    """States at `ts` (from `ts[0]`) and at `t1`, with the solver stopping at `jump_ts`.

    No fall event: a segment or a tick is short, and a state that tips over still
    integrates (the fit sees a large residual and steps back). Returns
    `(ys, y(t1), ok)`; failed solves give NaN, so the caller's residuals mark them.
    """
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field), options.solver, t0=ts[0], t1=t1, dt0=options.dt0, y0=y0_r, args=system,
        saveat=diffrax.SaveAt(ts=ts, t1=True),
        stepsize_controller=diffrax.PIDController(rtol=options.rtol, atol=options.atol, jump_ts=jump_ts),
        max_steps=options.max_steps, adjoint=options.adjoint, throw=False,
    )
    ok = sol.result == diffrax.RESULTS.successful
    ys = jnp.where(ok, sol.ys[:-1], jnp.nan)
    return ys, jnp.where(ok, sol.ys[-1], jnp.nan), ok


def simulation_at(system: System, ts, ys, n_steps=0) -> Simulation:
    """A `Simulation` of states `ys` at `ts` (outputs evaluated with `system`'s inputs)."""
    valid = jnp.all(jnp.isfinite(ys), axis=-1)
    out = jax.vmap(lambda t, y, v: _outputs(system, t, y, v))(ts, jnp.where(valid[:, None], ys, 0.0), valid)
    return Simulation(t=ts, valid=valid, fell=jnp.asarray(False), t_fall=jnp.asarray(jnp.inf),
                      n_steps=jnp.asarray(n_steps), **out)


class DigitalController(eqx.Module):
    """State feedback evaluated at `rate` [Hz] and held: `V = clip(law(t_k, y_k) + dither(t_k), +-saturation)`.

    `law`: any motor policy evaluated on the state at the tick (the LQR's
    `LinearFeedback`); `dither`: an additive excitation signal [V] (None: none);
    `saturation` [V] (None: unlimited).
    """

    law: AbstractPolicy
    rate: float
    saturation: float | None = None
    dither: AbstractSignal | None = None
    #: Samples of the output grid per tick, once bound to a grid (`bind`): static structure.
    samples_per_tick: int | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        if isinstance(self.rate, (int, float)) and not (math.isfinite(self.rate) and self.rate > 0):
            raise ValueError(f"controller rate must be a finite number of Hz > 0, got {self.rate!r}")

    def bind(self, ts) -> "DigitalController":
        """This controller on the uniform sample grid `ts` (checked: a whole number of samples per tick)."""
        return dataclasses.replace(self, samples_per_tick=samples_per_tick(ts, float(self.rate)))

    def voltage(self, t, q, q_dot, params: Params) -> Float[Array, "2"]:
        v = self.law(t, q, q_dot, params)
        if self.dither is not None:
            v = v + self.dither(t)
        if self.saturation is not None:
            v = jnp.clip(v, -self.saturation, self.saturation)
        return v


def samples_per_tick(ts: Float[np.ndarray, " K"], rate: float) -> int:
    """The integer number of uniform samples per controller tick (`ValueError` if there is none)."""
    ts = np.asarray(ts, dtype=float)
    dt = (ts[-1] - ts[0]) / max(ts.size - 1, 1)
    m = 1.0 / (rate * dt)
    if ts.size < 2 or not np.allclose(np.diff(ts), dt, rtol=1e-6) or abs(m - round(m)) > 1e-6 or round(m) < 1:
        raise ValueError(
            f"a digital controller at {rate:g} Hz needs uniform samples with a whole number of samples per tick; "
            f"got a sample interval of {dt:g} s ({m:.4g} samples per tick)"
        )
    return int(round(m))


@eqx.filter_jit
def closed_loop(model: Model, options: SolverOptions, params: Params, piezo, controller: DigitalController, y0_r, ts):
    """The traceable core of `simulate_digital` (a `bind`-ed controller, `ts` uniform from 0)."""
    base = System.build(model, params, piezo, None)
    E = jnp.asarray(base.embedding)
    k = E.shape[1]
    m, K = controller.samples_per_tick, ts.shape[0]
    n_ticks = -(-K // m)
    dt = (ts[-1] - ts[0]) / (K - 1)
    grid = (ts[0] + jnp.arange(n_ticks * m) * dt).reshape(n_ticks, m)
    period = m * dt

    def tick(y, times):
        t_k = times[0]
        v = controller.voltage(t_k, E @ y[:k], E @ y[k:], params)
        system = eqx.tree_at(lambda s: s.motor, base, GivenVoltages(Step(v, t0=-jnp.inf)))
        ys, y_next, _ = integrate(system, options, y, times, t_k + period)
        return y_next, simulation_at(system, times, ys)

    _, sims = jax.lax.scan(tick, y0_r, grid)
    sims = jax.tree.map(lambda a: a.reshape((-1,) + a.shape[2:])[:K], sims)
    return eqx.tree_at(lambda s: (s.fell, s.t_fall, s.n_steps), sims,
                       (jnp.asarray(False), jnp.asarray(jnp.inf), jnp.asarray(0)))


def simulate_digital(
    params: Params, piezo, controller: DigitalController, *, model: Model = Model(),
    options: SolverOptions = SolverOptions(), ts, y0=None,
) -> Simulation:
    """The closed loop with `controller` held between ticks, sampled at `ts`.

    `ts`: uniform sample times from 0 with a whole number of samples per tick
    (`samples_per_tick`); the first tick is at `ts[0] = 0`. `y0`: full initial state
    (default rest). The result is a `Simulation` whose `motor_voltage` is the
    held voltage; a fall is not located (no event) but `valid` turns False where the
    state stops being finite.
    """
    ts_np = np.asarray(ts, dtype=float)
    if abs(ts_np[0]) > 1e-12:
        raise ValueError("simulate_digital: ts must start at 0 (the first tick)")
    n = params.n_modes
    y0_r = reduce_state(model.rig, n, np.zeros(4 * n + 10) if y0 is None else y0)
    return closed_loop(model, options, params, Zero() if piezo is None else piezo, controller.bind(ts_np), y0_r,
                       jnp.asarray(ts_np))


# --- gains.json ------------------------------------------------------------------------------


def _dither_to_json(dither) -> dict | None:
    if dither is None:
        return None
    if isinstance(dither, LinearChirp):
        return {"kind": "linear_chirp", "amplitude_v": np.asarray(dither.amplitude).tolist(),
                "f0_hz": float(dither.f0), "f1_hz": float(dither.f1), "duration_s": float(dither.duration),
                "t0_s": float(dither.t0)}
    raise ValueError(f"gains file: cannot write a dither of type {type(dither).__name__} (only a linear chirp)")


def controller_to_json(controller: DigitalController, n: int) -> dict:
    """The `gains.json` document of a controller with a `LinearFeedback` law (docs/shooting.md)."""
    law = controller.law
    if not isinstance(law, LinearFeedback):
        raise ValueError(f"gains file: the law must be a LinearFeedback, got {type(law).__name__}")
    return {
        "format": GAINS_FORMAT,
        "rate_hz": float(controller.rate),
        "state": list(state_names(n)),
        "gain": np.asarray(law.gain).tolist(),
        "reference": np.asarray(law.reference).tolist(),
        "offset_v": np.asarray(law.offset).tolist(),
        "saturation_v": None if controller.saturation is None else float(controller.saturation),
        "dither": _dither_to_json(controller.dither),
    }


def save_controller(path: str | os.PathLike, controller: DigitalController, n: int) -> None:
    """Write `controller_to_json` atomically."""
    write_json(path, controller_to_json(controller, n))


def controller_from_json(data: dict, n: int) -> DigitalController:
    """A `DigitalController` from a `gains.json` document for `n` modes (`ValueError` names the field)."""
    if not isinstance(data, dict) or data.get("format") != GAINS_FORMAT:
        raise ValueError(f"not a gains file: expected \"format\": \"{GAINS_FORMAT}\"")
    names = list(state_names(n))
    if data.get("state") != names:
        raise ValueError(f"gains file: \"state\" must list the {len(names)} states of n = {n} modes "
                         f"({', '.join(names[:3])}, ...); got {len(data.get('state') or [])} names")
    gain = np.asarray(data.get("gain"), dtype=float)
    if gain.shape != (2, len(names)) or not np.all(np.isfinite(gain)):
        raise ValueError(f"gains file: \"gain\" must be a finite 2 x {len(names)} matrix, got shape {gain.shape}")
    reference = np.asarray(data.get("reference", np.zeros(len(names))), dtype=float)
    offset = np.asarray(data.get("offset_v", np.zeros(2)), dtype=float)
    rate = data.get("rate_hz")
    if not isinstance(rate, (int, float)) or not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"gains file: \"rate_hz\" must be a number > 0, got {rate!r}")
    sat = data.get("saturation_v")
    if sat is not None and not (isinstance(sat, (int, float)) and sat > 0):
        raise ValueError(f"gains file: \"saturation_v\" must be null or a number > 0, got {sat!r}")
    d = data.get("dither")
    dither = None
    if d is not None:
        if d.get("kind") != "linear_chirp":
            raise ValueError(f"gains file: unknown dither kind {d.get('kind')!r}; expected linear_chirp")
        dither = LinearChirp(d["amplitude_v"], d["f0_hz"], d["f1_hz"], d["duration_s"], d.get("t0_s", 0.0))
    return DigitalController(LinearFeedback(gain, reference, offset), float(rate),
                             None if sat is None else float(sat), dither)


def load_controller(path: str | os.PathLike, n: int) -> DigitalController:
    """`controller_from_json` of a file (`ValueError` names the file)."""
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
        return controller_from_json(data, n)
    except (OSError, json.JSONDecodeError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: {e}") from None
