"""Experiment design (`sysid.design`, `twfbip design`): limits held exactly, the designed file
played by `twfbip simulate --input`, and the predicted standard errors against the spread of
replicate fits of logs the design did not make (tight-tolerance truth, fresh noise, `sysid` fits).

One small design (clamped rig, one mode, 2 s at 200 Hz, beam 1 driven, beam 2 held at 0 V)
is shared by the module.
"""

import numpy as np
import pytest

import twfbip_jax as tj
from experiments.design_check import replicate_fits
from sysid.data.input_file import load_inputs
from sysid.design import DesignError, criterion, design, relative_stderr, setup
from sysid.design.information import response
from twfbip_cli.design import write_csv
from twfbip_cli.main import main

NOISE = 2e-6
LIMIT = 100.0


@pytest.fixture(scope="module")
def designed():
    s = setup(tj.Model(rig=tj.Clamped()), 1, "zeta[0,0],gamma[0]", ("w1_tip",), {"w1_tip": NOISE},
              duration=2.0, rate=200.0, limits={"V1": LIMIT, "V2": 0.0})
    return s, design(s, "D", starts=2, iterations=400)


def test_limits_hold_exactly_and_a_zero_limit_leaves_the_channel_at_zero(designed, tmp_path):
    s, r = designed
    assert s.channels == ("V1", "V2")
    v1, v2 = r.u
    assert np.max(np.abs(v1)) == LIMIT  # the peak is the limit, reached on a sample
    assert np.all(np.abs(v1) <= LIMIT)
    assert np.all(v2 == 0.0)
    path = tmp_path / "design.csv"
    write_csv(str(path), s.t, s.channels, r.u)
    back = load_inputs(path)
    assert back.columns == ("V1", "V2")
    np.testing.assert_array_equal(back.piezo, s.piezo_samples(r.u))  # the file holds exactly the checked samples
    np.testing.assert_array_equal(back.t, s.t)


def test_design_json_reports_both_baselines(designed):
    s, r = designed
    out = r.to_json()
    # The default baseline: the sweep scenario's 1-50 Hz chirp at the limit, independently written out.
    tau = s.t - s.t[0]
    wave = LIMIT * np.sin(2 * np.pi * (1.0 * tau + (50.0 - 1.0) * tau**2 / (2 * tau[-1])))
    np.testing.assert_allclose(r.baseline[0], wave, rtol=0, atol=1e-9)
    assert (out["baseline"]["f0_hz"], out["baseline"]["f1_hz"]) == (1.0, 50.0)
    assert (out["modal_band_chirp"]["f0_hz"], out["modal_band_chirp"]["f1_hz"]) == (s.band.lo, s.band.hi)
    for key, chirp in (("improvement", r.chirp), ("improvement_over_modal_band_chirp", r.modal_chirp)):
        np.testing.assert_allclose(list(out[key].values()), chirp.stderr / r.design.stderr, rtol=1e-12)


