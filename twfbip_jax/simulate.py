"""Time integration with diffrax, and the physical outputs of a run.

`simulate` is a pure function of arrays: parameters, inputs, initial state,
output times and tolerances are runtime values, so new values never recompile;
only the structure (rig, basis, options, solver, number of modes and of output
samples, `max_steps`) is static. It composes with `jax.vmap`, `jax.grad` and
`jax.jacfwd`. `simulate_batch` runs a leading batch axis in chunks.
"""

from __future__ import annotations

import math
from typing import Mapping

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int

from .coordinates import coordinate_names, n_coordinates
from .dynamics import Model, System, accelerations, constraint_row, total_energy, vector_field
from .kinematics import tip_deflection
from .params import Params
from .rigs import get_rig
from .basis import get_basis

SOLVERS = {
    "tsit5": diffrax.Tsit5,
    "dopri5": diffrax.Dopri5,
    "dopri8": diffrax.Dopri8,
    "kvaerno5": diffrax.Kvaerno5,
    "kencarp4": diffrax.KenCarp4,
}
# "recursive": reverse mode (jax.grad), checkpointed; "forward": forward mode
# (jax.jvp / jax.jacfwd), cheaper when parameters are few, as in a fit's Jacobian.
ADJOINTS = {"recursive": diffrax.RecursiveCheckpointAdjoint, "forward": diffrax.ForwardMode}
DEFAULT_SOLVER = "dopri8"  # measured: fewest steps and least time at n = 2 and n = 8 (BENCHMARKS.md)
DEFAULT_TILT_LIMIT = math.pi / 2  # rad: the beam lies on the ground


class SimulationError(RuntimeError):
    """The ODE solver failed (too many steps, step size collapse, non-finite state)."""


