"""Spectrum analysis (`twfbip_jax.analysis.spectrum`) on signals whose frequencies are known."""

import numpy as np
import pytest
from scipy import signal as ss

from twfbip_jax.analysis import spectrum as sp

FS = 500.0  # Hz, as the sweep records
DT = 1.0 / FS


def tone(f, amplitude=1.0, K=5000, phase=0.3):
    t = np.arange(K) * DT
    return amplitude * np.sin(2 * np.pi * f * t + phase)


@pytest.mark.parametrize("window", ["hann", "rectangular"])
def test_amplitude_of_a_bin_centred_sinusoid(window):
    K = 5000
    f = 40 * FS / K  # exactly on bin 40
    S = sp.amplitude_spectrum(tone(f, 2.5, K) + 0.7, DT, window=window)
    assert S.resolution_hz == pytest.approx(FS / K)
    assert S.amplitude[40] == pytest.approx(2.5, rel=1e-9)
    assert S.amplitude[0] == pytest.approx(0.0, abs=1e-9)  # the mean is removed
    S_raw = sp.amplitude_spectrum(np.full(K, 0.7), DT, window=window, detrend="none")
    assert S_raw.amplitude[0] == pytest.approx(0.7, rel=1e-9)


def test_sub_bin_interpolation_beats_the_bin_centre():
    K = 5000
    df = FS / K
    worst, worst_amp, worst_none = 0.0, 0.0, 0.0
    for frac in np.linspace(0.0, 1.0, 11):
        f0 = 7.0 + frac * df
        S = sp.amplitude_spectrum(tone(f0, 2.0, K), DT)
        (p,) = sp.find_peaks(S.freq_hz, S.amplitude, n_peaks=1)
        (q,) = sp.find_peaks(S.freq_hz, S.amplitude, n_peaks=1, method="none")
        worst = max(worst, abs(p.freq_hz - f0) / df)
        worst_amp = max(worst_amp, abs(p.amplitude / 2.0 - 1))
        worst_none = max(worst_none, abs(q.freq_hz - f0) / df)
    assert worst < 0.02  # bins
    assert worst_amp < 0.04
    assert worst_none > 0.4  # the bin centre alone is off by up to half a bin


def test_two_tones_in_noise_are_the_only_prominent_peaks():
    rng = np.random.default_rng(0)
    K = 10000
    f1, f2 = 7.0123, 42.9071
    x = tone(f1, 1.0, K) + tone(f2, 0.05, K, phase=1.1) + 1e-3 * rng.standard_normal(K)
    S = sp.amplitude_spectrum(x, DT)
    peaks = sp.find_peaks(S.freq_hz, S.amplitude, f_min=1.0, f_max=50.0, min_prominence=1e-2)
    assert [round(p.freq_hz, 2) for p in peaks] == [7.01, 42.91]
    assert abs(peaks[0].freq_hz - f1) < 0.02 * S.resolution_hz
    assert abs(peaks[1].freq_hz - f2) < 0.02 * S.resolution_hz
    assert peaks[1].amplitude == pytest.approx(0.05, rel=0.05)
    # Limiting the band or the count keeps the right ones.
    (only,) = sp.find_peaks(S.freq_hz, S.amplitude, f_min=20.0, min_prominence=1e-2)
    assert abs(only.freq_hz - f2) < 0.05
    (top,) = sp.find_peaks(S.freq_hz, S.amplitude, n_peaks=1)
    assert abs(top.freq_hz - f1) < 0.05