def test_simulate_plays_the_design_file_as_python_plays_the_samples(designed, tmp_path):
    s, r = designed
    path, out = tmp_path / "design.csv", tmp_path / "run.csv"
    write_csv(str(path), s.t, s.channels, r.u)
    assert main(["simulate", "--input", str(path), "--intersample", "V1=zoh", "--intersample", "V2=zoh",
                 "--rig", "clamped", "--modes", "1", "--out", str(out)]) == 0
    table = np.genfromtxt(out, delimiter=",", names=True)
    np.testing.assert_allclose(table["t"], s.t, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(table["V1"], r.u[0])
    # The exact solution of the linear rig from sample to sample (the fit's, already compiled
    # by the fixture): another path than simulate's adaptive solver.
    _, y = response(s, r.u)
    expected = y[:, 0]
    np.testing.assert_allclose(table["w1_tip"], expected, rtol=0, atol=1e-9 * np.max(np.abs(expected)))


def test_predicted_standard_errors_match_replicate_fits_and_beat_the_chirp(designed):
    s, r = designed
    # The optimiser's information (pulse responses) is the fit's own for this linear rig.
    assert r.surrogate_error < 1e-6
    fits = replicate_fits(s, r.u, 16, seed=3)
    assert fits.converged == 16
    ratio = fits.spread / r.design.stderr
    # Sample sd of 16 Gaussian estimates: 18 % Monte Carlo error; these bounds are 2.5 of them.
    assert np.all((ratio > 0.55) & (ratio < 1.45)), (fits.labels, ratio)
    zeta = fits.labels.index("zeta[0,0]")
    # The baseline: the 1-50 Hz chirp at the same 100 V peak and duration. The predicted
    # gain is the fit's own information; the fitted one has the two spreads' Monte Carlo
    # error (about 25 % on their ratio), so it is held to the prediction within that.
    predicted = r.chirp.stderr[zeta] / r.design.stderr[zeta]
    assert predicted > 5.0, predicted
    chirp = replicate_fits(s, r.baseline, 16, seed=4)
    achieved = chirp.spread[zeta] / fits.spread[zeta]
    assert achieved > 0.6 * predicted, (achieved, predicted)
    # No worse than a sine at the linearised modal frequency at the same peak (predicted 2.2x
    # better), measured by fitting.
    sine = np.zeros_like(r.u)
    sine[0] = LIMIT * np.sin(2 * np.pi * s.band.modes[0] * s.t)
    tone = replicate_fits(s, sine, 16, seed=5)
    assert tone.spread[zeta] > fits.spread[zeta], (tone.spread[zeta], fits.spread[zeta])


def test_criteria_of_a_known_information():
    F = np.diag([4.0, 1.0, 0.25])
    np.testing.assert_allclose(criterion(F, "D"), np.log(1.0))
    np.testing.assert_allclose(criterion(F, "A"), -np.log(0.25 + 1.0 + 4.0))
    np.testing.assert_allclose(criterion(F, "E"), np.log(0.25))
    np.testing.assert_allclose(relative_stderr(F), [0.5, 1.0, 2.0])


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--limit", "V3=10"], ["V3", "unknown"]),
        (["--limit", "V1=-1"], ["--limit V1", ">= 0"]),
        (["--limit", "V1=0"], ["--limit", "above 0"]),
        (["--noise", "w1_tip=2e-6"], ["--noise w2_tip", "not given"]),
        (["--criterion", "Q"], ["--criterion", "Q"]),
        (["--rig", "robot"], ["robot", "--scenario balance"]),
        (["--prior", "zeta~beta(1,2)"], ["--prior", "beta"]),
        (["--out", "design.txt"], ["--out", ".csv"]),
        (["--baseline-band", "50,1"], ["--baseline-band", "LO < HI"]),
        (["--baseline-band", "1"], ["--baseline-band", "LO,HI"]),
        (["--focus", "K_t"], ["--focus K_t", "zeta"]),
    ],
)
def test_design_cli_bad_input_is_one_line(argv, words, tmp_path, capsys):
    base = {"--rig": "clamped", "--free": "zeta", "--duration": "1", "--rate": "200", "--outputs": "w1_tip,w2_tip",
            "--out": str(tmp_path / "design.csv")}
    repeated = {"--limit": ["V1=10"], "--noise": ["w1_tip=2e-6", "w2_tip=2e-6"]}
    given = dict(zip(argv[::2], argv[1::2]))
    if "--out" in given:
        given["--out"] = str(tmp_path / given["--out"])
    args = ["design"]
    for k, v in base.items():
        args += [k, given.get(k, v)]
    for k, vs in repeated.items():
        for v in ([given[k]] if k in given else vs):
            args += [k, v]
    args += [x for k, v in given.items() if k not in base and k not in repeated for x in (k, v)]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("twfbip design")
    for w in words:
        assert w in err, err


def test_a_parameter_no_channel_moves_is_refused():
    with pytest.raises(DesignError, match="limit"):
        setup(tj.Model(rig=tj.Clamped()), 1, "zeta", ("w1_tip",), {"w1_tip": NOISE}, duration=1.0, rate=200.0,
              limits={"V1": 0.0, "V2": 0.0})


def test_balance_dither_design_in_the_closed_loop():
    # The robot balancing under the balance scenario's digital LQR, its motor dither designed
    # (Va2 held at 0 V); the fit's Jacobian runs through the closed-loop simulation.
    s = setup(tj.Model(), 1, "K_t,R_a", ("theta1", "i1"), {"theta1": 1e-3, "i1": 1e-3}, duration=1.0, rate=200.0,
              limits={"Va1": 1.0, "Va2": 0.0}, scenario="balance")
    assert s.drive == "dither" and s.channels == ("Va1", "Va2")
    r = design(s, "D", starts=2, iterations=100)
    assert np.max(np.abs(r.u[0])) == 1.0 and np.all(r.u[1] == 0.0)
    # The pulse responses add up to the closed loop's own Jacobian: it is linear in the dither
    # about rest upright to within this (the saturation at 12 V is never reached).
    assert r.surrogate_error < 1e-3, r.surrogate_error
    assert np.max(r.chirp.relative) > np.max(r.design.relative)
    with pytest.raises(DesignError, match="--rate"):
        setup(tj.Model(), 1, "K_t", ("theta1",), {"theta1": 1e-3}, duration=1.0, rate=1000.0,
              limits={"Va1": 1.0}, scenario="balance")
    with pytest.raises(DesignError, match="--limit V1"):
        setup(tj.Model(), 1, "K_t", ("theta1",), {"theta1": 1e-3}, duration=1.0, rate=200.0,
              limits={"V1": 1.0}, scenario="balance")
