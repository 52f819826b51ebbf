"""Intersample behaviour per input channel: one sampled signal for
the core and `sysid`, a zero-order hold that is exact (the solver steps to its jumps),
and a warning when a step is read smoothly.

The fitted log is not made by the fitter: the truth is simulated with the analytic
`Step` at tight tolerance and sampled as a DAQ does, with noise (`tests/daq.py`).
"""

from __future__ import annotations

import json
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import twfbip_jax as tj
from daq import daq_log
from sysid.problem.experiment import Experiment
from sysid.data.logs import load_log
from twfbip_jax.integration.options import step_grid

CLAMPED = tj.Model(rig=tj.Clamped())
FS, T1, T_STEP = 200.0, 1.0, 0.5


def truth():
    p = tj.Params.paper(1)
    return p.replace(zeta=np.asarray(p.zeta) * 1.3, gamma=np.asarray(p.gamma) * 0.85)


def test_zoh_holds_each_sample_until_the_next():
    t = np.array([0.0, 0.1, 0.25, 0.3])
    v = np.array([[0.0, 1.0], [2.0, 3.0], [-1.0, 0.5], [4.0, 4.0]])
    s = tj.Sampled(t, v, ("zoh", "foh"))
    at = jax.vmap(s)(jnp.asarray([0.0, 0.05, 0.1, np.nextafter(0.25, 0), 0.25, 0.3, 0.4]))
    np.testing.assert_array_equal(at[:, 0], [0.0, 0.0, 2.0, 2.0, -1.0, 4.0, 4.0])
    np.testing.assert_allclose(at[:, 1], np.interp([0.0, 0.05, 0.1, 0.25, 0.25, 0.3, 0.4], t, v[:, 1]), atol=1e-12)
    np.testing.assert_array_equal(s.jump_times(), t[1:])
    assert tj.Sampled(t, v, "pchip").jump_times() is None
    # A uniform grid locates its interval by arithmetic: exact at every sample time too.
    tu = np.arange(301) / 300.0
    su = tj.Sampled(tu, np.arange(301.0), "zoh")
    np.testing.assert_array_equal(jax.vmap(su)(jnp.asarray(tu))[:, 0], np.arange(301.0))


def test_pchip_matches_scipy():
    scipy = pytest.importorskip("scipy.interpolate")
    t = np.sort(np.random.default_rng(0).uniform(0, 1, 40))
    v = np.sin(7 * t)[:, None] * np.array([1.0, -0.5])
    # Inside the end intervals, whose end slopes scipy takes from three points, we from the secant.
    x = np.linspace(t[1], t[-2], 333)
    got = jax.vmap(tj.Sampled(t, v, "pchip"))(jnp.asarray(x))
    np.testing.assert_allclose(got, scipy.PchipInterpolator(t, v)(x), atol=1e-12)


def test_spline_is_scipys_c2_spline_and_reproduces_a_cubic():
    from twfbip_jax.inputs.signals import spline_slopes

    scipy = pytest.importorskip("scipy.interpolate")
    t = np.sort(np.random.default_rng(1).uniform(0, 1, 40))
    v = np.sin(7 * t)[:, None] * np.array([1.0, -0.5])
    m = spline_slopes(t, v)
    x = np.linspace(t[0], t[-1], 333)
    got = np.asarray(jax.vmap(tj.Sampled(t, v, "spline"))(jnp.asarray(x)))
    # scipy's C2 cubic spline with the same end slopes: the same curve.
    ref = scipy.CubicSpline(t, v, bc_type=((1, m[0]), (1, m[-1])))(x)
    np.testing.assert_allclose(got, ref, atol=1e-12)
    cubic = lambda x: 1 + 2 * x - 3 * x**2 + 0.7 * x**3
    np.testing.assert_allclose(jax.vmap(tj.Sampled(t, cubic(t), "spline"))(jnp.asarray(x))[:, 0], cubic(x), atol=1e-12)


