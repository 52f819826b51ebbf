"""Digital control and held inputs: values that change only at ticks, and the solver told where.

A digital controller samples the state at its ticks `t_k = k / rate`, computes a
motor voltage and holds it until the next tick (zero-order hold). Two pieces:

- Held inputs are `signals.Sampled` with the `zoh` kind (right-continuous: the value
  of tick k applies on `[t_k, t_{k+1})`), their ticks its `jump_times`. `simulate`
  hands them to diffrax's `ClipStepSizeController`, so no step straddles a jump: the
  solver restarts at every tick instead of smearing the discontinuity, and the
  value on each side is exact. This is how a logged, held voltage is replayed.
- `DigitalController`: the held voltage depends on the state at the tick, so it
  cannot be a signal known before the run. It is a sampled motor policy
  (`policies.AbstractPolicy.sample`): the held voltage rides in the ODE state, the
  ticks are jump times, and at the start of the step after each tick the solver
  takes a new sample from the state there (`integration.resampled`). One
  `diffeqsolve` integrates the closed loop, as any other run: a pure function of
  arrays that composes with `vmap` and with forward- and reverse-mode derivatives.

Output convention (both): the sample at a tick shows the voltage applied from that
tick on, as a controller's log writes "the voltage applied" at that time.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from twfbip_jax.files import write_json
from twfbip_jax.control.gains import policy_from_json, policy_to_json
from twfbip_jax.structure.model import Model
from twfbip_jax.integration.options import SolverOptions
from twfbip_jax.integration.simulate import Simulation, simulate
from twfbip_jax.physics.params import Params
from twfbip_jax.inputs.policies import MOTOR_INPUTS, AbstractPolicy, LinearFeedback
from twfbip_jax.inputs.signals import AbstractSignal, LinearChirp


class HeldVoltages(AbstractPolicy):
    """Motor voltages held constant: what a digital controller applies between two ticks."""

    voltage: Float[Array, "2"]

    def __call__(self, t, q, q_dot, params):
        return self.voltage


class DigitalController(AbstractPolicy):
    """State feedback evaluated at `rate` [Hz] and held: `V = sat(law(t_k, y_k) + dither(t_k))`.

    `law`: a motor policy evaluated on the state at the tick, usually the LQR's
    `LinearFeedback` on the motors (`control.lqr_controller`), whose `limits` are the
    saturation: the dither enters before it, as an extra offset. `dither`: an
    additive excitation signal [V] (None: none). A law that drives the patches too
    is refused: only the motor voltages are held. `ticks` [s]: the tick times of a
    run, placed on its samples by `bind` (`simulate` does it).

    As a sampled policy, it holds `(voltage, tick index)` between ticks (`sample`).
    """

    law: AbstractPolicy
    rate: float
    dither: AbstractSignal | None = None
    ticks: Float[Array, " T"] | None = None
    feedback: ClassVar[bool] = True
    holds_samples: ClassVar[bool] = True

    def __check_init__(self):
        if isinstance(self.rate, (int, float)) and not (math.isfinite(self.rate) and self.rate > 0):
            raise ValueError(f"controller rate must be a finite number of Hz > 0, got {self.rate!r}")
        if isinstance(self.law, LinearFeedback) and self.law.inputs != MOTOR_INPUTS:
            raise ValueError(f"a digital controller holds the motor voltages {MOTOR_INPUTS}; this law drives "
                             f"{self.law.inputs}")

    def bind(self, ts, t1=None) -> "DigitalController":
        """This controller on the uniform sample grid `ts` from 0, to `t1` (default `ts[-1]`):
        a whole number of samples per tick (checked), and the ticks at those samples, so
        that a sample at a tick is the tick. Under tracing a bound controller is kept."""
        if isinstance(ts, jax.core.Tracer) or isinstance(t1, jax.core.Tracer):
            if self.ticks is None:
                raise ValueError("a digital controller needs concrete sample times to place its ticks: "
                                 "bind(ts) it before tracing")
            return self
        ts = np.asarray(ts, dtype=float)
        if ts.ndim != 1 or ts.size < 2 or abs(ts[0]) > 1e-12:
            raise ValueError("a digital controller's first tick is at t = 0: its samples must start there")
        m = samples_per_tick(ts, float(self.rate))
        ticks = ts[::m]
        t_end = ts[-1] if t1 is None else max(float(t1), ts[-1])
        # Past the last sample (a run to t1 beyond it) the ticks go on at the rate.
        n_more = max(int(math.ceil((t_end - ticks[-1]) * float(self.rate) - 1e-9)) - 1, 0)
        ticks = np.concatenate([ticks, ticks[-1] + np.arange(1, n_more + 1) / float(self.rate)])
        return dataclasses.replace(self, ticks=jnp.asarray(ticks))

    @property
    def saturation(self) -> Float[Array, "2"] | None:
        """The law's voltage limits [V] (None for a law without)."""
        return self.law.limits if isinstance(self.law, LinearFeedback) else None

    def voltage(self, t, q, q_dot, params: Params) -> Float[Array, "2"]:
        """The voltage a tick at `t` holds for the state `(q, q_dot)`."""
        if self.dither is None:
            return self.law(t, q, q_dot, params)
        if isinstance(self.law, LinearFeedback):  # the dither before the saturation
            law = eqx.tree_at(lambda f: f.offset, self.law, self.law.offset + self.dither(t))
            return law(t, q, q_dot, params)
        return self.law(t, q, q_dot, params) + self.dither(t)

    def __call__(self, t, q, q_dot, params):
        return self.voltage(t, q, q_dot, params)

    def jump_times(self):
        if self.ticks is None:
            raise ValueError("a digital controller has no ticks until it is bound to a run's samples (bind)")
        return self.ticks[1:]

    def sample(self, t, held, q, q_dot, params):
        # The tick at or before t: the step after a tick starts just past it.
        k = jnp.maximum(jnp.searchsorted(self.ticks, t, side="right") - 1, 0)
        tick = k.astype(float)
        fresh = self.voltage(self.ticks[k], q, q_dot, params)
        if held is None:
            return fresh, tick
        voltage, held_tick = held
        new = tick > held_tick + 0.5
        return jnp.where(new, fresh, voltage), jnp.where(new, tick, held_tick)

    def holding(self, held):
        return HeldVoltages(held[0])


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


def simulate_digital(
    params: Params, piezo, controller: DigitalController, *, model: Model = Model(),
    options: SolverOptions = SolverOptions(), ts, y0=None,
) -> Simulation:
    """`simulate` of the closed loop with `controller`, sampled at `ts`, without raising on a failed solve.

    `ts`: uniform sample times from 0 with a whole number of samples per tick
    (`samples_per_tick`); the first tick is at `ts[0] = 0`. `y0`: full initial state
    (default rest). `motor_voltage` is the held voltage; a failed solve shows as
    `valid` False, a fall as `fell` (with `options.tilt_limit`).
    """
    return simulate(params, piezo, controller, model=model, options=options, ts=ts, y0=y0, check=False)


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