def test_channels_along_axis_1():
    K = 4000
    x = np.stack([tone(10.1, 1.0, K), tone(20.2, 3.0, K)], axis=1)
    S = sp.amplitude_spectrum(x, DT)
    assert S.amplitude.shape == (K // 2 + 1, 2)
    (a,) = sp.find_peaks(S.freq_hz, S.amplitude[:, 0], n_peaks=1)
    (b,) = sp.find_peaks(S.freq_hz, S.amplitude[:, 1], n_peaks=1)
    assert a.freq_hz == pytest.approx(10.1, abs=0.01) and b.freq_hz == pytest.approx(20.2, abs=0.01)
    assert b.amplitude == pytest.approx(3.0, rel=0.04)


def resonator(f_n=12.0, zeta=0.02):
    """A digital second-order resonator (bilinear transform of a mass-spring-damper)."""
    w = 2 * np.pi * f_n
    return ss.bilinear([w**2], [1.0, 2 * zeta * w, w**2], fs=FS)


def test_h1_matches_scipy_welch_and_the_known_filter():
    b, a = resonator()
    rng = np.random.default_rng(1)
    K = 40000
    u = rng.standard_normal(K)
    y_clean = ss.lfilter(b, a, u)
    y = np.stack([y_clean, y_clean + 0.05 * rng.standard_normal(K)], axis=1)
    R = sp.h1_estimate(u, y, DT, nperseg=2000, overlap=0.5)
    # Same estimator as scipy's csd / welch (periodic Hann, mean removed per segment).
    f, Puy = ss.csd(u, y[:, 1], fs=FS, nperseg=2000, noverlap=1000)
    _, Puu = ss.welch(u, fs=FS, nperseg=2000, noverlap=1000)
    np.testing.assert_allclose(R.freq_hz, f)
    np.testing.assert_allclose(R.H[:, 1], Puy / Puu, rtol=1e-9, atol=1e-12)
    # Against the filter's true response, where the input is strong.
    _, H_true = ss.freqz(b, a, worN=R.freq_hz, fs=FS)
    band = (R.freq_hz > 1.0) & (R.freq_hz < 100.0)
    err = np.abs(R.H[band, 0] - H_true[band]) / np.abs(H_true[band])
    assert np.median(err) < 0.02 and np.max(err) < 0.2
    # Noise-free output: linear in the input, so coherence ~1 but at the resonance,
    # where a 4 s segment's leakage (0.25 Hz bins, 0.5 Hz half-power band) biases it.
    away = band & (np.abs(R.freq_hz - 12.0) > 2.0)
    assert np.min(R.coherence[away, 0]) > 0.99 and np.min(R.coherence[band, 0]) > 0.7
    assert np.median(R.coherence[band, 1]) < np.median(R.coherence[band, 0])  # noise lowers it
    (peak,) = sp.magnitude_peaks(R, 0, f_min=1.0, f_max=100.0, n_peaks=1)
    f_peak_true = 12.0 * np.sqrt(1 - 2 * 0.02**2)  # |H| of a displacement resonance
    assert abs(peak.freq_hz - f_peak_true) < R.resolution_hz


def test_spectral_ratio_of_a_whole_transient_is_the_frequency_response():
    b, a = resonator(f_n=20.0, zeta=0.05)
    K = 8000
    t = np.arange(K) * DT
    T_c = 8.0  # the chirp ends at 8 s; the response has died out by 16 s
    u = np.where(t < T_c, ss.chirp(t, 1.0, T_c, 60.0), 0.0)
    y = ss.lfilter(b, a, u)
    R = sp.spectral_ratio(u, y, DT)
    band = (R.freq_hz > 2.0) & (R.freq_hz < 55.0)
    _, H_true = ss.freqz(b, a, worN=R.freq_hz[band], fs=FS)
    np.testing.assert_allclose(R.H[band], H_true, rtol=1e-6, atol=1e-9)
    # Where the input is weak (under 1e-3 of its peak) the ratio is NaN, never inf.
    U = np.abs(np.fft.rfft(u))
    weak = U < 1e-3 * U.max()
    assert weak.sum() > 100
    np.testing.assert_array_equal(np.isnan(R.H), weak)
    assert not np.any(np.isinf(R.H))


def test_remove_growth_uncovers_a_tone_on_a_diverging_trend():
    K = 1600  # 3.2 s, as the robot's analysed sweep
    t = np.arange(K) * DT
    sigma = 3.25
    vib = tone(43.3, 5e-6, K)
    x = 1e-4 * np.exp(sigma * t) + 2e-3 + 1e-4 * t + vib
    clean = sp.remove_growth(x, DT, [sigma])
    np.testing.assert_allclose(clean, vib - vib.mean(), atol=2e-7)  # the fit takes a sliver of the tone
    S = sp.amplitude_spectrum(clean, DT)
    (p,) = sp.find_peaks(S.freq_hz, S.amplitude, f_min=1.0, f_max=50.0, n_peaks=1)
    assert abs(p.freq_hz - 43.3) < 0.05 * S.resolution_hz
    # Without it, an untapered record (as a spectral ratio uses) is swamped near the
    # tone by the trend's leakage; with it, the tone is back to its amplitude.
    k = np.argmin(np.abs(S.freq_hz - 43.3))
    raw = sp.amplitude_spectrum(x, DT, window="rectangular", detrend="linear").amplitude
    cleaned = sp.amplitude_spectrum(clean, DT, window="rectangular", detrend="none").amplitude
    assert np.median(raw[k + 5 : k + 50]) > 3 * np.median(cleaned[k + 5 : k + 50])
    assert np.median(raw[k + 5 : k + 50]) > 0.1 * 5e-6


def test_bad_input_is_named():
    x = tone(5.0)
    x[10] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        sp.amplitude_spectrum(x, DT)
    with pytest.raises(ValueError, match="window"):
        sp.amplitude_spectrum(tone(5.0), DT, window="blackman-ish")
    with pytest.raises(ValueError, match="dt"):
        sp.amplitude_spectrum(tone(5.0), 0.0)
    with pytest.raises(ValueError, match="nperseg"):
        sp.h1_estimate(tone(5.0), tone(5.0), DT, nperseg=10**6)
    with pytest.raises(ValueError, match="same K"):
        sp.spectral_ratio(tone(5.0, K=100), tone(5.0, K=99), DT)
