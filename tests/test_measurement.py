"""The measurement model (`sysid.problem.measurement`) on its own: the delayed output is the
shifted output at whole samples, close to the continuous signal between them, and its
derivative in the delay agrees with finite differences; names and fixed values are checked."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sysid.problem.measurement import Measurement, MeasurementError, check_fixed, delayed, split_name, unit

T = np.arange(400) / 500.0  # 0.8 s at 500 Hz


def signal(t):
    """Two modes' worth of smooth response, as an analytic function of time."""
    return np.stack([np.sin(2 * np.pi * 7 * t) * np.exp(-t), 0.3 * np.cos(2 * np.pi * 19 * t + 0.4)], axis=1)


@pytest.mark.parametrize("k", [0, 1, 3, 17])
def test_whole_sample_delay_is_the_shifted_output(k):
    y = signal(T)
    out = np.asarray(delayed(jnp.asarray(T), jnp.asarray(y), jnp.full(2, k / 500.0)))
    np.testing.assert_allclose(out[k:], y[: len(T) - k], rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[:k], np.broadcast_to(y[0], (k, 2)), rtol=0, atol=1e-12)  # held before t0


def test_fractional_delay_follows_the_continuous_signal():
    d = np.array([0.0031, 0.0007])  # 1.55 and 0.35 sample intervals
    out = np.asarray(delayed(jnp.asarray(T), jnp.asarray(signal(T)), jnp.asarray(d)))
    exact = np.stack([signal(T - d[j])[:, j] for j in range(2)], axis=1)
    ok = T > 0.01
    # Fourth-order interpolation at 26 samples per period of the faster column.
    err = np.max(np.abs(out[ok] - exact[ok]), axis=0) / np.max(np.abs(exact), axis=0)
    assert np.all(err < 2e-3), err


def test_delay_derivative_matches_finite_differences():
    y = jnp.asarray(signal(T))
    m = Measurement.build(("w1_tip", "strain1"), {"gain.w1_tip": 1.1, "offset.strain1": 0.2})

    def observed(delay):
        return eqx_set(m, delay)(jnp.asarray(T), y)

    d = jnp.array([0.0031, 0.0047])
    J = jax.jacfwd(observed)(d)  # (K, m, m)
    h = 1e-7
    for j in range(2):
        e = jnp.zeros(2).at[j].set(h)
        fd = (observed(d + e) - observed(d - e)) / (2 * h)
        np.testing.assert_allclose(np.asarray(J[:, :, j]), np.asarray(fd), rtol=1e-5, atol=1e-6 * float(jnp.max(jnp.abs(fd))))
    # The derivative is minus the gain times the output's rate (Hermite's is close to the analytic one).
    rate = np.gradient(signal(T - 0.0031)[:, 0], T)
    inner = slice(10, -10)
    np.testing.assert_allclose(np.asarray(J[inner, 0, 0]), -1.1 * rate[inner], rtol=0, atol=0.02 * np.max(np.abs(rate)))


def eqx_set(m, delay):
    for j in range(2):
        m = m.set("delay", j, delay[j])
    return m


def test_gain_offset_drift_and_inverse():
    y = jnp.asarray(signal(T))
    m = Measurement.build(("w1_tip", "strain1"), {"gain.w1_tip": 2.0, "offset.w1_tip": 0.5, "drift.strain1": 0.1})
    out = np.asarray(m(jnp.asarray(T), y))
    np.testing.assert_allclose(out[:, 0], 2 * np.asarray(y[:, 0]) + 0.5, atol=1e-14)
    np.testing.assert_allclose(out[:, 1], np.asarray(y[:, 1]) + 0.1 * T, atol=1e-14)
    np.testing.assert_allclose(np.asarray(m.inverse(jnp.asarray(T), jnp.asarray(out))), np.asarray(y), atol=1e-14)


def test_names_units_and_fixed_values():
    assert split_name("delay.w1_tip") == ("delay", "w1_tip")
    assert unit("drift.phi_dot") == "rad/s/s" and unit("delay.w1_tip") == "s" and unit("offset.w1_tip") == "m"
    with pytest.raises(MeasurementError, match="'V1' is not an output column"):
        split_name("offset.V1")
    with pytest.raises(MeasurementError, match="log.csv: measurement term 'gain.w1_tip' must be > 0"):
        check_fixed({"gain.w1_tip": -1.0}, ("w1_tip",), "log.csv")
    with pytest.raises(MeasurementError, match="'strain1' is not a fitted output"):
        check_fixed({"delay.strain1": 0.001}, ("w1_tip",), "log.csv")
    with pytest.raises(MeasurementError, match="must be >= 0"):
        check_fixed({"delay.w1_tip": -0.001}, ("w1_tip",), "log.csv")


def test_sidecar_fixes_terms_and_states_the_quantum(tmp_path):
    import json

    from sysid.data.sidecar import SidecarError, load_sidecar

    side = tmp_path / "log.json"
    side.write_text(json.dumps({"channels": {"w1_tip": {"delay": 0.003, "offset": 1e-5},
                                             "strain1": {"gain": 1.04, "quantum": 1e-7}}}))
    s = load_sidecar(tmp_path / "log.csv")
    assert s.measurement == {"delay.w1_tip": 0.003, "offset.w1_tip": 1e-5, "gain.strain1": 1.04}
    assert s.quantum == {"strain1": 1e-7}
    for entry, message in (({"w1_tip": {"gain": 0}}, "key 'channels.w1_tip.gain': measurement term 'gain.w1_tip' must be > 0"),
                           ({"V1": {"offset": 1.0}}, "key 'channels.V1.offset': V1 is an input"),
                           ({"strain1": {"quantum": -1}}, "key 'channels.strain1.quantum': expected a quantisation step > 0")):
        side.write_text(json.dumps({"channels": entry}))
        with pytest.raises(SidecarError, match=message):
            load_sidecar(tmp_path / "log.csv")
