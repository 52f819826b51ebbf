"""Identification of the unstable robot from closed-loop logs.

The digital controller (held voltages, exact jumps) keeps the robot up; multiple
shooting fits a noisy balancing log that single shooting cannot; on a stable
clamped log it agrees with single shooting; the block-sparse step equals the dense
one. Problem sizes are small: one mode, four free values in the balancing fit, and the
benchmark's 6 s balancing log (benchmarks/shooting.py) at 200 Hz (12 segments) instead of 1 kHz; the other logs are
1 s at 200-400 Hz.
"""

from __future__ import annotations

import json

import jax.numpy as jnp
import numpy as np
import pytest

import twfbip_jax as tj
from sysid.shooting import multiple as shooting
from sysid.shooting.block_lm import Blocks, dense_jacobian, normal_equations, parameter_information, step
from sysid.data.logs import write_log

from twfbip_jax.control.digital import controller_from_json, controller_to_json, simulate_digital
from twfbip_jax.control.gains import policy_from_json
from twfbip_jax.structure.state import from_minimal, to_minimal

N_MODES = 1
FS = 400.0  # samples per second of the ten-second run: two per tick of the 200 Hz controller
BALANCE_FS = 200.0  # the balancing log: one sample per tick
BALANCE_FREE = "K_t,K_B,zeta[0,0],gamma[0]"
NOISE = 0.015
TIGHT = tj.SolverOptions.from_names("tsit5", rtol=1e-9, atol=1e-13)
# The wheel encoders count from the log's first sample: multiple shooting carries their readings
# in each segment's state.
OUTPUTS = ("X", "Y", "phi", "theta1", "theta2", "w1_tip", "w2_tip", "Fs", "i1", "i2", "enc1", "enc2")
TRUTH = dict(K_t=0.024, K_B=0.023)
SEGMENT_S = 0.5
BALANCE_T1 = 6.0  # the benchmark's balancing log: 6 s (at 200 Hz and one mode, so that CI can fit it)


def closed_loop(t1, params):
    """The balance scenario's loop (controller designed on the defaults) on `params`, sampled at `FS`."""
    scenario = tj.SCENARIOS["balance"]
    p0 = tj.Params.paper(N_MODES)
    ts = np.arange(int(round(t1 * FS)) + 1) / FS
    y0 = tj.full_state(tj.Robot(), N_MODES, dict(scenario.initial))
    return simulate_digital(params, scenario.piezo(t1), scenario.controller(p0, t1), options=TIGHT, ts=ts, y0=y0)


def truth_params():
    p0 = tj.Params.paper(N_MODES)
    # Beam 1's damping and coupling off the defaults (the fits free them), beam 2's as assumed.
    zeta, gamma = np.array(p0.zeta, float), np.array(p0.gamma, float)
    zeta[0, 0] *= 1.3
    gamma[0] *= 0.85
    return p0.replace(zeta=zeta, gamma=gamma, **TRUTH)


def true_values(p):
    return np.array([p.K_t, p.K_B, np.asarray(p.zeta)[0, 0], np.asarray(p.gamma)[0]])


# --- the digital controller -------------------------------------------------------------------


@pytest.fixture(scope="module")
def ten_seconds():
    return closed_loop(10.0, tj.Params.paper(N_MODES))


def every_other_sample(a, t1):
    """The samples of a 400 Hz run at 200 Hz up to `t1` (one per controller tick)."""
    return np.asarray(a)[: int(round(t1 * FS)) + 1 : int(FS / BALANCE_FS)]


def test_closed_loop_stays_up_for_ten_seconds(ten_seconds):
    theta = np.asarray(ten_seconds.q[:, 3:5])
    assert np.all(np.asarray(ten_seconds.valid))
    assert np.max(np.abs(theta)) <= 0.03 + 1e-9  # never leans further than the start
    assert np.max(np.abs(theta[-int(FS):])) < 5e-3  # the last second: balanced, under dither


