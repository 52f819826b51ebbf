"""The Fisher information of the free parameters under an input, as the fit computes it.

The fit's covariance is `(J^T J)^-1`, with `J` the Jacobian of the residuals
weighted by the noise model's sigmas (`sysid.problem.residuals`, forward mode
through the ODE solver on the sample grid's fixed steps). `DesignSetup` builds that
fit for a log that is not taken yet: the sample grid at the DAQ rate, every
designed channel held (zoh), the outputs with their given noise, the free
parameters at their nominal values (or at each prior draw). `exact_information`
is that Jacobian for given samples, the number the fit will report.

An optimiser needs it for thousands of candidate inputs. The rigs the design runs
on respond linearly to their inputs about rest (the clamped rig: beam deflections
of micrometres to millimetres), and the fit's fixed steps make the simulation a
time-invariant linear map from one sample's state and input to the next, so the
response to any held input is the sum of the responses to one-sample pulses, each
a shift of the first: `J(u)[k] = sum_c sum_j u_c[j] h_c[k - j]`. `pulse_responses`
computes `h` (outputs and their parameter derivatives, per volt, per channel) with
the fit's own Jacobian (`residual_jacobian`: on the clamped rig the exact solution
from sample to sample, `twfbip_jax.integration.exact`), once per channel and prior
draw; the convolution then costs an FFT. Every call of the fit's Jacobian here
(pulses, draws, the final design and the baselines) swaps runtime arrays into one
problem, so the whole design compiles it once. The final design is checked against
`exact_information`: `DesignResult.surrogate_error` in `sysid.design.optimise`.

The baseline is what a user runs without a design: a linear chirp at the same peak
and duration over `baseline_band`, by default the band of the `sweep` scenario
(`twfbip_jax.inputs.scenarios`, 1-50 Hz); the chirp over the modal band itself
(`DesignSetup.modal_chirp`), a far better chirp than that, is reported beside it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from twfbip_jax.analysis.linearize import natural_frequencies_hz
from twfbip_jax.ensembles.distributions import Vary, draw_params
from twfbip_jax.inputs.scenarios import BALANCE_DITHER, BALANCE_RATE_HZ, SCENARIOS, SWEEP_F0_HZ, SWEEP_F1_HZ
from twfbip_jax.inputs.signals import Sampled
from twfbip_jax.physics.constraints import NonNegative, Positive
from twfbip_jax.physics.params import Params
from twfbip_jax.structure.model import Model

from sysid.data.logs import INPUT_COLUMNS, MOTOR_COLUMNS, PIEZO_COLUMNS, Log
from sysid.design.family import Band, chirp, modal_band, tones
from sysid.problem.experiment import Experiment, ExperimentError
from sysid.problem.free import FreeParameters, build_free
from sysid.problem.residuals import Problem, residual_jacobian, residuals_and_jacobian
from sysid.results.identifiability import analyse


class DesignError(ValueError):
    """A design's settings cannot be used; the message names the option or parameter."""


@dataclass(frozen=True, eq=False)
class DesignSetup:
    """The fit of the log to be designed: sample times `t`, designed `channels` and their
    peak `limits`, the modal `band` and the `frequencies` of the tones, the nominal
    `experiment` and its `problem`, the prior `draws` (stacked `Params`, or None) and the
    band of the baseline chirp `baseline_band`."""

    t: Float[np.ndarray, " K"]
    channels: tuple[str, ...]
    limits: Float[np.ndarray, " C"]
    band: Band
    frequencies: Float[np.ndarray, " N"]
    experiment: Experiment
    problem: Problem
    draws: Params | None
    prior: tuple[Vary, ...] = ()
    baseline_band: Band | None = None
    #: "piezo": the channels are the patches' voltages (V1, V2), played open loop; "dither":
    #: the motor dither (Va1, Va2) of the balancing controller, the loop closed in the fit.
    drive: str = "piezo"

    @property
    def free(self) -> FreeParameters:
        return self.problem.free

    @property
    def labels(self) -> list[str]:
        return self.free.labels

    @property
    def outputs(self) -> tuple[str, ...]:
        return self.experiment.log.output_names

    def piezo_samples(self, u: Float[np.ndarray, "C K"]) -> Float[np.ndarray, "K 2"]:
        """The designed channels' samples `(C, K)` as the two columns they drive (the piezo
        columns, or the dither's two motors), the others at 0 V."""
        names = PIEZO_COLUMNS if self.drive == "piezo" else MOTOR_COLUMNS
        return _piezo(self.t, self.channels, u, names)

    def baseline(self) -> Float[np.ndarray, "C K"]:
        """The linear chirp over `baseline_band` at the channels' peak limits."""
        return chirp(self.t, self.baseline_band or self.band, self.limits)

    def modal_chirp(self) -> Float[np.ndarray, "C K"]:
        """The linear chirp over the modal band (the tones' band) at the channels' peak limits."""
        return chirp(self.t, self.band, self.limits)


