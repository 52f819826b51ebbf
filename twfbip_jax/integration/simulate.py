"""Time integration with diffrax, and the physical outputs of a run.

`simulate(params, piezo, motor, *, model, options, ...)` is a pure function of
arrays: parameters, inputs, initial state, output times and tolerances are
runtime values, so new values never recompile; only the structure (`Model`, the
solver and adjoint of `SolverOptions`, `max_steps`, the number of modes and of
output samples) is static. It composes with `jax.vmap`, `jax.grad` and
`jax.jacfwd`. `simulate_batch` runs a leading batch axis in chunks, compiled
once per structure and shape.

Every run goes through one `diffeqsolve` (`integrate`), whatever drives the motors:
a continuous policy, logged voltages, or a digital controller whose held voltage
rides in the state and is resampled at its ticks (`resampled.py`). `integrate`
returns the states (`Trajectory`); `simulation` evaluates the outputs on them;
`simulate_system` is the two in turn, for `simulate` and for multiple shooting's segments.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
from typing import Mapping

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int, PyTree

from twfbip_jax.structure.coordinates import coordinate_names
from twfbip_jax.eom.dynamics import System, accelerations, constraint_row, total_energy, vector_field
from twfbip_jax.integration import modal_split, program_cache
from twfbip_jax.integration.exact import solve_linear
from twfbip_jax.inputs.signals import uniform_samples
from twfbip_jax.integration.fixed_steps import StepToJumps
from twfbip_jax.physics.kinematics import forward_speed, tip_deflection
from twfbip_jax.structure.model import Model
from twfbip_jax.integration.options import DEFAULT_TILT_LIMIT, SolverOptions
from twfbip_jax.integration.resampled import Resampled
from twfbip_jax.integration.solver_choice import resolve as resolve_solver
from twfbip_jax.structure.outputs import output_columns
from twfbip_jax.physics.params import Params
from twfbip_jax.physics.sensors import encoder_angles, gauge_strain, tip_specific_force
from twfbip_jax.inputs.signals import join_jump_times
from twfbip_jax.structure.state import full_state, reduce_state


class SimulationError(RuntimeError):
    """The ODE solver failed (too many steps, step size collapse, non-finite state)."""


class SolveStatus(enum.IntEnum):
    """How one solve ended (our codes: diffrax's own are private)."""

    SUCCESSFUL = 0
    FELL = 1  # a base tilt reached the tilt limit: a terminating event, not a failure
    MAX_STEPS = 2
    FAILED = 3  # step size collapsed or the state became non-finite
    INVALID_PARAMS = 4  # a parameter outside its constraint (under vmap): not integrated


def _status(result) -> Int[Array, ""]:
    R = diffrax.RESULTS
    return jnp.select(
        [result == R.successful, result == R.event_occurred, result == R.max_steps_reached],
        [SolveStatus.SUCCESSFUL, SolveStatus.FELL, SolveStatus.MAX_STEPS],
        SolveStatus.FAILED,
    )


class Simulation(eqx.Module):
    """The result of `simulate`: samples at `t` and the derived physical outputs.

    Shapes: `K` samples, `N = 2n + 5` coordinates. Samples after a fall (`t > t_fall`)
    are NaN and `valid` is False there.

    t `(K,)` [s]; q, q_dot `(K, N)` full coordinates (see `coordinate_names`) [m, rad]
    and rates; tip_deflection `(K, 2)` `w_j(L)` [m]; lateral_force `(K,)` `F_s`,
    positive to the left [N]; motor_voltage, motor_current, motor_torque `(K, 2)`
    [V, A, N m]; piezo_voltage `(K, 2)` [V]; energy `(K,)` `T + U` [J];
    constraint `(K,)` `sin(phi) X_dot - cos(phi) Y_dot` [m/s]; travel `(K,)` distance
    rolled along the heading since t = 0 [m]; the sensors (`sensors.py`): strain `(K, 2)`
    at `x_gauge` [-], tip_specific_force `(K, 2)` the tip accelerometers [m/s^2],
    encoder `(K, 2)` wheel angle relative to the base since t = 0 [rad]; valid `(K,)`;
    fell: a base tilt passed `tilt_limit`; t_fall [s] (inf if not); n_steps. A field
    that `simulate(..., fields=...)` was not asked for is None.
    """

    t: Float[Array, " K"]
    q: Float[Array, "K N"]
    q_dot: Float[Array, "K N"]
    tip_deflection: Float[Array, "K 2"]
    lateral_force: Float[Array, " K"]
    motor_voltage: Float[Array, "K 2"]
    motor_current: Float[Array, "K 2"]
    motor_torque: Float[Array, "K 2"]
    piezo_voltage: Float[Array, "K 2"]
    energy: Float[Array, " K"]
    constraint: Float[Array, " K"]
    travel: Float[Array, " K"]
    strain: Float[Array, "K 2"]
    tip_specific_force: Float[Array, "K 2"]
    encoder: Float[Array, "K 2"]
    valid: Bool[Array, " K"]
    fell: Bool[Array, ""]
    t_fall: Float[Array, ""]
    n_steps: Int[Array, ""]

    def coordinate(self, name: str) -> Float[Array, " K"]:
        """One coordinate or rate by name (`theta1`, `phi_dot`, ...)."""
        n = (self.q.shape[-1] - 5) // 2
        names = coordinate_names(n)
        base = name[:-4] if name.endswith("_dot") else name
        if base not in names:
            raise KeyError(f"unknown coordinate {name!r}; valid: {', '.join(names)} (rates add _dot)")
        arr = self.q_dot if name.endswith("_dot") else self.q
        return arr[..., names.index(base)]

    def output(self, name: str) -> Float[Array, " K"]:
        """One column by its name in `outputs.output_table` (`w1_tip`, `Fs`, `i2`, ...)."""
        return output_columns(self, (name,))[..., 0]


def initial_state(n: int, values: Mapping[str, float] | None = None, model: Model | None = None) -> Float[Array, " S"]:
    """Full state `(q, q_dot)` of length `2(2n+5)`, zero but for the named entries (`state.full_state`)."""
    return jnp.asarray(full_state((model or DEFAULT_MODEL).rig, n, values))


def _applying(system: System, held) -> System:
    """`system` with its motor policy applying the value `held` (a continuous policy holds nothing)."""
    return system if held is None else dataclasses.replace(system, motor=system.motor.holding(held))


def _field(t, y, system: System):
    """The vector field on `(y_r, travel, held)`: the state, the distance rolled along the
    heading, and the value a sampled motor policy holds between its ticks (None if none).

    `travel` is the one nonholonomic quantity the encoders need (`sensors.encoder_angles`);
    it feeds nothing back, so the step-size controller leaves it out of its error norm
    (`_state_norm`) and the state's steps are those of the plain vector field. Its
    quadrature by the same Runge-Kutta stages is as accurate as the state itself. The
    held value does not move between ticks; at a tick `_resample` replaces it.
    """
    y_r, _, held = y
    system = _applying(system, held)
    k = y_r.shape[0] // 2
    E = jnp.asarray(system.embedding)
    return vector_field(t, y_r, system), forward_speed(E @ y_r[:k], E @ y_r[k:]), jax.tree.map(jnp.zeros_like, held)


# What the solver calls: diffrax traces the field at each of its uses (five per solve,
# counted), and a jitted function's trace is cached on its arguments' shapes and static
# parts, so the later ones reuse the first. XLA inlines the call: the compiled program has
# the same operations (tests/test_compile_sharing.py counts the traces).
_traced_field = eqx.filter_jit(_field)


def _sample(system: System, t, y_r, held):
    """What the motor policy holds from `t` on in state `y_r` (`AbstractPolicy.sample`)."""
    E = jnp.asarray(system.embedding)
    k = y_r.shape[0] // 2
    return system.motor.sample(t, held, E @ y_r[:k], E @ y_r[k:], system.params)


def _resample(t, y, system: System):
    """The state at the start of a step, with a new sample of the motor policy past a tick (`Resampled`)."""
    y_r, travel, held = y
    return y_r, travel, _sample(system, t, y_r, held)


def _state_norm(error):
    return optx.rms_norm(error[0])


#: The fields of a `Simulation` that `simulate(..., fields=...)` may leave out: everything but
#: the times, the coordinates and rates, and the run's flags, which are always there.
OPTIONAL_FIELDS: tuple[str, ...] = (
    "tip_deflection", "lateral_force", "motor_voltage", "motor_current", "motor_torque", "piezo_voltage",
    "energy", "constraint", "travel", "strain", "tip_specific_force", "encoder",
)


def output_fields(fields=None) -> tuple[str, ...]:
    """The optional fields to compute, in `OPTIONAL_FIELDS`' order (None: all of them).

    The order is canonical, so that the same set compiles to the same program whatever
    order it was asked in."""
    if fields is None:
        return OPTIONAL_FIELDS
    if isinstance(fields, str):
        fields = (fields,)
    unknown = [f for f in fields if f not in OPTIONAL_FIELDS and f not in ("q", "q_dot")]
    if unknown:
        raise ValueError(f"fields: unknown Simulation field(s) {', '.join(map(repr, unknown))}; "
                         f"expected among {', '.join(OPTIONAL_FIELDS)} (q and q_dot are always computed)")
    return tuple(f for f in OPTIONAL_FIELDS if f in fields)


def _outputs(system: System, q0, t, y_r, travel, held, valid, fields: tuple[str, ...]):
    # A sample at a tick shows the value held from it on (the end of a run may be a tick
    # that no step after it has sampled yet).
    system = _applying(system, _sample(system, t, y_r, held))
    E = jnp.asarray(system.embedding)
    k = y_r.shape[0] // 2
    q_r, q_r_dot = y_r[:k], y_r[k:]
    q, q_dot = E @ q_r, E @ q_r_dot
    p, I = system.params, system.integrals
    # Only the fields asked for are traced: the accelerations behind the lateral force and
    # the tip accelerometers are most of the compile of a run's outputs (BENCHMARKS.md),
    # and a fit or a test log needs only its own columns.
    dynamics = functools.cache(lambda: accelerations(t, q_r, q_r_dot, system))
    q_ddot = lambda: E @ dynamics()[0]
    make = dict(
        tip_deflection=lambda: tip_deflection(q, p, I),
        lateral_force=lambda: -dynamics()[1],
        energy=lambda: total_energy(q, q_dot, system),
        constraint=lambda: constraint_row(q) @ q_dot,
        travel=lambda: travel,
        strain=lambda: gauge_strain(q, p, I),
        tip_specific_force=lambda: tip_specific_force(q, q_dot, q_ddot(), p, I),
        encoder=lambda: encoder_angles(q, q0, travel, p),
        **{name: (lambda name=name: dynamics()[2][name])
           for name in ("motor_voltage", "motor_current", "motor_torque", "piezo_voltage")},
    )
    out = dict(q=q, q_dot=q_dot, **{name: make[name]() for name in fields})
    return jax.tree_util.tree_map(lambda v: jnp.where(valid, v, jnp.nan), out)


OUTPUT_CHUNK = 256  # samples per step of the output evaluation of a long record
OUTPUT_CHUNK_ABOVE = 4096  # records longer than this are evaluated in chunks
DEFAULT_MODEL = Model()
DEFAULT_OPTIONS = SolverOptions()


class Trajectory(eqx.Module):
    """One solve (`integrate`): the states at the samples `ts` and at its end.

    y0 `(R,)`: the reduced state at t = 0. ys `(K, R)`: reduced states; travel `(K,)`
    [m]; held: what a sampled motor policy holds at each sample (None for a continuous
    one). Samples the solve did not reach (after a fall or a failure) hold the last
    state, so that neither values nor gradients see diffrax's inf padding, and `valid`
    is False there. y_end: the state at `t1`, or at the fall; NaN where the solve
    failed. t_end [s]: where it ended. status: `SolveStatus`.
    """

    y0: Float[Array, " R"]
    ts: Float[Array, " K"]
    ys: Float[Array, "K R"]
    travel: Float[Array, " K"]
    held: PyTree
    valid: Bool[Array, " K"]
    y_end: Float[Array, " R"]
    t_end: Float[Array, ""]
    status: Int[Array, ""]
    n_steps: Int[Array, ""]


# Jitted: programs that differ only in the outputs they evaluate (a fit's grid check asks
# for its columns, its summary for every field) share one trace of the solve, which is
# most of a program's tracing; XLA inlines the call.
@eqx.filter_jit
def integrate(
    system: System, options: SolverOptions, y0_r: Float[Array, " R"], ts: Float[Array, " K"], t1, *,
    tolerances=None, tilt_limit=None,
) -> Trajectory:
    """Integrate `system` from `y0_r` at t = 0 to `t1`, sampled at `ts`: the one `diffeqsolve`.

    `tolerances`: `(rtol, atol, dt0)` as runtime values (default `options`' own).
    `tilt_limit` [rad]: stop when a base tilt reaches it (a terminating event; None: no
    event). Steps are `options.step_ts` (fixed), else adaptive, stepping exactly to the
    inputs' jumps (`_controller`); a sampled motor policy (`DigitalController`) takes its
    samples at its ticks, which are among those jumps (`resampled.Resampled`). With
    `options.exact` a linear rig is solved exactly at `ts` instead (`exact.py`). Python
    numbers in `tolerances`, `tilt_limit` and `t1` are static arguments of the jitted call
    (one trace per value); `_solve` and multiple shooting pass the tolerances as arrays.
    """
    if options.exact:
        return _integrate_exact(system, y0_r, ts)
    rtol, atol, dt0 = (options.rtol, options.atol, options.dt0) if tolerances is None else tolerances
    if options.step_ts is not None:
        dt0 = None  # fixed steps leave no first step to choose
    E = jnp.asarray(system.embedding)
    t0 = jnp.zeros_like(jnp.asarray(t1, dtype=float))
    held0 = _sample(system, t0, y0_r, None)
    # The automatic choice is made here, from static structure (`solver_choice`).
    base_solver = resolve_solver(options.solver, system.model, system.params.n_modes, options.rtol)
    solver = base_solver if held0 is None else Resampled(base_solver, _resample)
    event = None
    if tilt_limit is not None:
        def fallen(t, y, args, **kwargs):
            y_r = y[0]
            q = E @ y_r[: y_r.shape[0] // 2]
            return tilt_limit - jnp.max(jnp.abs(q[3:5]))

        # Without a root finder the run stops at the end of the step that crossed the limit.
        root_finder = optx.Newton(rtol=1e-10, atol=1e-12) if options.locate_fall else None
        event = diffrax.Event(fallen, root_finder=root_finder)
    sol = diffrax.diffeqsolve(
        modal_split.terms(_traced_field, system, base_solver),
        solver,
        t0=t0,
        t1=t1,
        dt0=dt0,
        y0=(y0_r, t0, held0),
        args=system,
        saveat=diffrax.SaveAt(ts=ts, t1=True),
        stepsize_controller=_controller(options, system, rtol, atol),
        max_steps=options.max_steps,
        event=event,
        adjoint=options.adjoint,
        throw=False,
    )
    # With SaveAt(ts=ts, t1=True) diffrax stores the requested samples reached, then
    # the final state, then inf padding: after an event the final state sits right
    # after the last sample before it.
    K = ts.shape[0]
    n_saved = jnp.sum(jnp.isfinite(sol.ts)) - 1
    end = jax.tree.map(lambda a: a[n_saved], sol.ys)
    valid = jnp.arange(K) < n_saved
    # Unsaved samples take the last state before any output is evaluated.
    ys, travel, held = jax.tree.map(
        lambda a, e: jnp.where(valid.reshape((K,) + (1,) * (a.ndim - 1)), a[:K], e[None]), sol.ys, end)
    status = _status(sol.result)
    failed = (status != SolveStatus.SUCCESSFUL) & (status != SolveStatus.FELL)
    return Trajectory(y0=y0_r, ts=ts, ys=ys, travel=travel, held=held, valid=valid,
                      y_end=jnp.where(failed, jnp.nan, end[0]), t_end=sol.ts[n_saved], status=status,
                      n_steps=sol.stats["num_steps"])


def _integrate_exact(system: System, y0_r, ts) -> Trajectory:
    """`integrate` by the exact solution of a linear rig (`exact.solve_linear`), from t = 0 = `ts[0]` to `ts[-1]`."""
    ys = solve_linear(system, y0_r, ts)
    ok = jnp.all(jnp.isfinite(ys))
    K = ts.shape[0]
    # A linear rig's bases are locked: nothing rolls.
    return Trajectory(y0=y0_r, ts=ts, ys=ys, travel=jnp.zeros(K, dtype=ys.dtype), held=None,
                      valid=jnp.full(K, True), y_end=jnp.where(ok, ys[-1], jnp.nan), t_end=ts[-1],
                      status=jnp.where(ok, SolveStatus.SUCCESSFUL, SolveStatus.FAILED), n_steps=jnp.asarray(K - 1))


def simulation(system: System, trajectory: Trajectory, valid=None, fields=None) -> Simulation:
    """The `Simulation` of `trajectory` (outputs evaluated with `system`'s inputs; `valid`:
    the samples to keep, default those the solve reached; `fields`: the optional fields
    to compute, default all, the others None). The encoders count from the state at t = 0."""
    fields = output_fields(fields)
    valid = trajectory.valid if valid is None else valid
    ts, ys, travel, held = trajectory.ts, trajectory.ys, trajectory.travel, trajectory.held
    E = jnp.asarray(system.embedding)
    q0 = E @ trajectory.y0[: ys.shape[1] // 2]
    K = ts.shape[0]
    # Evaluating the outputs needs the accelerations (autodiff temporaries of ~25 kB
    # per sample at n = 2). Long records go in chunks of samples so that memory does
    # not scale with K; short ones in one vmap, which compiles faster (measured: the
    # chunked form adds ~35 % to the compile of a 201-sample run).
    one = lambda a: _outputs(system, q0, *a, fields)
    args = (ts, ys, travel, held, valid)
    out = jax.lax.map(one, args, batch_size=OUTPUT_CHUNK) if K > OUTPUT_CHUNK_ABOVE else jax.vmap(one)(args)
    fell = trajectory.status == SolveStatus.FELL
    return Simulation(t=ts, valid=valid, fell=fell, t_fall=jnp.where(fell, trajectory.t_end, jnp.inf),
                      n_steps=trajectory.n_steps, **_absent(out))


def simulate_system(
    system: System, options: SolverOptions, y0_r: Float[Array, " R"], ts: Float[Array, " K"], t1, *,
    fields=None, tolerances=None, tilt_limit=None, keep=True,
) -> tuple[Simulation, Trajectory]:
    """One run of a built `system`: `integrate`, then the outputs `fields` (`simulation`) on
    the samples it reached where `keep` (a mask, or True). Returns the run and its states:
    the way `simulate` runs every experiment, and the way multiple shooting runs each
    segment (which needs the state at its end, `Trajectory.y_end`)."""
    trajectory = integrate(system, options, y0_r, ts, t1, tolerances=tolerances, tilt_limit=tilt_limit)
    return simulation(system, trajectory, trajectory.valid & keep, fields), trajectory


def _absent(out: dict) -> dict:
    """`out` with None for each optional field it lacks."""
    return {name: None for name in OPTIONAL_FIELDS} | out


@eqx.filter_jit
def _solve(model: Model, options: SolverOptions, params: Params, piezo, motor, y0, ts, t1, tolerances,
           fields: tuple[str, ...] = OPTIONAL_FIELDS):
    # Built inside the compiled function: the modal integrals are computed once per
    # call (per parameter set under vmap), outside the time loop.
    rtol, atol, dt0, tilt_limit = tolerances
    # Parameters that reached here unchecked (traced under vmap, or set past the
    # constructor) and are out of range would run to the step limit: integrate the
    # paper's values in their place and mark the run invalid.
    admissible = params.admissible()
    params = jax.tree_util.tree_map(
        lambda value, safe: jnp.where(admissible, value, safe), params, Params.paper(params.n_modes)
    )
    system = System.build(model, params, piezo, motor)
    falls = options.tilt_limit is not None and model.rig.can_fall
    sim, trajectory = simulate_system(system, options, y0, ts, t1, fields=fields, tolerances=(rtol, atol, dt0),
                                      tilt_limit=tilt_limit if falls else None, keep=admissible)
    status = jnp.where(admissible, trajectory.status, SolveStatus.INVALID_PARAMS)
    fell = status == SolveStatus.FELL
    run = ("t", "valid", "fell", "t_fall", "n_steps")
    out = {f.name: getattr(sim, f.name) for f in dataclasses.fields(sim)
           if f.name not in run and getattr(sim, f.name) is not None}
    return out, sim.valid, fell, jnp.where(fell, trajectory.t_end, jnp.inf), sim.n_steps, status


def _controller(options: SolverOptions, system: System, rtol, atol):
    """Fixed steps at `options.step_ts`, else the PID controller, stepping exactly to the
    inputs' jumps: an adaptive solver that meets a jump unannounced rejects steps until
    it has bracketed it, and its error estimate there is meaningless."""
    if options.step_ts is not None:
        return StepToJumps(ts=jnp.asarray(options.step_ts, dtype=float))
    # The travel integral rides along without a say in the step size (`_state_norm`).
    pid = diffrax.PIDController(rtol=rtol, atol=atol, norm=_state_norm)
    jumps = join_jump_times(system.piezo, system.motor)
    return pid if jumps is None else diffrax.ClipStepSizeController(pid, jump_ts=jumps)


def _sample_times(t1, ts, n_samples: int):
    """`(t1, ts)` as float arrays; concrete values are checked."""
    if ts is None:
        t1 = 2.0 if t1 is None else t1
        if not isinstance(t1, jax.core.Tracer):
            t1_f = float(t1)
            if not (math.isfinite(t1_f) and t1_f > 0):
                raise ValueError(f"t1 must be a finite end time > 0 s, got {t1!r}")
        if isinstance(n_samples, bool) or not isinstance(n_samples, int) or n_samples < 1:
            raise ValueError(f"n_samples must be an integer >= 1, got {n_samples!r}")
        t1 = jnp.asarray(t1, dtype=float)
        return t1, jnp.linspace(0.0, t1, n_samples)
    ts = jnp.asarray(ts, dtype=float)
    if ts.ndim != 1 or ts.shape[0] < 1:
        raise ValueError(f"ts must be a 1-D array of sample times, got shape {ts.shape}")
    t1 = ts[-1] if t1 is None else jnp.asarray(t1, dtype=float)
    if not isinstance(ts, jax.core.Tracer) and not isinstance(t1, jax.core.Tracer):
        ts_np, t1_f = np.asarray(ts), float(t1)
        if not (np.all(np.isfinite(ts_np)) and math.isfinite(t1_f)):
            raise ValueError("ts and t1 must be finite")
        if not (t1_f > 0 and ts_np[0] >= 0 and np.all(np.diff(ts_np) >= 0) and ts_np[-1] <= t1_f * (1 + 1e-12)):
            raise ValueError(
                f"ts must be non-decreasing within [0, t1] with t1 > 0; got ts in [{ts_np.min():g}, {ts_np.max():g}] s, "
                f"t1 = {t1_f:g} s"
            )
    return t1, ts


def _check_exact(model: Model, ts, t1) -> None:
    """`options.exact` needs a linear rig and samples from 0 to t1 (checked where concrete)."""
    if not model.rig.linear:
        raise ValueError(f"options.exact: the {model.rig.name!r} rig is not linear; only a linear rig (clamped) "
                         "is solved exactly")
    if isinstance(ts, jax.core.Tracer) or isinstance(t1, jax.core.Tracer):
        return
    ts_np = np.asarray(ts)
    if ts_np.size < 2 or ts_np[0] != 0.0 or float(t1) != ts_np[-1] or not uniform_samples(ts_np):
        raise ValueError(f"options.exact: the sample times must be evenly spaced from 0 to t1 (the exact solution "
                         f"steps from sample to sample); got {ts_np.size} samples from {ts_np[0]:g} to "
                         f"{ts_np[-1]:g} s, t1 = {float(t1):g} s")


def program_options(options: SolverOptions, model: Model, n_modes: int) -> SolverOptions:
    """`options` as the compiled solve sees them: `Automatic` resolved at the tolerance, and
    the values `_solve` takes at runtime (rtol, atol, dt0, the tilt limit, in `tolerances`)
    set to fixed stand-ins.

    Equinox's `filter_jit` keys its cache on every non-array leaf, so a Python float in
    `options` would compile one program per tolerance: a fit's grid check ran its adaptive
    solve and its 1e4 times tighter reference as two programs of the same structure.
    Whether `dt0` and the tilt limit are given at all stays: it changes the program.
    """
    solver = resolve_solver(options.solver, model, n_modes, options.rtol)
    return dataclasses.replace(options, solver=solver, rtol=1.0, atol=1.0,
                               dt0=None if options.dt0 is None else 1.0,
                               tilt_limit=None if options.tilt_limit is None else 1.0)


def _prepare(params: Params, motor, model: Model, options: SolverOptions, t1, ts, n_samples, y0):
    """Checked runtime arguments of `_solve`: the motor policy bound to the samples
    (`AbstractPolicy.bind`), reduced initial state, times, tolerances, and the options'
    static part (`program_options`)."""
    if not isinstance(model, Model):
        raise TypeError(f"model must be a twfbip_jax.Model, got {type(model).__name__}")
    if not isinstance(options, SolverOptions):
        raise TypeError(f"options must be a twfbip_jax.SolverOptions, got {type(options).__name__}")
    params.validate()
    n = params.n_modes
    if y0 is None or isinstance(y0, Mapping):
        y0 = full_state(model.rig, n, y0)
    y0_r = reduce_state(model.rig, n, y0)
    t1, ts = _sample_times(t1, ts, n_samples)
    if options.exact:
        _check_exact(model, ts, t1)
    f = lambda v: jnp.asarray(v, dtype=float)
    # The tilt limit is a runtime value; with no limit the event is not built at all.
    tilt = DEFAULT_TILT_LIMIT if options.tilt_limit is None else options.tilt_limit
    # Fixed steps (`step_ts`) leave no first step to choose.
    dt0 = None if options.dt0 is None or options.step_ts is not None else f(options.dt0)
    tolerances = (f(options.rtol), f(options.atol), dt0, f(tilt))
    motor = None if motor is None else motor.bind(ts, t1)
    return motor, y0_r, t1, ts, tolerances, program_options(options, model, n)


def simulate(
    params: Params,
    piezo=None,
    motor=None,
    *,
    model: Model = DEFAULT_MODEL,
    options: SolverOptions = DEFAULT_OPTIONS,
    t1: float | None = None,
    ts=None,
    n_samples: int = 201,
    y0=None,
    check: bool = True,
    fields=None,
) -> Simulation:
    """Simulate the robot from rest (or `y0`) to `t1`, sampled at `ts`.

    Args:
        params: the physical parameters (`Params.paper()` for docs/model.md's defaults).
        piezo: piezo voltage signal (`signals.py`); None for 0 V.
        motor: motor voltage policy (`policies.py`), or a `DigitalController` that holds
            its voltage between ticks (its ticks placed on `ts`, `AbstractPolicy.bind`);
            None for unpowered motors.
        model: rig, basis and modelling switches (`Model`; default the robot, uniform basis).
        options: solver, tolerances, step limit, fall event, adjoint (`SolverOptions`).
        t1: end time [s] (default 2 s, or the last of `ts`); ts: output times in
            [0, t1] (default `n_samples` evenly spaced from 0 to t1 inclusive).
        y0: full initial state `(q, q_dot)` of length `2(2n+5)` (`initial_state`), or
            a dict of named coordinates/rates (`state.full_state`); default rest.
        check: raise `SimulationError` when the solver fails. Under `jit`/`vmap`/`grad`
            tracing a Python exception is impossible; then failed samples are NaN
            and `valid` is False, which the caller must check.
        fields: the optional outputs to compute (names among `OPTIONAL_FIELDS`, such as
            `("tip_deflection",)`; `structure.outputs.fields_for` gives those of some
            columns); the others are None. Default all. `t`, `q`, `q_dot` and the run's
            flags are always there. Fewer fields compile faster: the accelerations behind
            `lateral_force` and `tip_specific_force` are most of a run's output program.
    """
    fields = output_fields(fields)
    motor, y0_r, t1, ts, tolerances, static = _prepare(params, motor, model, options, t1, ts, n_samples, y0)
    args = (model, static, params, piezo, motor, y0_r, ts, t1, tolerances, fields)
    # A stored program skips the Python tracing of the solve in a new process (program_cache.py).
    stored = program_cache.cached_call("simulate", _solve, args)
    out, valid, fell, t_fall, n_steps, status = _solve(*args) if stored is None else stored
    if check and not isinstance(status, jax.core.Tracer):
        codes = np.unique(np.asarray(status))
        failed = [SolveStatus(int(c)) for c in codes if c not in (SolveStatus.SUCCESSFUL, SolveStatus.FELL)]
        if failed:
            reasons = {
                SolveStatus.MAX_STEPS: f"max_steps = {options.max_steps} reached (raise max_steps, loosen rtol/atol, "
                                       "or use an implicit solver)",
                SolveStatus.FAILED: "step size collapsed or the state became non-finite",
                SolveStatus.INVALID_PARAMS: "a parameter is outside its constraint (Params.validate names it)",
            }
            msg = "; ".join(reasons[c] for c in failed)
            raise SimulationError(f"simulation failed ({options.describe()}): {msg}")
    return Simulation(t=ts, valid=valid, fell=fell, t_fall=t_fall, n_steps=n_steps, **_absent(out))


@eqx.filter_jit
def _batch(params, piezo, motor, model, options, ts, t1, y0_r, tolerances, chunk_size: int, batched_inputs: bool,
           fields: tuple[str, ...] = OPTIONAL_FIELDS):
    if batched_inputs:
        xs = (params, piezo, motor)
        one = lambda args: _solve(model, options, args[0], args[1], args[2], y0_r, ts, t1, tolerances, fields)
    else:
        xs = params
        one = lambda p: _solve(model, options, p, piezo, motor, y0_r, ts, t1, tolerances, fields)
    return jax.lax.map(one, xs, batch_size=chunk_size)


def simulate_batch(
    params: Params,
    piezo=None,
    motor=None,
    *,
    model: Model = DEFAULT_MODEL,
    options: SolverOptions = DEFAULT_OPTIONS,
    t1: float | None = None,
    ts=None,
    n_samples: int = 201,
    y0=None,
    chunk_size: int = 256,
    batched_inputs: bool = False,
    check: bool = True,
    fields=None,
) -> Simulation:
    """`simulate` over a leading batch axis of `params` (and of `piezo`/`motor` if batched).

    Every array leaf of `params` must have the batch axis (`stack_params`); with
    `batched_inputs=True` the leaves of `piezo` and `motor` have it too. Chunks of
    `chunk_size` runs go through one vmapped solve (`jax.lax.map` with `batch_size`),
    which bounds memory; the whole is compiled once per structure and shape. `fields`: as
    in `simulate`.
    """
    fields = output_fields(fields)
    motor, y0_r, t1, ts, tolerances, static = _prepare(params, motor, model, options, t1, ts, n_samples, y0)
    out, valid, fell, t_fall, n_steps, status = _batch(
        params, piezo, motor, model, static, ts, t1, y0_r, tolerances, int(chunk_size), bool(batched_inputs), fields
    )
    ts_b = jnp.broadcast_to(ts, valid.shape)
    result = Simulation(t=ts_b, valid=valid, fell=fell, t_fall=t_fall, n_steps=n_steps, **_absent(out))
    if check:
        bad = ~np.isin(np.asarray(status), (SolveStatus.SUCCESSFUL, SolveStatus.FELL))
        if bad.any():
            raise SimulationError(f"{int(bad.sum())} of {bad.size} runs failed in the solver (first: run {int(np.argmax(bad))})")
    return result