def test_held_voltages_change_only_at_ticks(ten_seconds):
    va = np.asarray(ten_seconds.motor_voltage)
    ticks = np.arange(va.shape[0]) % 2 == 0  # 400 Hz samples, 200 Hz ticks
    change = np.any(np.diff(va, axis=0) != 0, axis=1)
    assert not np.any(change[ticks[1:] == False]), "a voltage changed between ticks"  # noqa: E712
    assert np.mean(change[ticks[1:]]) > 0.99  # and changes at (nearly) every tick
    assert np.max(np.abs(va)) <= 12.0  # saturation


def test_gains_file_round_trip():
    c = tj.SCENARIOS["balance"].controller(tj.Params.paper(N_MODES), 6.0)
    data = json.loads(json.dumps(controller_to_json(c, N_MODES)))
    back = controller_from_json(data, N_MODES)
    np.testing.assert_array_equal(np.asarray(back.law.gain), np.asarray(c.law.gain))
    assert back.rate == 200.0 and np.all(np.asarray(back.saturation) == 12.0)
    assert float(back.dither.f1) == float(c.dither.f1)
    # One format: the continuous reader (`twfbip simulate --policy`) reads the same file's law.
    np.testing.assert_array_equal(np.asarray(policy_from_json(data, N_MODES).limits), [12.0, 12.0])
    with pytest.raises(ValueError, match="mode"):
        controller_from_json(data, 2)
    with pytest.raises(ValueError, match="rate_hz"):  # a continuous law is no digital controller
        controller_from_json({**data, "rate_hz": None}, N_MODES)


@pytest.mark.parametrize("policy, words", [("bogus", "expected paper, none or a gains file"),
                                           ("missing.json", "missing.json")])
def test_bad_fit_policy_exits_2(policy, words, tmp_path, capsys):
    from twfbip_cli.main import main

    csv = tmp_path / "log.csv"
    write_log(str(csv), np.arange(5) / 100.0, {"theta1": np.zeros(5)})
    assert main(["fit", str(csv), "--rig", "robot", "--free", "K_t", "--policy", policy]) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1


# --- structure ----------------------------------------------------------------------------------


def test_minimal_state_never_slips():
    rig, n = tj.Robot(), 1
    s = jnp.asarray(np.random.default_rng(0).normal(size=13))
    y = from_minimal(rig, n, s)
    N = 7
    assert abs(float(jnp.sin(y[2]) * y[N] - jnp.cos(y[2]) * y[N + 1])) < 1e-15
    np.testing.assert_allclose(np.asarray(to_minimal(rig, n, y)), np.asarray(s), atol=1e-15)


def test_block_sparse_step_equals_dense():
    rng = np.random.default_rng(0)
    N, R, d, p = 4, 7, 3, 2
    arr = lambda *shape: jnp.asarray(rng.normal(size=shape))
    b = Blocks(r=arr(N, R), A=arr(N, R, d), B=arr(N, R, p), e=arr(N, d), Phi=arr(N, d, d), G=arr(N, d, p),
               w=jnp.asarray([3.0, 0.0, 5.0, 0.0]))  # a log boundary after segment 1
    J, r = np.asarray(dense_jacobian(b)), np.asarray(b.residuals())
    H = J.T @ J
    for damping in (0.0, 0.1):
        dense = -np.linalg.solve(H + damping * np.diag(np.diag(H)), J.T @ r)
        ds, dz = step(normal_equations(b), damping)
        np.testing.assert_allclose(np.concatenate([np.ravel(ds), dz]), dense, rtol=1e-10, atol=1e-12)
    # The parameters' covariance with the states as nuisance: the zz block of the full inverse.
    np.testing.assert_allclose(np.linalg.inv(parameter_information(b)), np.linalg.inv(H)[-p:, -p:], rtol=1e-10)


