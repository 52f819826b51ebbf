"""The designed input: a clipped multisine per channel, scaled to its peak limit on the sample grid.

Each designed channel `c` plays, held from sample to sample (zero-order hold, as a
DAQ's output does),

    v_c(t_k) = sum_n a_cn cos(2 pi f_n t_k + phi_cn),   w_c = tanh(kappa_c v_c / max_k |v_c|),
    u_c = g_c L_c w_c / max_k |w_c(t_k)|

with free amplitudes `a` and phases `phi` over a fixed set of tones `f_n`, the
channel's peak limit `L_c`, a gain `g_c` in (0, 1] (1 unless an output limit asks
for less) and a clipping `kappa_c > 0`. The peak is taken on the samples
themselves, the values the DAQ plays, so no sample exceeds `L_c`: `w / max|w|` is
at most 1 in floating point and `L_c` times it at most `L_c`, and a limit of 0
leaves the channel at exactly 0.

Why the clipping: under a peak limit a multisine's power is bounded by its crest
factor, and a tone at a mode carries the most information per volt of peak as a
square wave (its fundamental is `4/pi` of the peak). `kappa` near 0 is the plain
multisine; a large `kappa` tends to the binary signal `L sign(v)`. The optimiser
chooses it (it starts plain, `kappa` about 0.05).

The tones are where the information is. A damping ratio is seen in the response
within about `zeta f` of its mode's frequency, so each linearised modal frequency
(`twfbip_jax.natural_frequencies_hz`) gets a cluster of tones that far apart (at
least a quarter of the log's frequency resolution `1 / T`); log-spaced tones over
the band (half the lowest to 1.5 times the highest modal frequency) carry the
gains. The baseline the design is compared with is a linear chirp (`chirp`) at the
same peak limit and duration, by default over the `sweep` scenario's band
(`information.DesignSetup.baseline`, docs/design.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

#: Offsets of a modal cluster, in units of its spacing.
CLUSTER = (-2.0, -1.0, 0.0, 1.0, 2.0)
BAND_TONES = 8
BAND_BELOW, BAND_ABOVE = 0.5, 1.5  # the band: from 0.5 x the lowest to 1.5 x the highest modal frequency
NYQUIST_FRACTION = 0.4  # no tone above 0.4 x the sample rate


@dataclass(frozen=True)
class Band:
    """The frequencies the modes need: `lo`, `hi` [Hz] and the modal frequencies `modes` [Hz]."""

    lo: float
    hi: float
    modes: tuple[float, ...]


def modal_band(frequencies_hz: Float[np.ndarray, " m"], rate: float) -> Band:
    """The band around the finite, positive modal frequencies, below `NYQUIST_FRACTION x rate`."""
    f = np.asarray(frequencies_hz, dtype=float)
    f = np.unique(np.round(f[np.isfinite(f) & (f > 0)], 9))
    top = NYQUIST_FRACTION * rate
    f = f[f < top]
    if f.size == 0:
        raise ValueError(f"no modal frequency below {top:g} Hz (0.4 x the sample rate {rate:g} Hz); raise --rate")
    return Band(lo=float(BAND_BELOW * f[0]), hi=float(min(BAND_ABOVE * f[-1], top)), modes=tuple(float(x) for x in f))


def tones(band: Band, zeta: float, duration: float) -> Float[np.ndarray, " N"]:
    """The tone set: a cluster around each modal frequency, log-spaced tones over the band."""
    out = list(np.geomspace(band.lo, band.hi, BAND_TONES))
    for f in band.modes:
        spacing = max(zeta * f, 0.25 / duration)
        out += [f + k * spacing for k in CLUSTER]
    out = np.unique(np.round(np.asarray(out), 9))
    return out[(out > 0) & (out <= band.hi)]


class Multisine(eqx.Module):
    """Free amplitudes `a` `(C, N)` and phases `phi` `(C, N)` of each channel's tones, the
    unconstrained gains `g` `(C,)` (`sigmoid`, so each channel's gain lies in (0, 1)) and
    clippings `k` `(C,)` (`kappa = softplus(k)`)."""

    a: Float[Array, "C N"]
    phi: Float[Array, "C N"]
    g: Float[Array, " C"]
    k: Float[Array, " C"]

    @classmethod
    def random(cls, key, channels: int, n_tones: int) -> "Multisine":
        ka, kp = jax.random.split(key)
        return cls(a=jax.random.uniform(ka, (channels, n_tones), minval=0.5, maxval=1.0),
                   phi=jax.random.uniform(kp, (channels, n_tones), maxval=2 * jnp.pi),
                   g=jnp.full(channels, 8.0), k=jnp.full(channels, -3.0))


def unit_waveforms(design: Multisine, frequencies: Float[Array, " N"], t: Float[Array, " K"]) -> Float[Array, "C K"]:
    """`v_c(t_k)` before scaling."""
    arg = 2 * jnp.pi * frequencies[None, :, None] * t[None, None, :] + design.phi[:, :, None]
    return jnp.sum(design.a[:, :, None] * jnp.cos(arg), axis=1)


def samples(design: Multisine, frequencies: Float[Array, " N"], t: Float[Array, " K"],
            limits: Float[Array, " C"], gains: bool) -> Float[Array, "C K"]:
    """The played samples `u_c(t_k)`: each channel's peak on the grid is `g_c L_c` (`L_c` if not `gains`)."""
    tiny = jnp.finfo(float).tiny
    v = unit_waveforms(design, frequencies, t)
    v = v / jnp.maximum(jnp.max(jnp.abs(v), axis=1, keepdims=True), tiny)
    w = jnp.tanh(jax.nn.softplus(design.k)[:, None] * v)
    peak = jnp.max(jnp.abs(w), axis=1, keepdims=True)
    scale = limits[:, None] * (jax.nn.sigmoid(design.g)[:, None] if gains else 1.0)
    # The peak sample is set to exactly +-1 (XLA may divide by multiplying with the reciprocal).
    x = jnp.where(jnp.abs(w) == peak, jnp.sign(w), w / jnp.maximum(peak, tiny))
    u = scale * x
    return jnp.where(limits[:, None] > 0, u, 0.0)


def held(u: Float[np.ndarray, "C K"], limits: Float[np.ndarray, " C"]) -> Float[np.ndarray, "C K"]:
    """The samples as written: clipped to the limits (a no-op for `samples`' output; the
    guarantee does not rest on the arithmetic above alone)."""
    lim = np.asarray(limits, dtype=float)[:, None]
    return np.clip(np.asarray(u, dtype=float), -lim, lim)


def chirp(t: Float[np.ndarray, " K"], band: Band, limits: Float[np.ndarray, " C"]) -> Float[np.ndarray, "C K"]:
    """The baseline: `L_c sin(2 pi (f_lo t + (f_hi - f_lo) t^2 / 2T))` on every channel (a chirp pair)."""
    t = np.asarray(t, dtype=float)
    T = t[-1] - t[0]
    tau = t - t[0]
    wave = np.sin(2 * np.pi * (band.lo * tau + (band.hi - band.lo) * tau**2 / (2 * T)))
    return np.asarray(limits, dtype=float)[:, None] * wave[None, :]