class Simulation(eqx.Module):
    """The result of `simulate`: samples at `t` and the derived physical outputs.

    Shapes: `K` samples, `N = 2n + 5` coordinates. Samples after a fall (`t > t_fall`)
    are NaN and `valid` is False there.

    t `(K,)` [s]; q, q_dot `(K, N)` full coordinates (see `coordinate_names`) [m, rad]
    and rates; tip_deflection `(K, 2)` `w_j(L)` [m]; lateral_force `(K,)` `F_s`,
    positive to the left [N]; motor_voltage, motor_current, motor_torque `(K, 2)`
    [V, A, N m]; piezo_voltage `(K, 2)` [V]; energy `(K,)` `T + U` [J];
    constraint `(K,)` `sin(phi) X_dot - cos(phi) Y_dot` [m/s]; valid `(K,)`;
    fell: a base tilt passed `tilt_limit`; t_fall [s] (inf if not); n_steps.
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


def initial_state(n: int, values: Mapping[str, float] | None = None) -> Float[Array, " S"]:
    """Full state `(q, q_dot)` of length `2(2n+5)`, zero but for the named entries."""
    names = coordinate_names(n)
    names = names + [f"{c}_dot" for c in names]
    y = np.zeros(len(names))
    for name, value in (values or {}).items():
        if name not in names:
            raise ValueError(
                f"unknown initial coordinate {name!r}; valid: {', '.join(names[: len(names) // 2])} "
                "(rates add _dot)"
            )
        y[names.index(name)] = float(value)
    return jnp.asarray(y)


def _reduce_state(y0_full, E: np.ndarray, model: Model, n: int):
    """Rig state from a full state; concrete inputs are checked for consistency."""
    N = n_coordinates(n)
    E_pinv = np.linalg.pinv(E)
    q0, qd0 = y0_full[:N], y0_full[N:]
    y0 = jnp.concatenate([E_pinv @ q0, E_pinv @ qd0])
    if not isinstance(y0_full, jax.core.Tracer):
        y_np = np.asarray(y0_full)
        back = np.concatenate([E @ (E_pinv @ y_np[:N]), E @ (E_pinv @ y_np[N:])])
        bad = np.flatnonzero(np.abs(back - y_np) > 1e-12 * (1 + np.abs(y_np)))
        if bad.size:
            names = coordinate_names(n)
            names = names + [f"{c}_dot" for c in names]
            raise ValueError(
                f"initial state not allowed on the {model.rig.name!r} rig: "
                f"{', '.join(names[i] for i in bad)} must be "
                + ("zero (locked)" if model.rig.name == "clamped" else "zero or tied to side 1")
            )
        if model.rig.nonholonomic:
            slip = float(np.asarray(constraint_row(jnp.asarray(y_np[:N])) @ y_np[N:]))
            if abs(slip) > 1e-12:
                raise ValueError(
                    f"initial velocity violates the no-slip constraint: sin(phi) X_dot - cos(phi) Y_dot = {slip:g}, "
                    "expected 0 (set X_dot and Y_dot along the heading)"
                )
    return y0


def _outputs(system: System, t, y_r, valid):
    E = jnp.asarray(system.embedding)
    k = y_r.shape[0] // 2
    q_r, q_r_dot = y_r[:k], y_r[k:]
    _, lam, extras = accelerations(t, q_r, q_r_dot, system)
    q, q_dot = E @ q_r, E @ q_r_dot
    nan = jnp.nan
    out = dict(
        q=q,
        q_dot=q_dot,
        tip_deflection=tip_deflection(q, system.params, system.integrals),
        lateral_force=-lam,
        energy=total_energy(q, q_dot, system),
        constraint=constraint_row(q) @ q_dot,
        **extras,
    )
    return jax.tree_util.tree_map(lambda v: jnp.where(valid, v, nan), out)


@eqx.filter_jit
def _solve(model: Model, params: Params, piezo, motor, y0, ts, t0, t1, rtol, atol, dt0, tilt_limit, solver_name: str, max_steps: int, use_event: bool, adjoint: str, locate_fall: bool):
    # Built inside the compiled function: the modal integrals are computed once per
    # call (per parameter set under vmap), outside the time loop.
    system = System.build(model, params, piezo, motor)
    E = jnp.asarray(system.embedding)
    solver = SOLVERS[solver_name]()
    event = None
    if use_event:
        def fallen(t, y, args, **kwargs):
            q = E @ y[: y.shape[0] // 2]
            return tilt_limit - jnp.max(jnp.abs(q[3:5]))

        # Without a root finder the run stops at the end of the step that crossed the limit.
        root_finder = optx.Newton(rtol=1e-10, atol=1e-12) if locate_fall else None
        event = diffrax.Event(fallen, root_finder=root_finder)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field),
        solver,
        t0=t0,
        t1=t1,
        dt0=dt0,
        y0=y0,
        args=system,
        saveat=diffrax.SaveAt(ts=ts, t1=True),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        max_steps=max_steps,
        event=event,
        adjoint=ADJOINTS[adjoint](),
        throw=False,
    )
    # With SaveAt(ts=ts, t1=True) diffrax stores the requested samples reached, then
    # the final state, then inf padding: after an event the final state sits right
    # after the last sample before it.
    K = ts.shape[0]
    n_saved = jnp.sum(jnp.isfinite(sol.ts)) - 1
    t_end = sol.ts[n_saved]
    y_end = sol.ys[n_saved]
    ys = sol.ys[:K]
    fell = sol.result == diffrax.RESULTS.event_occurred
    ok = (sol.result == diffrax.RESULTS.successful) | fell
    valid = jnp.arange(K) < n_saved
    # Replace unsaved samples by the last state before evaluating outputs, so that
    # neither the forward values nor the gradients see diffrax's inf padding.
    ys_safe = jnp.where(valid[:, None], ys, y_end[None, :])
    out = jax.vmap(lambda t, y, v: _outputs(system, t, y, v))(ts, ys_safe, valid)
    return out, valid, fell, jnp.where(fell, t_end, jnp.inf), sol.stats["num_steps"], ok, sol.result._value


def simulate(
    params: Params,
    piezo=None,
    motor=None,
    *,
    rig="robot",
    t1: float = 2.0,
    ts=None,
    n_samples: int = 201,
    y0=None,
    solver: str = DEFAULT_SOLVER,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    dt0: float | None = None,
    max_steps: int = 200_000,
    tilt_limit: float | None = DEFAULT_TILT_LIMIT,
    motor_reaction: bool = False,
    self_weight_stiffness: bool = False,
    basis: str = "uniform",
    adjoint: str = "recursive",
    locate_fall: bool = True,
    check: bool = True,
) -> Simulation:
    """Simulate the robot from rest (or `y0`) to `t1`, sampled at `ts`.

    Args:
        params: the physical parameters (`Params.paper()` for MODEL.md's).
        piezo: piezo voltage signal (`signals.py`); None for 0 V.
        motor: motor voltage policy (`policies.py`); None for unpowered motors.
        rig: "robot", "clamped" or "planar" (`rigs.py`).
        t1: end time [s]; ts: output times in [0, t1] (default `n_samples` evenly
            spaced from 0 to t1 inclusive).
        y0: full initial state `(q, q_dot)` of length `2(2n+5)` (`initial_state`), or
            a dict of named coordinates/rates; default rest.
        solver: one of `SOLVERS`; rtol, atol: tolerances of the PID step-size controller.
        tilt_limit: stop when `|theta_j|` reaches it [rad] (`fell`, `t_fall`); None: never.
        locate_fall: find the fall time by root finding; False stops at the end of the
            step that crossed the limit (cheaper; needed inside `shard_map`).
        motor_reaction, self_weight_stiffness, basis: modelling options (docs/model.md).
        adjoint: "recursive" for `jax.grad` (reverse mode), "forward" for `jax.jacfwd`/`jvp`.
        check: raise `SimulationError` when the solver fails. Under `jit`/`vmap`/`grad`
            tracing a Python exception is impossible; then failed samples are NaN
            and `valid` is False, which the caller must check.
    """
    if adjoint not in ADJOINTS:
        raise ValueError(f"unknown adjoint {adjoint!r}; expected one of {', '.join(ADJOINTS)}")
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; expected one of {', '.join(SOLVERS)}")
    model = Model(
        rig=get_rig(rig), basis=get_basis(basis),
        motor_reaction=bool(motor_reaction), self_weight_stiffness=bool(self_weight_stiffness),
    )
    n = params.n_modes
    E = model.rig.embedding(n)
    if y0 is None:
        y0 = initial_state(n)
    elif isinstance(y0, Mapping):
        y0 = initial_state(n, y0)
    y0 = jnp.asarray(y0, dtype=float)
    if y0.shape != (2 * n_coordinates(n),):
        raise ValueError(f"y0 must have shape ({2 * n_coordinates(n)},) = 2(2n+5) for n = {n}, got {y0.shape}")
    y0_r = _reduce_state(y0, E, model, n)
    if ts is None:
        ts = jnp.linspace(0.0, t1, n_samples)
    ts = jnp.asarray(ts, dtype=float)
    f = lambda v: jnp.asarray(v, dtype=float)
    use_event = tilt_limit is not None and model.rig.name != "clamped"
    out, valid, fell, t_fall, n_steps, ok, code = _solve(
        model, params, piezo, motor, y0_r, ts, f(0.0), f(t1), f(rtol), f(atol), None if dt0 is None else f(dt0),
        f(DEFAULT_TILT_LIMIT if tilt_limit is None else tilt_limit), solver, int(max_steps), use_event, adjoint, bool(locate_fall),
    )
    if check and not isinstance(ok, jax.core.Tracer) and not bool(np.all(np.asarray(ok))):
        codes = np.unique(np.asarray(code)[~np.asarray(ok)])
        reasons = {int(diffrax.RESULTS.max_steps_reached._value): f"max_steps = {max_steps} reached (raise max_steps, loosen rtol/atol, or use an implicit solver)"}
        msg = "; ".join(reasons.get(int(c), f"diffrax result code {int(c)} (step size collapsed or state became non-finite)") for c in codes)
        raise SimulationError(f"simulation failed ({solver}, rtol={rtol}, atol={atol}): {msg}")
    return Simulation(t=ts, valid=valid, fell=fell, t_fall=t_fall, n_steps=n_steps, **out)


def simulate_batch(
    params: Params, piezo=None, motor=None, *, chunk_size: int = 256, batched_inputs: bool = False,
    check: bool = True, **kwargs,
) -> Simulation:
    """`simulate` over a leading batch axis of `params` (and of `piezo`/`motor` if batched).

    Every array leaf of `params` must have the batch axis (`stack_params`); with
    `batched_inputs=True` the leaves of `piezo` and `motor` have it too. Chunks of
    `chunk_size` runs go through one compiled, vmapped solve (`jax.lax.map` with
    `batch_size`), which bounds memory. Other keywords go to `simulate`.
    """
    if batched_inputs:
        xs = (params, piezo, motor)
        one = lambda args: simulate(*args, check=False, **kwargs)
    else:
        xs = params
        one = lambda p: simulate(p, piezo, motor, check=False, **kwargs)
    result = jax.lax.map(one, xs, batch_size=chunk_size)
    if check:
        n_bad = int(np.sum(~np.asarray(result.valid).all(axis=-1) & ~np.asarray(result.fell)))
        if n_bad:
            raise SimulationError(f"{n_bad} of {np.asarray(result.valid).shape[0]} runs failed in the solver")
    return result