def test_parameter_information_with_a_state_no_data_see():
    """A segment state no residual sees and nothing else depends on (a log without `Y`: the
    lateral position) leaves the states' block singular; the parameters' information is then
    the Schur complement through the pseudo-inverse, symmetric, as the dense one is."""
    rng = np.random.default_rng(1)
    N, R, d, p = 4, 7, 3, 2
    A, Phi, G = rng.normal(size=(N, R, d)), rng.normal(size=(N, d, d)), rng.normal(size=(N, d, p))
    A[:, :, 0] = 0.0  # state 0 is in no measured row,
    Phi[:, 0, :], Phi[:, :, 0], Phi[:, 0, 0] = 0.0, 0.0, 1.0  # carried on unchanged,
    G[:, 0, :] = 0.0  # and moved by no parameter
    arr = lambda *shape: jnp.asarray(rng.normal(size=shape))
    b = Blocks(r=arr(N, R), A=jnp.asarray(A), B=arr(N, R, p), e=arr(N, d), Phi=jnp.asarray(Phi), G=jnp.asarray(G),
               w=jnp.asarray([3.0, 2.0, 5.0, 0.0]))
    J = np.asarray(dense_jacobian(b))
    H = J.T @ J
    Hss, Hsz = H[:-p, :-p], H[:-p, -p:]
    assert np.linalg.matrix_rank(Hss) == N * d - 1
    dense = H[-p:, -p:] - Hsz.T @ np.linalg.pinv(Hss, rcond=1e-12) @ Hsz
    S = parameter_information(b)
    np.testing.assert_allclose(S, S.T, rtol=1e-8, atol=1e-8 * np.max(np.abs(S)))
    np.testing.assert_allclose(S, dense, rtol=1e-6, atol=1e-8 * np.max(np.abs(dense)))


def test_a_round_started_from_reweighted_blocks_equals_a_fresh_one():
    """The next penalty round may start from the last round's blocks with the defect rows
    re-weighted (no new evaluation): the same iterates as evaluating the start again."""
    import equinox as eqx
    import jax

    from sysid.shooting.block_lm import block_levenberg_marquardt

    rng = np.random.default_rng(2)
    N, d, p = 3, 2, 2
    data = jnp.asarray(rng.normal(size=(N, 2 * d)))
    link = jnp.asarray([1.0, 1.0, 0.0])

    def linearise(s, z, penalty):
        def one(s_k, y_k):
            def f(x):
                sk, zk = x[:d], x[d:]
                r = jnp.concatenate([sk - y_k[:d], 0.3 * sk**2 + zk[1] - y_k[d:]])
                return r, sk * jnp.exp(zk[0]) + 0.1 * zk[1] * sk**3

            (Jr, Je), (r, end) = jax.jacfwd(lambda x: (f(x), f(x)), has_aux=True)(jnp.concatenate([s_k, z]))
            return Jr, Je, r, end

        Jr, Je, r, end = jax.vmap(one)(s, data)
        e = end - jnp.concatenate([s[1:], s[-1:]])
        b = Blocks(r=r, A=Jr[..., :d], B=Jr[..., d:], e=e, Phi=Je[..., :d], G=Je[..., d:], w=link * penalty)
        return b, r

    s0, z0 = jnp.zeros((N, d)), jnp.zeros(p)
    kw = dict(n_samples=2 * N * d, tol=1e-6, max_steps=30)
    first = block_levenberg_marquardt(linearise, s0, z0, jnp.asarray(10.0), **kw)
    fresh = block_levenberg_marquardt(linearise, first.s, first.z, jnp.asarray(1e3), **kw)
    start = (eqx.tree_at(lambda b: b.w, first.blocks, link * 1e3), first.aux)
    reused = block_levenberg_marquardt(linearise, first.s, first.z, jnp.asarray(1e3), start=start, **kw)
    assert int(fresh.steps) == int(reused.steps) > 0
    np.testing.assert_allclose(np.asarray(reused.s), np.asarray(fresh.s), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(reused.z), np.asarray(fresh.z), rtol=0, atol=1e-12)
    assert float(reused.cost) == pytest.approx(float(fresh.cost), rel=1e-12)