def test_spline_error_falls_as_h4_where_pchips_falls_as_h2():
    f = lambda x: np.sin(2 * np.pi * 5 * x)
    x = np.linspace(0, 1, 4001)
    err = {kind: [float(np.max(np.abs(np.asarray(jax.vmap(tj.Sampled(t, f(t), kind))(jnp.asarray(x)))[:, 0] - f(x))))
                  for t in (np.linspace(0, 1, 101), np.linspace(0, 1, 201))] for kind in ("pchip", "spline")}
    assert err["spline"][0] / err["spline"][1] > 12, err  # measured 31
    assert 3 < err["pchip"][0] / err["pchip"][1] < 6, err  # measured 4.0
    assert err["spline"][0] < err["pchip"][0] / 10, err  # 10 samples per period: 1.5e-4 against 3.6e-3


def test_step_grid_steps_to_each_jump_from_just_below():
    g = step_grid(np.array([0.0, 0.25, 0.5]), 2, np.array([0.25, 0.375, 0.75]))
    below = lambda x: np.nextafter(x, 0)
    assert list(g) == [0.0, 0.125, below(0.25), 0.25, below(0.375), 0.375, 0.5]


def test_zoh_of_a_sampled_step_is_the_analytic_step():
    """The exact signal and its zero-order-held samples give the same response."""
    t = np.arange(int(T1 * FS) + 1) / FS
    p = truth()
    opts = tj.SolverOptions.from_names("tsit5", rtol=1e-9, atol=1e-13)
    exact = tj.simulate(p, tj.Step([1.0, 0.8], T_STEP), None, model=CLAMPED, options=opts, ts=t,
                        fields=("tip_deflection", "piezo_voltage"))
    v = np.asarray(exact.piezo_voltage)
    held = tj.simulate(p, tj.Sampled(t, v, "zoh"), None, model=CLAMPED, options=opts, ts=t, fields=("tip_deflection",))
    scale = float(jnp.max(jnp.abs(exact.tip_deflection)))
    assert float(jnp.max(jnp.abs(held.tip_deflection - exact.tip_deflection))) < 1e-7 * scale


