"""Spectra of uniformly sampled series: amplitude spectrum, peaks, frequency response.

The analysis side of the frequency sweep (paper Figs 4-5). Series are numpy
arrays with time along axis 0 (`(K,)` or `(K, C)` for `C` channels, as a
`Simulation`'s outputs), sampled every `dt` seconds. Everything here is plain
numpy: it post-processes finished runs and is not differentiated.

- `amplitude_spectrum`: windowed FFT scaled so that a sinusoid of amplitude `A`
  gives a peak of height `A` (at a bin centre); resolution `1 / (K dt)`.
- `find_peaks`: the most prominent local maxima in a band, each placed between
  bins by a parabola through the log-magnitudes of the three bins around it
  (exact for a Gaussian main lobe, within 0.02 bin for the Hann window).
- `spectral_ratio`: output over input spectrum, `Y(f) / U(f)`, for a single
  transient record (a sweep from rest that dies out within the record).
- `h1_estimate`: `H1 = S_uy / S_uu` from Welch averages of overlapping windowed
  segments, with the coherence `|S_uy|^2 / (S_uu S_yy)`.
- `remove_growth`: subtract a least-squares fit of `a + b t + sum c_r exp(r t)` for
  known growth rates `r`, so that an unstable mode's slow divergence (the robot
  tipping over) does not leak over the spectrum of the vibration riding on it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from jaxtyping import ArrayLike, Float

WINDOWS = ("hann", "rectangular")


@dataclasses.dataclass(frozen=True)
class Spectrum:
    """One-sided amplitude spectrum.

    freq_hz `(F,)`; amplitude `(F, *C)` in the series' unit (sinusoid amplitude);
    resolution_hz: the bin spacing `1 / (n_fft dt)`; record_hz: `1 / (K dt)`, the
    resolution the record itself allows (equal to resolution_hz without zero padding).
    """

    freq_hz: np.ndarray
    amplitude: np.ndarray
    resolution_hz: float
    record_hz: float


@dataclasses.dataclass(frozen=True)
class Peak:
    """A spectral peak: interpolated frequency [Hz] and height, its bin, and prominence (height unit)."""

    freq_hz: float
    amplitude: float
    bin: int
    prominence: float


@dataclasses.dataclass(frozen=True)
class FrequencyResponse:
    """`H(f)` from input to each output channel; coherence is NaN for a single record."""

    freq_hz: np.ndarray
    H: np.ndarray
    coherence: np.ndarray
    resolution_hz: float


def _window(name: str, K: int) -> np.ndarray:
    if name == "hann":
        # Periodic Hann: the DFT-even form, whose main lobe is exactly 4 bins wide.
        return 0.5 - 0.5 * np.cos(2 * math.pi * np.arange(K) / K)
    if name == "rectangular":
        return np.ones(K)
    raise ValueError(f"unknown window {name!r}; expected one of {', '.join(WINDOWS)}")


def _series(x, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 0 or arr.shape[0] < 4:
        raise ValueError(f"{name}: expected a series with time along axis 0 and at least 4 samples, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: series contains NaN or inf (cut a run at its fall before analysing it)")
    return arr


def _check_dt(dt) -> float:
    dt = float(dt)
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt must be a positive sample interval in seconds, got {dt}")
    return dt


def _detrended(x: np.ndarray, detrend: str) -> np.ndarray:
    if detrend == "none":
        return x
    if detrend == "mean":
        return x - x.mean(axis=0)
    if detrend == "linear":
        t = np.linspace(-1.0, 1.0, x.shape[0])
        flat = x.reshape(x.shape[0], -1)
        coef = np.polynomial.polynomial.polyfit(t, flat, 1)
        trend = np.polynomial.polynomial.polyval(t, coef).T
        return (flat - trend).reshape(x.shape)
    raise ValueError(f"unknown detrend {detrend!r}; expected 'none', 'mean' or 'linear'")


def _windowed_fft(x: np.ndarray, window: str, n_fft: int) -> tuple[np.ndarray, float]:
    w = _window(window, x.shape[0]).reshape((-1,) + (1,) * (x.ndim - 1))
    return np.fft.rfft(w * x, n=n_fft, axis=0), float(w.sum())


def amplitude_spectrum(
    x: Float[ArrayLike, "K *C"], dt: float, *, window: str = "hann", detrend: str = "mean", n_fft: int | None = None
) -> Spectrum:
    """One-sided amplitude spectrum of a uniformly sampled series.

    Args:
        x: samples, time along axis 0.
        dt: sample interval [s].
        window: "hann" (default: side lobes at -31 dB, so weak peaks beside strong ones
            stay visible) or "rectangular" (for a transient that starts and ends at zero).
        detrend: "mean", "linear" or "none", removed before windowing.
        n_fft: FFT length >= K (zero padding interpolates the spectrum, it does not
            resolve closer peaks); default K.
    """
    x = _series(x, "amplitude_spectrum")
    dt = _check_dt(dt)
    K = x.shape[0]
    n_fft = K if n_fft is None else int(n_fft)
    if n_fft < K:
        raise ValueError(f"n_fft must be at least the number of samples {K}, got {n_fft}")
    X, coherent_gain = _windowed_fft(_detrended(x, detrend), window, n_fft)
    amp = np.abs(X) / coherent_gain
    # One-sided: every bin but DC (and Nyquist for even n_fft) carries both signs of f.
    amp[1:] *= 2.0
    if n_fft % 2 == 0:
        amp[-1] /= 2.0
    freq = np.fft.rfftfreq(n_fft, dt)
    return Spectrum(freq_hz=freq, amplitude=amp, resolution_hz=1.0 / (n_fft * dt), record_hz=1.0 / (K * dt))


def interpolate_peak(
    freq_hz: Float[ArrayLike, " F"], amplitude: Float[ArrayLike, " F"], k: int, method: str = "log-quadratic"
) -> tuple[float, float]:
    """Sub-bin frequency and height of the local maximum at bin `k`.

    "log-quadratic" fits a parabola through the logs of bins k-1, k, k+1 (Gaussian
    interpolation: the Hann main lobe is close to a Gaussian, so the vertex lands within
    0.02 bin and the height within 4 %); "quadratic" does it on the magnitudes (biased
    by up to ~0.05 bin for Hann); "none" keeps the bin centre. With a rectangular
    window either parabola is off by up to ~0.2 bin.
    """
    f = np.asarray(freq_hz, dtype=float)
    a = np.asarray(amplitude, dtype=float)
    k = int(k)
    if method == "none" or k <= 0 or k >= a.size - 1:
        return float(f[k]), float(a[k])
    if method == "log-quadratic":
        tiny = np.finfo(float).tiny
        y0, y1, y2 = np.log(np.maximum(a[k - 1 : k + 2], tiny))
    elif method == "quadratic":
        y0, y1, y2 = a[k - 1 : k + 2]
    else:
        raise ValueError(f"unknown interpolation {method!r}; expected 'log-quadratic', 'quadratic' or 'none'")
    denom = y0 - 2 * y1 + y2
    if denom >= 0:  # flat or not a maximum: nothing to interpolate
        return float(f[k]), float(a[k])
    delta = 0.5 * (y0 - y2) / denom  # in bins, within [-1/2, 1/2] for a true maximum
    height = y1 - 0.25 * (y0 - y2) * delta
    df = f[1] - f[0]
    return float(f[k] + delta * df), float(np.exp(height) if method == "log-quadratic" else height)


def _prominence(a: np.ndarray, k: int) -> float:
    """Height of peak k above the higher of the lowest points between it and a taller bin on each side.

    A difference, not a ratio: a noise spectrum has dips towards zero, which would make
    any ripple look prominent as a ratio, but barely change a difference.
    """
    left = a[:k][::-1]
    higher = np.flatnonzero(left > a[k])
    left_min = left[: higher[0]].min() if higher.size else (left.min() if left.size else a[k])
    right = a[k + 1 :]
    higher = np.flatnonzero(right > a[k])
    right_min = right[: higher[0]].min() if higher.size else (right.min() if right.size else a[k])
    return float(a[k] - max(left_min, right_min))


def find_peaks(
    freq_hz: Float[ArrayLike, " F"],
    amplitude: Float[ArrayLike, " F"],
    *,
    f_min: float = 0.0,
    f_max: float = math.inf,
    n_peaks: int | None = None,
    min_prominence: float = 1e-3,
    min_separation_hz: float = 0.0,
    method: str = "log-quadratic",
) -> list[Peak]:
    """The most prominent local maxima of a spectrum in `[f_min, f_max]`, by frequency.

    A candidate is a bin higher than its left neighbour and not lower than its right
    one. Its prominence is its height above the higher of the two valleys that separate
    it from taller bins (as scipy.signal.peak_prominences). Candidates whose prominence
    is below `min_prominence` times the largest amplitude in the band are dropped
    (noise, window side lobes, sweep ripple). The rest are taken by decreasing
    prominence, skipping any within `min_separation_hz` of one already taken, up to
    `n_peaks`; each is then placed between bins (`interpolate_peak`).
    """
    f = np.asarray(freq_hz, dtype=float)
    a = np.asarray(amplitude, dtype=float)
    if f.ndim != 1 or a.shape != f.shape:
        raise ValueError(f"find_peaks: freq_hz and amplitude must be 1-D of the same length, got {f.shape} and {a.shape}")
    if n_peaks is not None and n_peaks < 1:
        raise ValueError(f"n_peaks must be at least 1, got {n_peaks}")
    in_band = (f >= f_min) & (f <= f_max)
    if not np.any(in_band):
        return []
    floor = min_prominence * float(a[in_band].max())
    k = np.arange(1, a.size - 1)
    is_max = (a[k] > a[k - 1]) & (a[k] >= a[k + 1]) & in_band[k]
    candidates = [(int(i), _prominence(a, int(i))) for i in k[is_max]]
    candidates = [c for c in candidates if c[1] >= floor]
    candidates.sort(key=lambda c: -c[1])
    taken: list[Peak] = []
    for i, prom in candidates:
        if n_peaks is not None and len(taken) >= n_peaks:
            break
        fi, ai = interpolate_peak(f, a, i, method)
        if any(abs(fi - p.freq_hz) < min_separation_hz for p in taken):
            continue
        taken.append(Peak(freq_hz=fi, amplitude=ai, bin=i, prominence=prom))
    return sorted(taken, key=lambda p: p.freq_hz)


def spectral_ratio(
    u: Float[ArrayLike, " K"],
    y: Float[ArrayLike, "K *C"],
    dt: float,
    *,
    window: str = "rectangular",
    min_input_fraction: float = 1e-3,
) -> FrequencyResponse:
    """`H(f) = Y(f) / U(f)` of one record; NaN where `|U|` is below `min_input_fraction` of its max.

    Exact for a linear system when the record holds the whole transient (starts at
    rest, has died out by the end): then the default rectangular window is right, and
    any taper would smear the response. For a record cut short, "hann" trades some
    smearing for less leakage.
    """
    u = _series(u, "spectral_ratio input")
    y = _series(y, "spectral_ratio output")
    dt = _check_dt(dt)
    if u.ndim != 1 or y.shape[0] != u.shape[0]:
        raise ValueError(f"spectral_ratio: input must be (K,) and output (K, ...) with the same K, got {u.shape} and {y.shape}")
    K = u.shape[0]
    U, _ = _windowed_fft(u, window, K)
    Y, _ = _windowed_fft(y, window, K)
    U = U.reshape(U.shape + (1,) * (Y.ndim - 1))
    strong = np.abs(U) >= min_input_fraction * np.abs(U).max()
    with np.errstate(divide="ignore", invalid="ignore"):
        H = np.where(strong, Y / U, np.nan + 0j)
    return FrequencyResponse(
        freq_hz=np.fft.rfftfreq(K, dt), H=H, coherence=np.full(H.shape, np.nan), resolution_hz=1.0 / (K * dt)
    )


def _segments(x: np.ndarray, nperseg: int, step: int) -> np.ndarray:
    starts = range(0, x.shape[0] - nperseg + 1, step)
    return np.stack([x[s : s + nperseg] for s in starts])


def h1_estimate(
    u: Float[ArrayLike, " K"],
    y: Float[ArrayLike, "K *C"],
    dt: float,
    *,
    nperseg: int,
    overlap: float = 0.5,
    window: str = "hann",
    detrend: str = "mean",
) -> FrequencyResponse:
    """`H1(f) = S_uy / S_uu` and coherence from Welch averages.

    The record is cut into segments of `nperseg` samples overlapping by `overlap`
    (fraction in [0, 1)); each is detrended and windowed. `S_uy = mean(conj(U_s) Y_s)`,
    `S_uu = mean |U_s|^2`, `S_yy = mean |Y_s|^2`. H1 is unbiased by noise on the output;
    the coherence `|S_uy|^2 / (S_uu S_yy)` in [0, 1] says how much of the output is
    linear in the input. Resolution `1 / (nperseg dt)`.
    """
    u = _series(u, "h1_estimate input")
    y = _series(y, "h1_estimate output")
    dt = _check_dt(dt)
    if u.ndim != 1 or y.shape[0] != u.shape[0]:
        raise ValueError(f"h1_estimate: input must be (K,) and output (K, ...) with the same K, got {u.shape} and {y.shape}")
    nperseg = int(nperseg)
    if not (4 <= nperseg <= u.shape[0]):
        raise ValueError(f"nperseg must be in 4..{u.shape[0]} (the record length), got {nperseg}")
    if not (0.0 <= overlap < 1.0):
        raise ValueError(f"overlap must be a fraction in [0, 1), got {overlap}")
    step = max(1, int(round(nperseg * (1.0 - overlap))))
    Us = _segments(u, nperseg, step)
    Ys = _segments(y, nperseg, step)
    # Detrend and window each segment: the segment axis is 0, time axis 1.
    Us = np.stack([_detrended(s, detrend) for s in Us])
    Ys = np.stack([_detrended(s, detrend) for s in Ys])
    w = _window(window, nperseg)
    U = np.fft.rfft(w[None, :] * Us, axis=1)
    Y = np.fft.rfft(w.reshape((1, -1) + (1,) * (Ys.ndim - 2)) * Ys, axis=1)
    U = U.reshape(U.shape + (1,) * (Y.ndim - 2))
    S_uu = np.mean(np.abs(U) ** 2, axis=0)
    S_yy = np.mean(np.abs(Y) ** 2, axis=0)
    S_uy = np.mean(np.conj(U) * Y, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        H = S_uy / S_uu
        coherence = np.abs(S_uy) ** 2 / (S_uu * S_yy)
    return FrequencyResponse(
        freq_hz=np.fft.rfftfreq(nperseg, dt), H=H, coherence=coherence, resolution_hz=1.0 / (nperseg * dt)
    )


def remove_growth(x: Float[ArrayLike, "K *C"], dt: float, rates=()) -> np.ndarray:
    """`x` minus its least-squares fit by `a + b t + sum_r c_r exp(r (t - t_end))`.

    `rates` [1/s] are known exponential rates, e.g. the growth rate of an unstable
    mode from the linearisation; each channel gets its own coefficients. Exponentials
    are referred to the record's end so that the design matrix stays well scaled.
    """
    x = _series(x, "remove_growth")
    dt = _check_dt(dt)
    K = x.shape[0]
    t = np.arange(K) * dt
    columns = [np.ones(K), (t - t.mean()) / max(t[-1], dt)]
    for r in rates:
        r = float(r)
        if not math.isfinite(r):
            raise ValueError(f"remove_growth: rates must be finite, got {r}")
        columns.append(np.exp(r * (t - t[-1])))
    B = np.stack(columns, axis=1)
    flat = x.reshape(K, -1)
    coef, *_ = np.linalg.lstsq(B, flat, rcond=None)
    return (flat - B @ coef).reshape(x.shape)


def magnitude_peaks(response: FrequencyResponse, channel: int | None = None, **kwargs) -> list[Peak]:
    """`find_peaks` on `|H|` of one channel (NaN bins count as zero)."""
    H = response.H if channel is None else response.H[:, channel]
    return find_peaks(response.freq_hz, np.nan_to_num(np.abs(H)), **kwargs)


__all__ = [
    "WINDOWS", "Spectrum", "Peak", "FrequencyResponse", "amplitude_spectrum", "interpolate_peak",
    "find_peaks", "spectral_ratio", "h1_estimate", "remove_growth", "magnitude_peaks",
]