def test_block_and_dense_steps_run_the_same_loop():
    """One segment, no continuity rows: the block-eliminated step is the dense one, so the one
    Levenberg-Marquardt loop takes the same iterates through both (and stops alike)."""
    import jax

    from sysid.shooting.block_lm import block_levenberg_marquardt
    from sysid.solvers.lm import ForwardJacobian, solve

    rng = np.random.default_rng(5)
    d, p, R = 2, 2, 40
    t = jnp.linspace(0.0, 2.0, R)
    y = jnp.asarray(1.5 * np.exp(-0.7 * np.asarray(t)) + 0.2 * np.asarray(t) + 0.01 * rng.normal(size=R))

    def residual(x):
        s, z = x[:d], x[d:]
        return s[0] * jnp.exp(-jnp.exp(z[0]) * t) + s[1] * t + z[1] * t**2 - y

    def linearise(s, z, _):
        x = jnp.concatenate([s[0], z])
        J = jax.jacfwd(residual)(x)
        b = Blocks(r=residual(x)[None], A=J[None, :, :d], B=J[None, :, d:], e=jnp.zeros((1, d)),
                   Phi=jnp.zeros((1, d, d)), G=jnp.zeros((1, d, p)), w=jnp.zeros(1))
        return b, None

    for max_steps in (1, 3, 40):
        block = block_levenberg_marquardt(linearise, jnp.ones((1, d)), jnp.zeros(p), n_samples=R, max_steps=max_steps,
                                          tol=0.1)
        dense = solve(ForwardJacobian(lambda x, _: residual(x)), jnp.concatenate([jnp.ones(d), jnp.zeros(p)])[None],
                      n_samples=R, max_steps=max_steps, tol=0.1)
        assert int(block.steps) == int(dense.steps[0]) and int(block.status) == int(dense.status[0]), max_steps
        np.testing.assert_allclose(np.concatenate([np.ravel(block.s), np.asarray(block.z)]), np.asarray(dense.z[0]),
                                   rtol=1e-9, atol=1e-12)


# --- the balancing log ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def balance(tmp_path_factory):
    truth = truth_params()
    # The ten-second run's compiled loop on other parameters (they are arrays, not structure):
    # its first six seconds at 200 Hz are the balancing log (the piezo chirps and the dither
    # sweep over 10 s, so these six see 2-36 Hz of the piezo's 2-60 Hz).
    sim = closed_loop(10.0, truth)
    clean = every_other_sample(tj.output_columns(sim, OUTPUTS), BALANCE_T1)
    rng = np.random.default_rng(7)
    noise = rng.normal(size=clean.shape) * NOISE * clean.std(axis=0)
    noisy = clean + noise
    folder = tmp_path_factory.mktemp("balance")
    path = str(folder / "balance.csv")
    outputs = {k: noisy[:, j] for j, k in enumerate(OUTPUTS)}
    write_log(path, every_other_sample(sim.t, BALANCE_T1), outputs,
              piezo=every_other_sample(sim.piezo_voltage, BALANCE_T1), motor=every_other_sample(sim.motor_voltage, BALANCE_T1))
    from sysid.results.residual_analysis import autocorrelation_test

    noise_q = {k: autocorrelation_test(noise[:, j]).statistic for j, k in enumerate(OUTPUTS)}
    return dict(path=path, folder=folder, truth=true_values(truth), noise_q=noise_q)


@pytest.fixture(scope="module")
def motor_log(tmp_path_factory):
    """A 1 s balancing log at 400 Hz whose robot differs from the defaults only in `K_t, K_B`
    (the closed-loop fit frees just those: the rest of its model is right)."""
    sim = closed_loop(10.0, tj.Params.paper(N_MODES).replace(**TRUTH))
    first = slice(0, int(FS) + 1)
    clean = np.asarray(tj.output_columns(sim, OUTPUTS))[first]
    noisy = clean + np.random.default_rng(8).normal(size=clean.shape) * NOISE * clean.std(axis=0)
    path = str(tmp_path_factory.mktemp("motor") / "motor.csv")
    write_log(path, np.asarray(sim.t)[first], {k: noisy[:, j] for j, k in enumerate(OUTPUTS)},
              piezo=np.asarray(sim.piezo_voltage)[first], motor=np.asarray(sim.motor_voltage)[first])
    return path