def test_fixed_steps_meet_jumps_without_a_step_across_them():
    """`StepToJumps` on `step_grid`'s times: the one-ulp step at each jump is skipped
    (one fresh evaluation instead of a solver step), the trajectory is `StepTo`'s."""
    import diffrax

    from twfbip_jax.eom.dynamics import System, vector_field
    from twfbip_jax.integration.fixed_steps import StepToJumps

    t = np.arange(int(T1 * FS) + 1) / FS
    rng = np.random.default_rng(1)
    v = np.repeat(rng.normal(size=(t.size // 4 + 1, 2)), 4, axis=0)[: t.size]  # held for 4 samples
    signal = tj.Sampled(t, v, "zoh")
    jumps = np.asarray(signal.jump_times())
    jumps = jumps[(jumps > 0) & (jumps < T1)]
    grid = step_grid(t, 1, jumps)
    system = System.build(CLAMPED, truth(), signal)
    y0 = jnp.zeros(2 * CLAMPED.rig.embedding(1).shape[1])

    def solve(controller):
        sol = diffrax.diffeqsolve(diffrax.ODETerm(vector_field), diffrax.Tsit5(), 0.0, T1, None, y0, args=system,
                                  saveat=diffrax.SaveAt(ts=jnp.asarray(t)), stepsize_controller=controller)
        return np.asarray(sol.ys), int(sol.stats["num_steps"])

    plain, n_plain = solve(diffrax.StepTo(ts=jnp.asarray(grid)))
    skipping, n_skipping = solve(StepToJumps(ts=jnp.asarray(grid)))
    assert n_plain == grid.size - 1
    assert n_skipping == grid.size - 1 - jumps.size
    assert jumps.size > 40
    np.testing.assert_allclose(skipping, plain, rtol=0, atol=1e-12 * np.max(np.abs(plain)))


@pytest.fixture(scope="module")
def step_log(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("zoh") / "step.csv")
    t = np.arange(int(T1 * FS) + 1) / FS
    daq_log(path, t, truth(), tj.Step([1.0, 0.8], T_STEP), model=CLAMPED, outputs=("w1_tip", "w2_tip"),
            noise=0.01, seed=3)
    return path


def test_smooth_reading_of_a_step_warns(step_log):
    log = load_log(step_log)
    lines = Experiment(log, model=CLAMPED, n_modes=1).intersample_warnings()
    assert len(lines) == 2 and "input V1" in lines[0] and "input V2" in lines[1]
    # The library names the setting (`intersample`), the command line its option.
    assert all("pchip" in line and "(intersample V" in line and "zoh" in line and "--" not in line for line in lines)
    assert "t = 0.495" in lines[0]
    assert Experiment(log, model=CLAMPED, n_modes=1, intersample={"V1": "zoh", "V2": "zoh"}).intersample_warnings() == []


def test_a_step_stands_out_from_its_neighbours_a_growing_ramp_does_not():
    from sysid.data.inputs import largest_step

    t = np.arange(1001) / 500.0
    rng = np.random.default_rng(0)
    step = np.where(t >= 0.5, 1.0, 0.0) + 1e-4 * rng.normal(size=t.size)
    assert largest_step(step)[0] == 249  # the change from sample 249 to 250
    held = np.repeat(np.sin(np.arange(200) / 7.0), 5)  # a controller's output held over 5 samples
    assert largest_step(held) is not None
    # A motor voltage growing as the robot leans: its last change is 25x the median one, but
    # as large as the changes beside it (read as a step before, from a balancing log).
    lean = 1e-4 * (np.exp(3.0 * t) - 1.0)
    d = np.abs(np.diff(lean))
    assert d.max() > 10 * np.median(d)
    assert largest_step(lean) is None
    assert largest_step(np.sin(2 * np.pi * (1.0 + 10.0 * t) * t)) is None  # a chirp


def test_auto_reads_a_chirp_as_a_spline_and_a_step_as_pchip(step_log):
    import sysid

    assert Experiment(load_log(step_log), model=CLAMPED, n_modes=1).kinds["V1"] == "pchip"
    t = np.arange(401) / 400.0
    chirp = np.asarray(jax.vmap(tj.LinearChirp(1.0, 2.0, 60.0, 1.0))(jnp.asarray(t)))
    log = sysid.Log.from_arrays(t=t, inputs={"V1": chirp[:, 0], "V2": np.where(t >= 0.5, 1.0, 0.0)},
                                outputs={"w1_tip": np.sin(t)})
    exp = Experiment(log, model=CLAMPED, n_modes=1)
    assert (exp.kinds["V1"], exp.kinds["V2"]) == ("spline", "pchip")
    assert Experiment(log, model=CLAMPED, n_modes=1, intersample={"V1": "pchip"}).kinds["V1"] == "pchip"
    with pytest.raises(ValueError, match="auto"):
        Experiment(log, model=CLAMPED, n_modes=1, intersample={"V1": "cubic"}).kinds


def test_fit_with_zoh_recovers_the_truth(step_log, tmp_path, capsys):
    from twfbip_cli.main import main

    out = tmp_path / "fit.json"
    started = time.perf_counter()
    rc = main(["fit", step_log, "--rig", "clamped", "--modes", "1", "--free", "zeta,gamma", "--intersample", "V1=zoh",
               "--intersample", "V2=zoh", "--out", str(out), "--quiet"])
    wall = time.perf_counter() - started
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "warning" not in err
    data = json.loads(out.read_text())
    p = truth()
    errors = {}
    for name in ("zeta", "gamma"):
        est, se, true = (np.ravel(np.asarray(x, float)) for x in (data["estimates"][name], data["stderr"][name], getattr(p, name)))
        errors[name] = (est - true) / se
    print(f"zoh step fit: {sum(data['iterations_per_round'])} iterations, {wall:.1f} s, errors in stderr {errors}")
    assert all(np.all(np.abs(e) < 3) for e in errors.values()), errors
    assert data["steps"][0]["kind"] == "exact"
    assert data["adequacy"]["adequate"] is True
    assert {n["source"] for n in data["noise"][0].values()} == {"estimated"}
