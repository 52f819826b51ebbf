"""Voltage signals `V(t)`, one voltage per channel pair, as pytrees.

Every signal maps a time to a `(2,)` array `(V_1, V_2)` in volts. Amplitudes are
arrays, so signals can be batched with `vmap` and differentiated. A signal that
jumps says where (`jump_times`), so that `simulate` steps exactly to each jump
instead of letting the adaptive solver hunt for it (an exact step, never a
smoothed one). `Sampled` is the one reader of logged samples, for `twfbip
simulate` and `sysid` alike, with an intersample behaviour per channel as
MATLAB's `iddata.InterSample`: `zoh`, `foh` or `pchip`, and `spline` for smooth inputs.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float


def _pair(x) -> Float[Array, "2"]:
    x = jnp.asarray(x, dtype=float)
    return jnp.broadcast_to(x, (2,)) if x.ndim == 0 else x


class AbstractSignal(eqx.Module):
    """A voltage pair as a function of time."""

    @abc.abstractmethod
    def __call__(self, t: Float[Array, ""]) -> Float[Array, "2"]:
        ...

    def __add__(self, other: "AbstractSignal") -> "SumSignal":
        return SumSignal((self, other))

    def jump_times(self) -> Float[Array, " J"] | None:
        """Times [s] where the signal jumps (or its slope does); None for a smooth signal."""
        return None


class Zero(AbstractSignal):
    """No voltage."""

    def __call__(self, t):
        return jnp.zeros(2) * t


class Step(AbstractSignal):
    """`amplitude * H(t - t0)` (H(0) = 1: a step at t0 = 0 is on from the start)."""

    amplitude: Float[Array, "2"]
    t0: Float[Array, ""]

    def __init__(self, amplitude, t0=0.0):
        self.amplitude = _pair(amplitude)
        self.t0 = jnp.asarray(t0, dtype=float)

    def __call__(self, t):
        return jnp.where(t >= self.t0, self.amplitude, 0.0)

    def jump_times(self):
        return jnp.atleast_1d(self.t0)


class Ramp(AbstractSignal):
    """`amplitude * clip((t - t0) / duration, 0, 1)`: a ramp from 0 at t0 that holds at `amplitude`."""

    amplitude: Float[Array, "2"]
    t0: Float[Array, ""]
    duration: Float[Array, ""]

    def __init__(self, amplitude, t0=0.0, duration=1.0):
        self.amplitude = _pair(amplitude)
        self.t0, self.duration = (jnp.asarray(v, dtype=float) for v in (t0, duration))

    def __call__(self, t):
        return self.amplitude * jnp.clip((t - self.t0) / self.duration, 0.0, 1.0)

    def jump_times(self):
        return jnp.stack([self.t0, self.t0 + self.duration])  # the slope's kinks


class _AbstractChirp(AbstractSignal):
    """A sweep from `f0` to `f1` [Hz] over `duration` T [s] starting at `t0`; zero outside."""

    amplitude: Float[Array, "2"]
    f0: Float[Array, ""]
    f1: Float[Array, ""]
    duration: Float[Array, ""]
    t0: Float[Array, ""]

    def __init__(self, amplitude, f0, f1, duration, t0=0.0):
        self.amplitude = _pair(amplitude)
        self.f0, self.f1, self.duration, self.t0 = (jnp.asarray(v, dtype=float) for v in (f0, f1, duration, t0))

    @abc.abstractmethod
    def phase(self, tau):
        """Phase [rad] at `tau = t - t0` in [0, T]."""

    def __call__(self, t):
        tau = t - self.t0
        on = (tau >= 0) & (tau <= self.duration)
        return jnp.where(on, self.amplitude * jnp.sin(self.phase(tau)), 0.0)

    def jump_times(self):
        # The slope jumps where the sweep starts, the value where it stops mid-cycle.
        return jnp.stack([self.t0, self.t0 + self.duration])


class LinearChirp(_AbstractChirp):
    """`amplitude sin(2 pi (f0 tau + (f1 - f0) tau^2 / (2 T)))`: frequency rising linearly."""

    def phase(self, tau):
        return 2 * jnp.pi * (self.f0 * tau + (self.f1 - self.f0) * tau**2 / (2 * self.duration))


#: Intersample behaviours of a sampled channel (MATLAB's `iddata.InterSample`):
#: `zoh` holds sample k on [t_k, t_k+1); `foh` joins samples by straight lines;
#: `pchip` is the shape-preserving cubic (Fritsch-Carlson): C1, no overshoot at
#: steps, and about half the adaptive ODE steps of `foh`, whose kink at every
#: sample makes the solver shorten its step there; `spline` is the C2 cubic
#: spline, for a smooth input sampled coarsely (a chirp at under ten samples per
#: period of its top frequency): its error falls as `h^4`, where pchip's slopes,
#: zero at every extremum, leave an error of order `h^2` there (BENCHMARKS.md,
#: "Intersample reading of a coarsely sampled chirp"). Both are cubics between samples.
INTERSAMPLE = ("zoh", "foh", "pchip", "spline")
#: The kinds whose samples carry slopes (a cubic Hermite between samples).
HERMITE = ("pchip", "spline")
_ALIASES = {"linear": "foh"}  # the former name of the first-order hold


def intersample_kind(kind: str) -> str:
    """A checked intersample name (`linear` reads as `foh`); ValueError names the valid ones."""
    kind = _ALIASES.get(kind, kind)
    if kind not in INTERSAMPLE:
        raise ValueError(f"unknown intersample behaviour {kind!r}; expected one of {', '.join(INTERSAMPLE)}")
    return kind


def pchip_slopes(t: Float[np.ndarray, " K"], v: Float[np.ndarray, "K m"]) -> Float[np.ndarray, "K m"]:
    """Fritsch-Carlson slopes: weighted harmonic mean of the secants, zero at extrema."""
    h = np.diff(t)[:, None]
    d = np.diff(v, axis=0) / h
    m = np.zeros_like(v)
    if v.shape[0] > 2:
        w1 = 2 * h[1:] + h[:-1]
        w2 = h[1:] + 2 * h[:-1]
        same_sign = d[:-1] * d[1:] > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            harmonic = (w1 + w2) / (w1 / d[:-1] + w2 / d[1:])
        m[1:-1] = np.where(same_sign, harmonic, 0.0)
    m[0], m[-1] = d[0], d[-1]
    return m


def _end_slope(t: Float[np.ndarray, " 4"], v: Float[np.ndarray, "4 m"]) -> Float[np.ndarray, " m"]:
    """The slope at `t[0]` of the cubic through four samples (exact for a cubic)."""
    w = np.empty(t.size)
    for j in range(t.size):
        others = [t[i] for i in range(t.size) if i != j]
        if j == 0:
            w[j] = sum(1.0 / (t[0] - o) for o in others)
        else:
            w[j] = np.prod([t[0] - o for o in others if o != t[0]]) / np.prod([t[j] - o for o in others])
    return w @ v


def spline_slopes(t: Float[np.ndarray, " K"], v: Float[np.ndarray, "K m"]) -> Float[np.ndarray, "K m"]:
    """Slopes of the C2 cubic spline through the samples, its end slopes those of the cubic
    through the four end samples (so that a cubic is reproduced exactly); pchip's below four samples.

    The continuity of the second derivative at each interior sample gives the tridiagonal
    system `h_k m_(k-1) + 2 (h_(k-1) + h_k) m_k + h_(k-1) m_(k+1) = 3 (h_k d_(k-1) + h_(k-1) d_k)`
    (`h` the intervals, `d` the secants), solved by elimination in one sweep each way.
    """
    K = v.shape[0]
    if K < 4:
        return pchip_slopes(t, v)
    h = np.diff(t)[:, None]
    d = np.diff(v, axis=0) / h
    m = np.zeros_like(v)
    m[0] = _end_slope(t[:4], v[:4])
    m[-1] = _end_slope(t[::-1][:4], v[::-1][:4])
    # Interior unknowns m_1 .. m_(K-2): sub, diag, super diagonals and right side.
    sub, sup = h[1:], h[:-1]
    diag = 2.0 * (h[:-1] + h[1:])
    rhs = 3.0 * (h[1:] * d[:-1] + h[:-1] * d[1:])
    rhs[0] -= sub[0] * m[0]
    rhs[-1] -= sup[-1] * m[-1]
    # Python floats: a sweep over 1e5 samples in a tenth of a second, where numpy's per-element
    # indexing takes ten times that.
    sub_l, sup_l, diag_l = sub[:, 0].tolist(), sup[:, 0].tolist(), diag[:, 0].tolist()
    for j in range(v.shape[1]):
        b = rhs[:, j].tolist()
        c, r = [0.0] * len(b), [0.0] * len(b)
        c[0], r[0] = sup_l[0] / diag_l[0], b[0] / diag_l[0]
        for i in range(1, len(b)):
            denom = diag_l[i] - sub_l[i] * c[i - 1]
            c[i], r[i] = sup_l[i] / denom, (b[i] - sub_l[i] * r[i - 1]) / denom
        for i in range(len(b) - 2, -1, -1):
            r[i] -= c[i] * r[i + 1]
        m[1:-1, j] = r
    return m


def intersample_slopes(t: Float[np.ndarray, " K"], v: Float[np.ndarray, "K 2"],
                       kinds: tuple[str, str]) -> Float[np.ndarray, "K 2"]:
    """Each channel's slopes at the samples for its kind (zero for `zoh` and `foh`)."""
    slopes = np.zeros_like(v)
    for j, kind in enumerate(kinds):
        if kind == "pchip":
            slopes[:, j] = pchip_slopes(t, v[:, j:j + 1])[:, 0]
        elif kind == "spline":
            slopes[:, j] = spline_slopes(t, v[:, j:j + 1])[:, 0]
    return slopes