@pytest.fixture(scope="module")
def balance_fit(balance):
    """The multiple-shooting fit of the balancing log: 12 segments of 0.5 s, logged voltages held
    (K_t, K_B and beam 1's zeta and gamma free: the same code path as all of them, less to compile)."""
    from sysid.problem.experiment import Experiment
    from sysid.problem.free import build_free
    from sysid.data.logs import load_log

    exp = Experiment(load_log(balance["path"]), model=tj.Model(), n_modes=N_MODES)
    free = build_free(BALANCE_FREE, [exp])
    fit = shooting.fit([exp], free, SEGMENT_S, hold=True)
    result = shooting.summarize(fit, [exp])
    report = shooting.report(fit)
    # Ljung-Box Q of each output's residual (log minus the stitched segments), and the noise's own.
    from sysid.results.residual_analysis import autocorrelation_test

    stitched = shooting.stitched(fit, [exp])[0]
    whiteness = {n: autocorrelation_test(exp.log.outputs[n] - stitched[:, j]) for j, n in enumerate(exp.log.output_names)}
    return dict(whiteness=whiteness, noise_q=balance["noise_q"], labels=result.labels, values=result.values.tolist(), stderr=result.stderr.tolist(),
                converged=fit.converged, max_defect=fit.max_defect, segments=fit.problem.n_segments,
                rounds=[(mu, it) for mu, it, *_ in fit.rounds],
                fit_percent=result.fit_percent, identifiability=result.identifiability.status,
                report_segments=len(report["segment_states"]), report_defect=report["max_defect"])


def test_single_shooting_fails_and_suggests_multiple_shooting(balance, capsys):
    from twfbip_cli.main import main

    argv = ["fit", balance["path"], "--rig", "robot", "--modes", "1", "--free", BALANCE_FREE, "--quiet"]
    # From rest, the tilted start is refused before anything compiles (sysid.problem.start_state) ...
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "--y0 theta1=" in err and "--shooting" in err and "--policy" in err, err
    # ... and a start stated 0.03 rad off the log's (not second-guessed) falls in the replay:
    # the tilt error grows e^3.2 per second.
    rc = main([*argv, "--y0", "theta1=0.06", "--y0", "theta2=0.05"])
    err = capsys.readouterr().err
    assert rc == 1
    assert ("falls" in err or "departs" in err) and "--shooting" in err and "--policy" in err


def test_multiple_shooting_recovers_the_parameters(balance, balance_fit):
    fit = balance_fit
    assert fit["converged"]
    assert fit["labels"] == ["K_t", "K_B", "zeta[0,0]", "gamma[0]"]
    assert fit["identifiability"] == "ok"
    for label, value, se, true in zip(fit["labels"], fit["values"], fit["stderr"], balance["truth"]):
        assert np.isfinite(se) and se > 0, label
        assert abs(value - true) < 3 * se, f"{label}: {value} vs truth {true}, stderr {se}"
    assert all(v > 95 for v in fit["fit_percent"].values()), fit["fit_percent"]
    # Each later round starts at the last optimum with its final damping: one or two steps
    # (restarted at the loop's initial damping, the rounds took 3, 3, 4, 6).
    assert all(iterations <= 2 for _, iterations in fit["rounds"][1:]), fit["rounds"]
    errors = (np.asarray(fit["values"]) - balance["truth"]) / np.asarray(fit["stderr"])
    print(f"balancing fit, 6 s at 200 Hz, 12 x 0.5 s: rounds {fit['rounds']}, errors in stderr "
          f"{dict(zip(fit['labels'], np.round(errors, 2)))}, largest defect {fit['max_defect']:.2g}")