def setup(
    model: Model, n_modes: int, free: str | Sequence[str], outputs: Sequence[str], noise: Mapping[str, float],
    duration: float, rate: float, limits: Mapping[str, float], *, overrides: Mapping | None = None,
    prior: Sequence[Vary] = (), draws: int = 8, seed: int = 0,
    baseline_band: tuple[float, float] | None = None, scenario: str | None = None,
) -> DesignSetup:
    """The design's fit: `limits` `{channel: peak volts}` of the designed channels, `noise`
    `{output: sigma}` of every output, `prior` the distributions of uncertain parameters
    (`montecarlo --vary`'s), `draws` of them, `baseline_band` `(lo, hi)` [Hz] of the
    baseline chirp (default the `sweep` scenario's; for `balance`, its dither's).

    `scenario="balance"`: the robot balancing under the scenario's digital LQR, the
    designed channels its motor dither (`Va1`, `Va2`, added before the saturation), from
    rest upright, logged at the controller's rate (the pulse responses shift by ticks)."""
    balance = scenario == "balance"
    if scenario not in (None, "balance"):
        raise DesignError(f"--scenario {scenario}: only balance is designed (or none, open loop)")
    if model.rig.can_fall and not balance:
        raise DesignError(f"--rig {model.rig.name}: the robot falls open loop, so its design needs the balancing "
                          "loop (--scenario balance), or design on the clamped rig")
    if balance and not model.rig.can_fall:
        raise DesignError(f"--scenario balance: the {model.rig.name} rig does not balance; use --rig robot")
    if balance and not np.isclose(rate, BALANCE_RATE_HZ):
        raise DesignError(f"--rate {rate:g}: the balance design logs at the controller's {BALANCE_RATE_HZ:g} Hz")
    driven = MOTOR_COLUMNS if balance else PIEZO_COLUMNS
    for name, limit in limits.items():
        if name not in INPUT_COLUMNS:
            raise DesignError(f"--limit {name}: unknown input channel; expected among {', '.join(driven)}")
        if name not in driven:
            raise DesignError(f"--limit {name}: not a designed channel; the {'dither' if balance else 'clamped rig'} "
                              f"is driven by {', '.join(driven)}")
        if not (np.isfinite(limit) and limit >= 0):
            raise DesignError(f"--limit {name}: expected a peak voltage >= 0, got {limit!r}")
    if not limits or not any(v > 0 for v in limits.values()):
        raise DesignError("--limit: no channel may move (give at least one CHANNEL=VOLTS above 0)")
    missing = [o for o in outputs if o not in noise]
    if missing:
        raise DesignError(f"--noise {missing[0]}: not given; the design weighs every output by its noise sigma")
    extra = [o for o in noise if o not in outputs]
    if extra:
        raise DesignError(f"--noise {extra[0]}: not one of the --outputs ({', '.join(outputs)})")
    K = int(round(duration * rate)) + 1
    if K < 3:
        raise DesignError(f"--duration {duration:g} s at --rate {rate:g} Hz gives {K} samples; expected at least 3")
    t = np.arange(K) / rate
    channels = tuple(c for c in driven if c in limits)
    limit = np.array([float(limits[c]) for c in channels])
    params = Params.paper(n_modes).replace(**dict(overrides or {}))
    try:
        band = modal_band(np.asarray(natural_frequencies_hz(params, model)), rate)
    except ValueError as e:
        raise DesignError(f"--rate {rate:g}: {e}") from None
    if balance:
        # The dither's band reaches down to the body's motion, which the motor constants drive.
        band = Band(lo=min(band.lo, BALANCE_DITHER["f0"]), hi=band.hi, modes=band.modes)
    if baseline_band is None:
        baseline_band = (BALANCE_DITHER["f0"], BALANCE_DITHER["f1"]) if balance else (SWEEP_F0_HZ, SWEEP_F1_HZ)
    zeta = float(np.median(np.asarray(params.zeta)))
    frequencies = tones(band, zeta, duration)
    lo, hi = (float(x) for x in baseline_band)
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo < hi <= rate / 2):
        raise DesignError(f"--baseline-band {lo:g},{hi:g}: expected 0 <= LO < HI <= {rate / 2:g} Hz "
                          "(half the --rate)")
    zoh = {c: "zoh" for c in INPUT_COLUMNS}
    piezo = np.zeros((K, 2)) if balance else _piezo(t, channels, chirp(t, band, limit))
    # The fit's problem needs measured values, which the information does not depend on
    # (J^T J is the Jacobian's alone): a placeholder of unit-noise numbers, no simulation.
    placeholder = np.random.default_rng(0).normal(size=(K, len(outputs))) * np.array([noise[o] for o in outputs])
    log = Log(path="design", t=t, piezo=piezo, motor=None,
              outputs={o: placeholder[:, j] for j, o in enumerate(outputs)}, inputs=PIEZO_COLUMNS)
    extra = {}
    if balance:
        controller = SCENARIOS["balance"].controller(params, float(t[-1]))
        dither = Sampled(t, _piezo(t, channels, chirp(t, band, limit), MOTOR_COLUMNS), "zoh")
        extra["motor"] = eqx.tree_at(lambda c: c.dither, controller, dither)
    experiment = Experiment(log, model=model, n_modes=n_modes, overrides=dict(overrides or {}), intersample=zoh,
                            noise=dict(noise), **extra)
    try:
        free_params = build_free(free, [experiment])
    except ValueError as e:
        raise DesignError(str(e)) from None
    if any(e.is_state for e in free_params.elements):
        raise DesignError("--free: initial states (y0.*) are not designed for; the log starts at rest")
    try:
        problem = Problem.build([experiment], free_params, sigmas=[dict(noise)])
    except ExperimentError as e:
        raise DesignError(str(e)) from None
    stacked = None
    if prior:
        try:
            stacked, _ = draw_params(experiment.params, prior, draws, seed)
        except ValueError as e:
            raise DesignError(f"--prior: {e}") from None
    return DesignSetup(t=t, channels=channels, limits=limit, band=band, frequencies=frequencies,
                       experiment=experiment, problem=problem, draws=stacked, prior=tuple(prior),
                       baseline_band=Band(lo=lo, hi=hi, modes=band.modes), drive="dither" if balance else "piezo")