def uniform_samples(ts: Float[np.ndarray, " K"]) -> bool:
    """Whether concrete sample times increase in equal steps (to 1e-9 of the step)."""
    h = np.diff(np.asarray(ts, dtype=float))
    return h.size > 0 and bool(np.all(h > 0) and np.all(np.abs(h - h.mean()) <= 1e-9 * h.mean()))


class Sampled(AbstractSignal):
    """Logged samples `(t_k, v_k)` read between samples as each channel's `kind` says.

    `ts` `(K,)` strictly increasing [s]; `values` `(K, 2)` [V] (a `(K,)` array
    drives both channels); `kind`: one of `INTERSAMPLE` for both channels, or a
    pair (default `foh`). Outside the log the end values are held. A `zoh`
    channel reports every sample time after the first as a jump.
    """

    ts: Float[Array, " K"]
    values: Float[Array, "K 2"]
    slopes: Float[Array, "K 2"]
    kinds: tuple[str, str] = eqx.field(static=True)
    uniform: bool = eqx.field(static=True)

    def __init__(self, ts, values, kind: str | tuple[str, str] = "foh"):
        kinds = (kind, kind) if isinstance(kind, str) else tuple(kind)
        if len(kinds) != 2:
            raise ValueError(f"sampled signal: kind must be one name or a pair, got {kind!r}")
        self.kinds = tuple(intersample_kind(k) for k in kinds)
        if isinstance(ts, jax.core.Tracer) or isinstance(values, jax.core.Tracer):
            # Checked where the concrete arrays came in; slopes only for linear kinds.
            if set(self.kinds) & set(HERMITE):
                raise ValueError("sampled signal: pchip and spline slopes need concrete samples")
            self.ts, self.values, self.slopes, self.uniform = ts, values, jnp.zeros_like(values), False
            return
        ts_np, v_np = np.asarray(ts, dtype=float), np.asarray(values, dtype=float)
        if ts_np.ndim != 1 or ts_np.size < 2:
            raise ValueError(f"sampled signal: ts must be 1-D with at least 2 samples, got shape {ts_np.shape}")
        if v_np.ndim == 1:
            v_np = np.stack([v_np, v_np], axis=1)
        if v_np.shape != (ts_np.size, 2):
            raise ValueError(f"sampled signal: values must have shape ({ts_np.size}, 2), got {v_np.shape}")
        steps = np.diff(ts_np)
        if not np.all(steps > 0):
            raise ValueError("sampled signal: ts must be strictly increasing")
        if not np.all(np.isfinite(v_np)):
            raise ValueError("sampled signal: values must be finite")
        slopes = intersample_slopes(ts_np, v_np, self.kinds)
        # A uniform log finds its interval by arithmetic instead of a search.
        self.uniform = uniform_samples(ts_np)
        self.ts, self.values, self.slopes = jnp.asarray(ts_np), jnp.asarray(v_np), jnp.asarray(slopes)

    def _interval(self, t):
        """k with t_k <= t < t_k+1, clipped to the first and last interval."""
        K = self.ts.shape[0]
        if self.uniform:
            dt = (self.ts[-1] - self.ts[0]) / (K - 1)
            k = jnp.clip(jnp.floor((t - self.ts[0]) / dt).astype(int), 0, K - 2)
            # Rounding can put t_k itself one interval early or late: a zoh jump
            # must happen exactly at t_k.
            k = jnp.clip(k + (t >= self.ts[jnp.minimum(k + 1, K - 1)]) - (t < self.ts[k]), 0, K - 2)
            return k
        return jnp.clip(jnp.searchsorted(self.ts, t, side="right", method="scan_unrolled") - 1, 0, K - 2)

    def __call__(self, t):
        k = self._interval(t)
        t0, t1 = self.ts[k], self.ts[k + 1]
        h = t1 - t0
        s = jnp.clip((t - t0) / h, 0.0, 1.0)
        v0, v1 = self.values[k], self.values[k + 1]
        hermite = (1 + 2 * s) * (1 - s) ** 2 * v0 + s * (1 - s) ** 2 * h * self.slopes[k] \
            + s**2 * (3 - 2 * s) * v1 + s**2 * (s - 1) * h * self.slopes[k + 1]
        shapes = {"zoh": jnp.where(t >= t1, v1, v0), "foh": v0 + s * (v1 - v0), "pchip": hermite, "spline": hermite}
        return jnp.stack([shapes[kind][j] for j, kind in enumerate(self.kinds)])

    def jump_times(self):
        return self.ts[1:] if "zoh" in self.kinds else None


class SumSignal(AbstractSignal):
    """The sum of several signals."""

    terms: tuple[AbstractSignal, ...]

    def __call__(self, t):
        return sum((s(t) for s in self.terms), jnp.zeros(2))

    def jump_times(self):
        return join_jump_times(*self.terms)


def join_jump_times(*sources) -> Float[Array, " J"] | None:
    """The jump times of several signals or policies together (None if none jumps)."""
    jumps = [j for j in (s.jump_times() for s in sources if s is not None) if j is not None]
    return jnp.concatenate([jnp.atleast_1d(j) for j in jumps]) if jumps else None