def test_residuals_of_the_balancing_fit_are_white(balance_fit):
    """No false alarm: each output's residual passes the Ljung-Box test, and `phi`'s Q is
    the noise's own within a few units (the fit leaves no slow residual on the yaw)."""
    q = {n: round(t.statistic, 1) for n, t in balance_fit["whiteness"].items()}
    print("balancing fit, Ljung-Box Q of the residuals:", q, "of the noise alone:",
          {n: round(v, 1) for n, v in balance_fit["noise_q"].items()})
    for name, test in balance_fit["whiteness"].items():
        assert test.statistic < test.threshold, (name, test.statistic, test.threshold)
    phi = balance_fit["whiteness"]["phi"].statistic
    assert abs(phi - balance_fit["noise_q"]["phi"]) < 3, (phi, balance_fit["noise_q"]["phi"])


def test_continuity_defects_below_tolerance(balance_fit):
    assert balance_fit["max_defect"] < shooting.DEFECT_TOL
    assert balance_fit["segments"] == 12 and balance_fit["report_segments"] == 12
    assert balance_fit["report_defect"] == balance_fit["max_defect"]


# --- a stable clamped log: the same estimate as single shooting --------------------------------


SPIKES = {37: 18.0, 90: -25.0, 151: 30.0, 203: -15.0}  # sample: size in noise sigmas (a laser losing its target)


def _index(label: str) -> tuple[int, ...]:
    """`(1, 0)` of `zeta[1,0]`."""
    return tuple(int(i) for i in label[label.index("[") + 1:-1].split(","))


def clamped_fits(loss="squared", spikes=False):
    """A noisy clamped-rig chirp log (0.6 s at 400 Hz) fitted by single shooting with the
    initial state free and by multiple shooting in 3 segments of 0.2 s, both with `loss`;
    `spikes`: the laser `w1_tip` with `SPIKES`."""
    from sysid.problem.experiment import Experiment
    from sysid.problem.free import build_free
    from sysid.solvers.lm import levenberg_marquardt
    from sysid.data.logs import Log
    from sysid.problem.residuals import Problem
    from sysid.results.result import summarize

    p0 = tj.Params.paper(1)
    truth = p0.replace(zeta=np.asarray(p0.zeta) * 1.4, gamma=np.asarray(p0.gamma) * 0.8)
    t = np.arange(241) / 400.0
    chirp = np.asarray(jnp.stack([tj.LinearChirp(1.0, 2.0, 30.0, 0.6)(jnp.asarray(tk)) for tk in t]))
    piezo = np.stack([chirp[:, 0], 0.8 * chirp[:, 1]], axis=1)
    model = tj.Model(rig=tj.Clamped())
    blank = Log("clamped.csv", t, piezo, None, {"w1_tip": t * 0, "w2_tip": t * 0})
    sim = Experiment(blank, model=model, n_modes=1, options=TIGHT, steps="adaptive").simulate(truth, fields=("tip_deflection",))
    clean = np.asarray(tj.output_columns(sim, ("w1_tip", "w2_tip")))
    noisy = clean + np.random.default_rng(3).normal(size=clean.shape) * 0.015 * clean.std(axis=0)
    if spikes:
        for k, size in SPIKES.items():
            noisy[k, 0] += size * 0.015 * clean[:, 0].std()
    # Adaptive steps in both fits: the comparison is of the two formulations, not of step rules.
    exp = Experiment(Log("clamped.csv", t, piezo, None, {"w1_tip": noisy[:, 0], "w2_tip": noisy[:, 1]}),
                     model=model, n_modes=1, steps="adaptive")
    # Single shooting with the initial state free: what multiple shooting solves once its defects vanish.
    free_single = build_free("zeta,gamma,y0.q1_1,y0.q2_1,y0.q1_1_dot,y0.q2_1_dot", [exp])
    # Both in the noise model's rounds, as `sysid.fit` runs either.
    from sysid.problem.noise import fit_noise
    from sysid.problem.robust import Loss

    problem, out, _ = fit_noise(Problem.build([exp], free_single), [exp], np.zeros((1, len(free_single))),
                                lambda p, z: levenberg_marquardt(p, z), Loss.parse(loss))
    single = summarize(problem, [exp], out, noise_model=True, loss=Loss.parse(loss))
    # Multiple shooting through the library's fit, as `twfbip fit --shooting 0.2` runs it.
    import sysid

    multi = sysid.fit([exp], "zeta,gamma", sysid.FitSettings(shooting=sysid.ShootingSettings(0.2), loss=loss))
    return dict(labels=multi.labels, multi=multi.values.tolist(), multi_se=multi.stderr.tolist(),
                single=[single.estimate(k) for k in multi.labels], single_se=[single.standard_error(k) for k in multi.labels],
                truth=[float(np.asarray(getattr(truth, k.split("[")[0]))[_index(k)]) for k in multi.labels],
                converged=multi.converged, segments=multi.extra["shooting"]["segments"], json=multi.to_json(),
                adequate=multi.analysis.adequate)