def _piezo(t, channels, u, names=PIEZO_COLUMNS) -> np.ndarray:
    out = np.zeros((t.size, 2))
    for c, name in enumerate(channels):
        out[:, names.index(name)] = u[c]
    return out


def _at(problem: Problem, params: Params, u0, values, drive: str = "piezo") -> Problem:
    """`problem` at other parameter values (the free ones' `u0` with them) and input samples
    (the piezo's, or the dither's), every one a runtime array, so that `residual_jacobian`
    compiles once for all of them."""
    params = jax.tree.map(lambda x: jnp.asarray(x, dtype=float), params)
    samples = ((lambda p: p.experiments[0].piezo.values) if drive == "piezo"
               else (lambda p: p.experiments[0].motor.dither.values))
    return eqx.tree_at(lambda p: (p.experiments[0].params, p.free.u0, samples(p)),
                       problem, (params, jnp.asarray(u0, dtype=float), jnp.asarray(values, dtype=float)))


def response(s: "DesignSetup", u: Float[np.ndarray, "C K"], params: Params | None = None,
             u0=None) -> tuple[Float[np.ndarray, "K m p"], Float[np.ndarray, "K m"]]:
    """The fit's weighted Jacobian `(K, m, p)` and the simulated outputs `(K, m)` for samples `u`
    of the designed channels, at `params` (default the nominal values, `u0` theirs)."""
    params = s.experiment.params if params is None else params
    u0 = s.free.u0 if u0 is None else u0
    p = _at(s.problem, params, u0, s.piezo_samples(u), s.drive)
    _, J, sims = residual_jacobian(jnp.zeros(len(p.free)), p)
    K, m = sims[0].shape
    return np.asarray(J).reshape(K, m, -1), np.asarray(sims[0])


def _unconstrained(free: FreeParameters, params: Params) -> Float[np.ndarray, " p"]:
    """`u0` of the free elements at `params`' values (the fit's coordinates, `z = 0` there)."""
    return np.array([float(e.constraint.to_unconstrained(jnp.asarray(np.asarray(getattr(params, e.name))[e.index])))
                     for e in free.elements])


def _relative(free: FreeParameters, u0) -> tuple[np.ndarray, np.ndarray]:
    """Values and `value / (d value / d z)` at `z = 0` for `u0`: the scaling to relative coordinates."""
    f = eqx.tree_at(lambda x: x.u0, free, jnp.asarray(u0))
    z = jnp.zeros(len(free))
    values = np.asarray(f.values(z))
    dvalues = np.diag(np.asarray(jax.jacfwd(f.values)(z)))
    rel = np.where(values != 0, values, 1.0)
    return values, rel / dvalues


@dataclass(frozen=True, eq=False)
class PulseResponses:
    """Per draw `d`, channel `c`: the output `y` `(D, C, K, m)` and its weighted derivatives
    `J` `(D, C, K, m, p)` for a one-sample pulse of 1 V, with `T` `(D, p)` the scaling of `z`
    to relative coordinates (`d theta / theta`). Draw 0 is the nominal; the prior's follow."""

    y: Float[np.ndarray, "D C K m"]
    J: Float[np.ndarray, "D C K m p"]
    T: Float[np.ndarray, "D p"]

    @property
    def n_prior(self) -> int:
        return self.T.shape[0] - 1


