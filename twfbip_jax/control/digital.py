"""Digital control and held inputs: values that change only at ticks, and the solver told where.

A digital controller samples the state at its ticks `t_k = t0 + k / rate`, computes
a motor voltage and holds it until the next tick (zero-order hold). Two pieces:

- Held inputs are `signals.Sampled` with the `zoh` kind (right-continuous: the value
  of tick k applies on `[t_k, t_{k+1})`), their ticks its `jump_times`. `integrate`
  hands them to diffrax's `ClipStepSizeController`, so no step straddles a jump: the
  solver restarts at every tick instead of smearing the discontinuity, and the
  value on each side is exact. This is how a logged, held voltage is replayed.
- `DigitalController` and `simulate_digital`: the held voltage depends on the state
  at the tick, so it cannot be a signal known before the run. The loop is
  integrated tick to tick (`lax.scan` over ticks, one `diffeqsolve` per tick with
  the tick's voltage constant); the carry is the state and the travel integral
  (the encoders' one nonholonomic quantity, `simulate._with_travel`). That is a pure function of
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

from twfbip_jax.eom.dynamics import System
from twfbip_jax.files import write_json
from twfbip_jax.integration.fixed_steps import StepToJumps
from twfbip_jax.control.gains import policy_from_json, policy_to_json
from twfbip_jax.structure.model import Model
from twfbip_jax.integration.options import SolverOptions
from twfbip_jax.physics.params import Params
from twfbip_jax.inputs.policies import MOTOR_INPUTS, AbstractPolicy, GivenVoltages, LinearFeedback
from twfbip_jax.inputs.signals import AbstractSignal, LinearChirp, Step, Zero, join_jump_times
from twfbip_jax.integration.simulate import Simulation, _outputs, _state_norm, _with_travel
from twfbip_jax.structure.state import reduce_state


# `Model.linear_solve` of the vmapped solves here (shooting segments, closed-loop Jacobians).
# Seen in a shooting test (gdb, jaxlib 0.10.2, OPENBLAS_NUM_THREADS=1): both of XLA's CPU
# threads inside jaxlib's batched LAPACK trsm (`ParallelBatchMap`), each waiting on a
# BlockingCounter for sub-tasks queued on the same two-thread pool: no thread left to run
# them. OpenBLAS's threads were idle, so its pool is not the cause. The pure-XLA Cholesky
# issues no LAPACK call at all.
BATCHED_LINEAR_SOLVE = "loop"


def batched_model(model: Model) -> Model:
    """`model` with `BATCHED_LINEAR_SOLVE` in place of LAPACK (other choices kept)."""
    return dataclasses.replace(model, linear_solve=BATCHED_LINEAR_SOLVE) if model.linear_solve == "lapack" else model


def integrate(
    system: System, options: SolverOptions, y0_r: Float[Array, " R"], ts: Float[Array, " K"], t1,
    travel0=0.0,
) -> tuple[tuple[Float[Array, "K R"], Float[Array, " K"]], tuple[Float[Array, " R"], Float[Array, ""]], Array]:
    """States and travel at `ts` (from `ts[0]`) and at `t1`, stepping exactly to the inputs' jumps.

    No fall event: a segment or a tick is short, and a state that tips over still
    integrates (the fit sees a large residual and steps back). Returns
    `((ys, travel), (y(t1), travel(t1)), ok)`; failed solves give NaN, so the caller's
    residuals mark them. The step-size controller is `simulate`'s (`_state_norm`:
    the travel has no say; `ClipStepSizeController` at `join_jump_times` of the inputs),
    or fixed steps at `options.step_ts` (times from `ts[0]`, ending at `t1 - ts[0]`).
    """
    if options.step_ts is not None:
        # Fixed steps (`options.step_grid`, from `ts[0]`): the grid holds the inputs' jumps itself.
        controller, dt0 = StepToJumps(ts=jnp.asarray(options.step_ts, dtype=float) + ts[0]), None
    else:
        pid = diffrax.PIDController(rtol=options.rtol, atol=options.atol, norm=_state_norm)
        jumps = join_jump_times(system.piezo, system.motor)
        controller = pid if jumps is None else diffrax.ClipStepSizeController(pid, jump_ts=jumps)
        dt0 = options.dt0
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_with_travel), options.solver, t0=ts[0], t1=t1, dt0=dt0,
        y0=(y0_r, jnp.asarray(travel0, dtype=float)), args=system,
        saveat=diffrax.SaveAt(ts=ts, t1=True), stepsize_controller=controller,
        max_steps=options.max_steps, adjoint=options.adjoint, throw=False,
    )
    ok = sol.result == diffrax.RESULTS.successful
    ys, travel = sol.ys
    nan = lambda a: jnp.where(ok, a, jnp.nan)
    return (nan(ys[:-1]), nan(travel[:-1])), (nan(ys[-1]), nan(travel[-1])), ok


def simulation_at(system: System, q0, ts, ys, travel, n_steps=0) -> Simulation:
    """A `Simulation` of states `ys` and travel at `ts` (outputs evaluated with `system`'s inputs;
    `q0`: the full coordinates the encoders count from)."""
    valid = jnp.all(jnp.isfinite(ys), axis=-1) & jnp.isfinite(travel)
    out = jax.vmap(lambda t, y, s, v: _outputs(system, q0, t, y, s, v))(
        ts, jnp.where(valid[:, None], ys, 0.0), jnp.where(valid, travel, 0.0), valid)
    return Simulation(t=ts, valid=valid, fell=jnp.asarray(False), t_fall=jnp.asarray(jnp.inf),
                      n_steps=jnp.asarray(n_steps), **out)


class DigitalController(eqx.Module):
    """State feedback evaluated at `rate` [Hz] and held: `V = sat(law(t_k, y_k) + dither(t_k))`.

    `law`: a motor policy evaluated on the state at the tick, usually the LQR's
    `LinearFeedback` on the motors (`control.lqr_controller`), whose `limits` are the
    saturation: the dither enters before it, as an extra offset. `dither`: an
    additive excitation signal [V] (None: none). A law that drives the patches too
    is refused: only the motor voltages are held.
    """

    law: AbstractPolicy
    rate: float
    dither: AbstractSignal | None = None
    #: Samples of the output grid per tick, once bound to a grid (`bind`): static structure.
    samples_per_tick: int | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        if isinstance(self.rate, (int, float)) and not (math.isfinite(self.rate) and self.rate > 0):
            raise ValueError(f"controller rate must be a finite number of Hz > 0, got {self.rate!r}")
        if isinstance(self.law, LinearFeedback) and self.law.inputs != MOTOR_INPUTS:
            raise ValueError(f"a digital controller holds the motor voltages {MOTOR_INPUTS}; this law drives "
                             f"{self.law.inputs}")

    def bind(self, ts) -> "DigitalController":
        """This controller on the uniform sample grid `ts` (checked: a whole number of samples per tick)."""
        return dataclasses.replace(self, samples_per_tick=samples_per_tick(ts, float(self.rate)))

    @property
    def saturation(self) -> Float[Array, "2"] | None:
        """The law's voltage limits [V] (None for a law without)."""
        return self.law.limits if isinstance(self.law, LinearFeedback) else None

    def voltage(self, t, q, q_dot, params: Params) -> Float[Array, "2"]:
        if self.dither is None:
            return self.law(t, q, q_dot, params)
        if isinstance(self.law, LinearFeedback):  # the dither before the saturation
            law = eqx.tree_at(lambda f: f.offset, self.law, self.law.offset + self.dither(t))
            return law(t, q, q_dot, params)
        return self.law(t, q, q_dot, params) + self.dither(t)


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
    q0 = E @ y0_r[:k]
    m, K = controller.samples_per_tick, ts.shape[0]
    n_ticks = -(-K // m)
    dt = (ts[-1] - ts[0]) / (K - 1)
    grid = (ts[0] + jnp.arange(n_ticks * m) * dt).reshape(n_ticks, m)
    period = m * dt

    def tick(carry, times):
        y, travel = carry
        t_k = times[0]
        v = controller.voltage(t_k, E @ y[:k], E @ y[k:], params)
        system = eqx.tree_at(lambda s: s.motor, base, GivenVoltages(Step(v, t0=-jnp.inf)))
        (ys, tr), end, _ = integrate(system, options, y, times, t_k + period, travel)
        return end, simulation_at(system, q0, times, ys, tr)

    _, sims = jax.lax.scan(tick, (y0_r, jnp.zeros(())), grid)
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


# --- gains.json (the format of `gains.py`, with `rate_hz` and `dither`) ----------------------


def _dither_to_json(dither) -> dict | None:
    if dither is None:
        return None
    if isinstance(dither, LinearChirp):
        return {"kind": "linear_chirp", "amplitude_v": np.asarray(dither.amplitude).tolist(),
                "f0_hz": float(dither.f0), "f1_hz": float(dither.f1), "duration_s": float(dither.duration),
                "t0_s": float(dither.t0)}
    raise ValueError(f"gains file: cannot write a dither of type {type(dither).__name__} (only a linear chirp)")


def controller_to_json(controller: DigitalController, n: int) -> dict:
    """The `gains.json` document of a digital controller: `gains.policy_to_json` of its law
    (a `LinearFeedback`) with its `rate_hz` and `dither` (docs/shooting.md)."""
    law = controller.law
    if not isinstance(law, LinearFeedback):
        raise ValueError(f"gains file: the law must be a LinearFeedback, got {type(law).__name__}")
    return policy_to_json(law, n, rate_hz=float(controller.rate), dither=_dither_to_json(controller.dither))


def save_controller(path: str | os.PathLike, controller: DigitalController, n: int) -> None:
    """Write `controller_to_json` atomically."""
    write_json(path, controller_to_json(controller, n))


def controller_from_json(data: dict, n: int) -> DigitalController:
    """A `DigitalController` from a `gains.json` document for `n` modes (`ValueError` names the field).

    The law is `gains.policy_from_json`'s; the file must give a `rate_hz` (a continuous
    law, `rate_hz: null`, is no digital controller).
    """
    law = policy_from_json(data, n)
    rate = data.get("rate_hz")
    if rate is None:
        raise ValueError("gains file: \"rate_hz\" is null (a continuous-time law, e.g. from twfbip control lqr); a "
                         "digital controller needs its sample rate in Hz")
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"gains file: \"rate_hz\" must be a number > 0, got {rate!r}")
    d = data.get("dither")
    dither = None
    if d is not None:
        if not isinstance(d, dict) or d.get("kind") != "linear_chirp":
            raise ValueError(f"gains file: unknown dither {d!r}; expected kind linear_chirp")
        try:
            dither = LinearChirp(d["amplitude_v"], d["f0_hz"], d["f1_hz"], d["duration_s"], d.get("t0_s", 0.0))
        except (KeyError, TypeError) as e:
            raise ValueError(f"gains file: dither: missing or bad field {e}") from None
    return DigitalController(law, float(rate), dither)


def load_controller(path: str | os.PathLike, n: int) -> DigitalController:
    """`controller_from_json` of a file (`ValueError` names the file)."""
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
        return controller_from_json(data, n)
    except (OSError, json.JSONDecodeError, ValueError) as e:
        raise ValueError(f"{path}: {e}") from None
