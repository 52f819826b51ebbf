"""Speed and yaw-rate tracking while balancing: an LQR with a moving reference and feed-forward.

The command is a signal like the piezo ones (`signals.py`), its two channels read as
`(forward speed [m/s], yaw rate [rad/s])`, e.g. `Ramp([0.3, 0])` then
`Ramp([0, 0.5], t0=4)`. `drive_reference` integrates it once on the host into a
reference path `(X_r, Y_r, phi_r)`; the controller feeds back the error to that
path in the body frame (along-track distance, heading, forward speed, yaw rate),
so that the LQR's position weight acts as integral action on the speed error, and
adds the steady-state inputs of the linear model (the back-EMF voltage of the
commanded wheel speeds) as feed-forward, so the speed is reached without lag. The
lateral offset from the path is uncontrollable in the linear design; it is steered
out through the heading (`phi_r - lateral_gain * offset`), because a robot on an arc
parallel to the path's would need another speed to keep its along-track place.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from twfbip_jax.structure.coordinates import n_coordinates
from twfbip_jax.physics.params import Params
from twfbip_jax.inputs.policies import INPUTS, MOTOR_INPUTS, AbstractPolicy, LinearFeedback, saturate
from twfbip_jax.inputs.signals import AbstractSignal

REFERENCE_DT = 1e-3  # s: grid of the integrated reference path (trapezoid, error ~ dt^2)
LATERAL_GAIN = 2.0  # rad/m: heading correction per metre of lateral offset (decays at speed x gain 1/s)


def steady_state(A, B, n: int) -> tuple[np.ndarray, np.ndarray]:
    """`(S, F)`: state offsets `S` `(2N, 2)` and inputs `F` `(m, 2)` per unit `(speed, yaw rate)`.

    Solves the linear model's rate equations `A x + B u = dx/dt` for steady motion at
    `X_dot = v`, `phi_dot = omega` (other rates zero), the tilts, beam deflections and
    inputs unknown (least squares: minimum norm where the inputs are redundant).
    """
    N = n_coordinates(n)
    A, B = np.asarray(A), np.asarray(B)
    free = list(range(3, N))  # tilts and modal coordinates: X, Y, phi do not enter A
    rows = list(range(N, 2 * N))  # the acceleration equations
    S, F = np.zeros((2 * N, 2)), np.zeros((B.shape[1], 2))
    for c, rate in enumerate((N + 0, N + 2)):  # X_dot, phi_dot
        rhs = -A[rows, rate]
        M = np.concatenate([A[np.ix_(rows, free)], B[rows]], axis=1)
        z = np.linalg.lstsq(M, rhs, rcond=None)[0]
        S[free, c], F[:, c] = z[: len(free)], z[len(free):]
        S[rate, c] = 1.0
    return S, F


def drive_reference(command: AbstractSignal, t1: float, dt: float = REFERENCE_DT) -> Float[Array, "K 6"]:
    """The command integrated into a path: columns `(t, X_r, Y_r, phi_r, v, omega)` on `[0, t1]`."""
    import jax

    ts = np.linspace(0.0, float(t1), int(np.ceil(float(t1) / dt)) + 1)
    vw = np.asarray(jax.vmap(command)(jnp.asarray(ts)))
    v, w = vw[:, 0], vw[:, 1]
    trap = lambda f: np.concatenate([[0.0], np.cumsum((f[1:] + f[:-1]) / 2 * np.diff(ts))])
    phi = trap(w)
    return jnp.asarray(np.stack([ts, trap(v * np.cos(phi)), trap(v * np.sin(phi)), phi, v, w], axis=1))


class TrackingController(AbstractPolicy):
    """`u = sat(F c - K (e - S c))`: LQR `K` on the body-frame error `e` to the reference path.

    `balance` is the balancing LQR (its gain, input channels and limits; its own
    reference and offset are not used), `path` the table of `drive_reference`,
    `steady` and `feedforward` the `(S, F)` of `steady_state`, `c = (v, omega)` the
    command at `t`.
    """

    balance: LinearFeedback
    path: Float[Array, "K 6"]
    steady: Float[Array, "M 2"]
    feedforward: Float[Array, "m 2"]
    lateral_gain: Float[Array, ""] = eqx.field(default_factory=lambda: jnp.asarray(LATERAL_GAIN), converter=jnp.asarray)
    feedback: ClassVar[bool] = True

    @property
    def drives_patches(self) -> bool:
        return self.balance.drives_patches

    def reference(self, t) -> Float[Array, "5"]:
        """`(X_r, Y_r, phi_r, v, omega)` at `t` (held after the table's end)."""
        return jnp.stack([jnp.interp(t, self.path[:, 0], self.path[:, k]) for k in range(1, 6)])

    def error(self, t, q, q_dot) -> tuple[Float[Array, " M"], Float[Array, "2"]]:
        """The state error in the body frame, and the command `c = (v, omega)`."""
        X_r, Y_r, phi_r, v, w = self.reference(t)
        c, s = jnp.cos(q[2]), jnp.sin(q[2])
        along = c * (q[0] - X_r) + s * (q[1] - Y_r)
        offset = -jnp.sin(phi_r) * (q[0] - X_r) + jnp.cos(phi_r) * (q[1] - Y_r)  # left of the path: > 0
        forward, lateral = c * q_dot[0] + s * q_dot[1], -s * q_dot[0] + c * q_dot[1]
        e_q = q.at[0].set(along).at[1].set(0.0).at[2].set(q[2] - phi_r + self.lateral_gain * offset)
        e_qd = q_dot.at[0].set(forward).at[1].set(lateral)
        cmd = jnp.stack([v, w])
        return jnp.concatenate([e_q, e_qd]) - self.steady @ cmd, cmd

    def voltages(self, t, q, q_dot, params: Params):
        e, cmd = self.error(t, q, q_dot)
        fb = self.balance
        u = saturate(self.feedforward @ cmd - fb.gain @ e, fb.limits, fb.smooth)
        return (u[:2], u[2:]) if len(fb.inputs) == 4 else (jnp.zeros(2), u)

    def __call__(self, t, q, q_dot, params):
        return self.voltages(t, q, q_dot, params)[1]


def tracking_controller(feedback: LinearFeedback, linear: tuple, n: int, command: AbstractSignal,
                        t1: float) -> TrackingController:
    """A `TrackingController` from a balancing LQR, the `(A, B)` of `control.linear_model(params, INPUTS)`,
    and the `(speed, yaw rate)` command over `[0, t1]`. `feedback` on the motors, or on patches
    and motors (the patch loop: the patches act on the error, with no feed-forward of their own)."""
    A, B = linear
    # The steady motion is the motors' alone: a minimum-norm share of the patches would add
    # volts of another meaning, and a patch loop would then change the drive it is judged on.
    S, F_motors = steady_state(A, np.asarray(B)[:, [INPUTS.index(u) for u in MOTOR_INPUTS]], n)
    F = np.zeros((len(feedback.inputs), 2))
    F[[feedback.inputs.index(u) for u in MOTOR_INPUTS]] = F_motors
    return TrackingController(feedback, drive_reference(command, t1), jnp.asarray(S), jnp.asarray(F))