def pulse_responses(s: DesignSetup) -> PulseResponses:
    """The responses to a one-sample pulse on each designed channel, at the nominal values
    and at every prior draw, from the one compiled Jacobian of the fit."""
    free = s.free
    nominal = s.experiment.params
    if s.draws is None:
        params = jax.tree.map(lambda x: jnp.asarray(x)[None], nominal)
    else:
        params = jax.tree.map(lambda a, b: jnp.concatenate([jnp.asarray(a)[None], jnp.asarray(b)]), nominal, s.draws)
    D = jax.tree.leaves(params)[0].shape[0]
    draws = [jax.tree.map(lambda x: np.asarray(x)[d], params) for d in range(D)]
    u0 = np.stack([_unconstrained(free, p) for p in draws])
    T = np.stack([_relative(free, u)[1] for u in u0])
    # A pulse of the channel's full limit (1 V for a channel held at 0), then per volt;
    # one call of the fit's compiled Jacobian per channel and draw.
    amplitude = np.where(s.limits > 0, s.limits, 1.0)
    C, K = len(s.channels), s.t.size
    J, y = [], []
    for d in range(D):
        Jd, yd = [], []
        for c in range(C):
            pulse = np.zeros((C, K))
            pulse[c, 0] = amplitude[c]
            Jc, yc = response(s, pulse, draws[d], u0[d])
            Jd.append(Jc)
            yd.append(yc)
        J.append(Jd)
        y.append(yd)
    J, y = np.array(J), np.array(y)
    if not (np.all(np.isfinite(J)) and np.all(np.isfinite(y))):
        raise DesignError("the response to a pulse is not finite at the nominal values or a prior draw; check "
                          "--set and --prior")
    a = amplitude[None, :, None, None]
    return PulseResponses(y=y / a, J=J / a[..., None], T=T)


def fft_size(K: int) -> int:
    """The FFT length of a linear (not circular) convolution of two length-`K` sequences."""
    return 1 << int(np.ceil(np.log2(2 * K - 1)))


def spectra(h: Float[Array, "... C K X"], n: int) -> Array:
    """`rfft` of pulse responses along time."""
    return jnp.fft.rfft(h, n, axis=-2)


def convolve(u: Float[Array, "C K"], H: Array, n: int, K: int) -> Float[Array, "... K X"]:
    """The response to samples `u` from the pulse responses' spectra `H` `(..., C, n/2+1, X)`."""
    U = jnp.fft.rfft(u, n, axis=-1)  # (C, F)
    Y = jnp.sum(U[:, :, None] * H, axis=-3)
    return jnp.fft.irfft(Y, n, axis=-2)[..., :K, :]


def information_from_jacobian(J: Float[Array, "... K m p"], T: Float[Array, "... p"]) -> Float[Array, "... p p"]:
    """`J^T J` in relative coordinates (`T J^T J T`, `T = theta / (d theta / d z)`)."""
    Jr = J.reshape(J.shape[:-3] + (-1, J.shape[-1])) * T[..., None, :]
    return jnp.einsum("...kp,...kq->...pq", Jr, Jr)


@dataclass(frozen=True)
class Prediction:
    """What the fit of a log with these samples will report at the nominal values: the
    standard errors `stderr` of the free values `values`, the relative information `F`."""

    values: Float[np.ndarray, " p"]
    stderr: Float[np.ndarray, " p"]
    F: Float[np.ndarray, "p p"]

    @property
    def relative(self) -> Float[np.ndarray, " p"]:
        return self.stderr / np.abs(self.values)


def exact_information(s: DesignSetup, u: Float[np.ndarray, "C K"]) -> Prediction:
    """The fit's own Jacobian for samples `u` at the nominal values, and the standard errors
    it gives (`identifiability.analyse` with the noise model's sigmas, as `twfbip fit`)."""
    free = s.free
    z = jnp.zeros(len(free))
    J, _ = response(s, u)
    J = J.reshape(-1, J.shape[-1])
    values, T = _relative(free, free.u0)
    dvalues = np.diag(np.asarray(jax.jacfwd(free.values)(z)))
    log_space = [isinstance(e.constraint, (Positive, NonNegative)) for e in free.elements]
    stderr, *_ = analyse(J, np.zeros(J.shape[0]), J.shape[0], values, dvalues, free.labels, log_space,
                         scale_by_residuals=False)
    Jr = J * T[None, :]
    return Prediction(values=values, stderr=np.asarray(stderr), F=Jr.T @ Jr)
