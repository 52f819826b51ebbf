"""Parameter validation: every bad value names the parameter and what was expected."""

import json
import math

import numpy as np
import pytest

import twfbip_jax as tj


def test_paper_defaults():
    p = tj.Params.paper(3)
    assert p.zeta.shape == (2, 3) and p.gamma.shape == (2,)
    np.testing.assert_allclose(p.zeta, [[0.0058, 0.015, 0.015]] * 2)
    # Gamma = E_p |d31| b_p (t_b + t_p) / 2 with the assumed d31 = 2.1e-10 m/V.
    np.testing.assert_allclose(p.gamma, 30.33e9 * 2.1e-10 * 23e-3 * 0.4e-3, rtol=1e-12)
    np.testing.assert_allclose(float(p.I_wy), 0.05 * 0.04**2 / 2)
    assert float(p.L) == pytest.approx(0.27146)


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"mass": 1.0}, r"unknown parameter 'mass'; valid names: L, t_b"),
        ({"gamma": [1.0, 2.0, 3.0]}, r"'gamma' must have shape \(2,\), got \(3,\)"),
        ({"zeta": [0.1, 0.2]}, r"'zeta' must have shape \(2, n\)"),
        ({"K_t": [0.1, 0.2]}, r"'K_t' must have shape \(\), got \(2,\)"),
        ({"m_b": -0.3}, r"'m_b' must be > 0 \[kg\]"),
        ({"L": 0.0}, r"'L' must be > 0"),
        ({"E_b": math.nan}, r"'E_b' must be finite"),
        ({"zeta": [[0.1, 1.5], [0.1, 0.1]]}, r"'zeta' must be in \[0.0, 1.0\)"),
        ({"L_p": 0.5}, r"'L_p' .* must be shorter than 'L'"),
        ({"R_a": "five"}, r"'R_a' must be numeric"),
    ],
)
def test_bad_parameters_rejected(overrides, match):
    with pytest.raises(tj.ParameterError, match=match):
        tj.Params.paper(2).replace(**overrides)


def test_overrides_from_json_file(tmp_path):
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"K_t": 0.03, "zeta": [[0.01, 0.02, 0.03], [0.01, 0.02, 0.03]]}))
    p = tj.Params.from_overrides(path)
    assert float(p.K_t) == 0.03 and p.n_modes == 3
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(tj.ParameterError, match="bad.json.*not valid JSON"):
        tj.Params.from_overrides(bad)
    with pytest.raises(tj.ParameterError, match="cannot read parameter file"):
        tj.Params.from_overrides(tmp_path / "missing.json")


def test_derived_quantities_follow_fields():
    p = tj.Params.paper(2)
    q = p.replace(t_b=1e-3)
    assert float(tj.beam_EI(q)) == pytest.approx(8 * float(tj.beam_EI(p)))
    assert float(tj.beam_mu(q)) == pytest.approx(2 * float(tj.beam_mu(p)))


def test_with_modes_pads_with_higher_mode_default():
    p = tj.Params.paper(2).with_modes(4)
    np.testing.assert_allclose(p.zeta, [[0.0058, 0.015, 0.015, 0.015]] * 2)
    with pytest.raises(tj.ParameterError, match="1..8"):
        tj.Params.paper(9)