def test_clamped_multiple_shooting_equals_single_shooting():
    run = clamped_fits()
    assert run["converged"] and run["segments"] == 3
    # The result file says what ran: the segments' steps (adaptive here), every penalty round.
    data = run["json"]
    assert data["status"] == "converged" and data["steps"] == [data["shooting"]["steps"]]
    assert data["steps"][0]["kind"] == "adaptive"
    last = [r for r in data["rounds"] if r["noise_round"] == data["rounds"][-1]["noise_round"]]
    assert [r["iterations"] for r in last] == [r["iterations"] for r in data["shooting"]["rounds"]]
    assert data["iterations"] == data["iterations_total"] == sum(r["iterations"] for r in data["rounds"]) == sum(data["iterations_per_round"])
    # The noise model's sigmas, re-estimated from the stitched residuals, weigh the outputs.
    assert data["covariance_from"] == "noise sigmas" and len(data["iterations_per_round"]) >= 2
    assert {n["source"] for n in data["noise"][0].values()} == {"estimated"}
    assert all(0.9 < n["rms_ratio"] < 1.1 for n in data["noise"][0].values()), data["noise"]
    for label, m, s, se_m, se_s in zip(run["labels"], run["multi"], run["single"], run["multi_se"], run["single_se"]):
        assert abs(m - s) / se_s < 0.1, (label, m, s, se_s)
        assert se_m == pytest.approx(se_s, rel=0.05), label


def test_robust_multiple_shooting_equals_robust_single_shooting():
    """Four spikes of 15-30 sigma on the laser: the Huber fit by multiple shooting is the Huber
    fit by single shooting with the initial state free (the same M-estimate once the defects
    vanish), its sandwich standard errors with the segment states eliminated are that fit's
    with the initial state among the unknowns, it finds the spikes, and it holds the truth."""
    run = clamped_fits("huber", spikes=True)
    assert run["converged"]
    data = run["json"]
    outliers = data["robust"]["logs"][0]
    assert data["robust"]["loss"] == "huber:1.345"
    t = np.arange(241) / 400.0
    np.testing.assert_allclose(sorted(outliers["w1_tip"]["outlier_times"]), t[sorted(SPIKES)], atol=1e-12)
    assert outliers["w2_tip"]["outliers"] == 0
    # The reweighting rounds ran until the weights settled.
    assert len(data["iterations_per_round"]) >= 3
    for label, m, s, se_m, se_s, true in zip(run["labels"], run["multi"], run["single"], run["multi_se"],
                                             run["single_se"], run["truth"]):
        print(f"robust {label}: multiple {m:.6g} +- {se_m:.3g}, single {s:.6g} +- {se_s:.3g}, truth {true:.6g}")
        assert abs(m - s) / se_s < 0.1, (label, m, s, se_s)
        assert se_m == pytest.approx(se_s, rel=0.05), label
        assert abs(m - true) < 3 * se_m, (label, m, true, se_m)
    # The residual analysis tests the clipped residuals: the down-weighted spikes do not fail it.
    assert run["adequate"], data["residual_analysis"]["summary"]


# --- closed loop: the known controller in the simulation -----------------------------------------


def test_closed_loop_fit_with_the_gains_file(motor_log, tmp_path, capsys):
    # On the balancing log, with beam 1's zeta and gamma off the defaults, a fit of K_t, K_B
    # alone is biased by that misfit (K_t 0.023953, 5.4 standard errors; the same at rtol
    # 1e-9, so no solver floor), and freeing all four from the defaults found another
    # minimum of the 1 s closed loop (K_B -> 0, fit of w2_tip 23 %).
    from twfbip_cli.main import main
    from twfbip_jax.control.digital import save_controller

    gains = tmp_path / "gains.json"
    # The controller of the 10 s run the log was cut from: its dither chirp sweeps over 10 s
    # (a gains file for 1 s is another dither, and the fit put that misfit into K_B -> 0).
    save_controller(gains, tj.SCENARIOS["balance"].controller(tj.Params.paper(N_MODES), 10.0), N_MODES)
    out = tmp_path / "closed.json"
    rc = main(["fit", motor_log, "--rig", "robot", "--modes", "1", "--free", "K_t,K_B", "--policy", str(gains),
               "--y0", "theta1=0.03", "--y0", "theta2=0.02", "--out", str(out), "--quiet"])
    assert rc == 0, capsys.readouterr().err
    data = json.loads(out.read_text())
    for name in ("K_t", "K_B"):
        assert abs(data["estimates"][name] - TRUTH[name]) < 3 * data["stderr"][name], (name, data["estimates"][name])


def test_simulate_balance_writes_held_voltages_and_gains(tmp_path):
    from sysid.data.logs import load_log
    from twfbip_cli.main import main
    from twfbip_jax.control.digital import load_controller

    csv, gains = tmp_path / "balance.csv", tmp_path / "gains.json"
    rc = main(["simulate", "--scenario", "balance", "--modes", "1", "--t1", "0.05", "--samples", "21",
               "--solver", "tsit5", "--rtol", "1e-6", "--out", str(csv), "--save-policy", str(gains)])
    assert rc == 0
    log = load_log(str(csv))
    assert log.motor is not None and np.all(log.motor[0:-1:2] == log.motor[1::2])  # two samples per tick
    assert load_controller(gains, 1).rate == 200.0
    assert main(["simulate", "--scenario", "balance", "--modes", "1", "--t1", "0.05", "--samples", "12"]) == 2


def test_timestamps_rounded_as_daqs_write_them_are_uniform():
    """Times stored in float32 or written with six decimals lie within rounding of a uniform grid
    and are cut as one; a jittered clock (1 % of an interval) is refused with how far off it is."""
    from sysid.data.logs import Log
    from sysid.problem.experiment import Experiment

    def cut(t):
        log = Log("times.csv", t, np.zeros((t.size, 2)), None, {"w1_tip": np.zeros(t.size)})
        return shooting.layout(Experiment(log, model=tj.Model(rig=tj.Clamped()), n_modes=1), 0.1)

    exact = np.arange(3001) / 1000.0
    assert cut(exact) == cut(exact.astype(np.float32).astype(float)) == shooting.Layout(100, 30, 3001)
    assert cut(np.round(np.arange(901) / 300.0, 6)) == shooting.Layout(30, 30, 901)
    jittered = exact + np.random.default_rng(0).uniform(-1e-5, 1e-5, exact.size)
    with pytest.raises(shooting.ShootingError, match=r"up to 1\.\d+ % of the mean interval.*resample") as info:
        cut(jittered)
    assert info.value.reason == "uniform"
