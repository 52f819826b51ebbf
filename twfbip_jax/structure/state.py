"""The state of a run: names, the full state `(q, q_dot)`, the rig's reduced state.

A user names initial values (`theta1=0.05`, `X_dot=0.1`); `full_state` turns them
into the full state of length `2(2n + 5)` through the rig, so that a tied
coordinate moves with its partner (the planar rig's `theta1` sets `theta2` too)
and a locked one is refused. `reduce_state` maps a full state onto the rig's free
coordinates `y_r = (q_r, q_r_dot)` that the vector field integrates. Both end in
the one no-slip check (`check_no_slip`): the wheels roll without side slip, so an
initial velocity must satisfy `sin(phi) X_dot - cos(phi) Y_dot = 0`.
"""

from __future__ import annotations

import re
from typing import Mapping

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from twfbip_jax.structure.coordinates import n_coordinates, state_names
from twfbip_jax.structure.rigs import AbstractRig

# Relative tolerance of "representable on the rig" and of the no-slip check: far
# above round-off, far below any state a user means.
STATE_TOL = 1e-12


# A coordinate or rate name (modes up to 8): how a command line tells an initial
# state (`theta1=0.05`) from a parameter (`K_t=0.03`).
STATE_NAME_PATTERN = re.compile(r"(X|Y|phi|theta[12]|q[12]_[1-8])(_dot)?")


class StateError(ValueError):
    """An initial state the rig cannot take; the message names the entries."""


def state_direction(rig: AbstractRig, n: int, name: str) -> Float[np.ndarray, " S"]:
    """The full-state change when the rig's coordinate behind `name` moves by 1.

    On the planar rig the sides are tied, so `theta1` moves `theta1` and `theta2`;
    a coordinate the rig locks (the clamped rig's `X`) raises `StateError`.
    """
    names = state_names(n)
    if name not in names:
        raise StateError(
            f"unknown initial coordinate {name!r}; valid: {', '.join(names[: len(names) // 2])} "
            "(rates add _dot)"
        )
    N = n_coordinates(n)
    E = rig.embedding(n)
    i = names.index(name)
    rate = i >= N
    cols = np.flatnonzero(E[i - N if rate else i])
    if cols.size == 0:
        raise StateError(
            f"initial state {name!r} is locked at zero on the {rig.name!r} rig "
            f"(it moves {', '.join(rig.free_names(n))})"
        )
    q = E[:, cols[0]]
    return np.concatenate([np.zeros(N), q]) if rate else np.concatenate([q, np.zeros(N)])


def full_state(rig: AbstractRig, n: int, values: Mapping[str, float] | None = None) -> Float[np.ndarray, " S"]:
    """Full state `(q, q_dot)` from named entries (zero elsewhere), through the rig."""
    y = np.zeros(2 * n_coordinates(n))
    for name, value in (values or {}).items():
        d = state_direction(rig, n, name)
        k = np.flatnonzero(d)
        current = y[k]
        if np.any((current != 0) & (current != value)):
            raise StateError(
                f"initial state {name!r} = {value:g} conflicts with a tied coordinate already set to "
                f"{current[current != 0][0]:g} on the {rig.name!r} rig"
            )
        y = np.where(d != 0, d * float(value), y)
    if rig.nonholonomic:
        check_no_slip(y, n)
    return y


def check_no_slip(y: Float[np.ndarray, " S"], n: int) -> None:
    """Raise `StateError` when a concrete full state's velocity slips sideways.

    The constraint is `A(q) q_dot = sin(phi) X_dot - cos(phi) Y_dot = 0`
    (`dynamics.constraint_row`); numpy here, since this runs on concrete values only,
    also while an enclosing function is being traced.
    """
    N = n_coordinates(n)
    y = np.asarray(y, dtype=float)
    slip = float(np.sin(y[2]) * y[N] - np.cos(y[2]) * y[N + 1])
    if abs(slip) > STATE_TOL:
        raise StateError(
            f"initial velocity violates the no-slip constraint: sin(phi) X_dot - cos(phi) Y_dot = {slip:g}, "
            "expected 0 (set X_dot and Y_dot along the heading)"
        )


def reduce_state(rig: AbstractRig, n: int, y: Float[Array, " S"]) -> Float[Array, " R"]:
    """The rig's state `(q_r, q_r_dot)` from a full state.

    A concrete `y` is checked: it must lie in the rig's subspace (locked entries
    zero, tied ones equal) and, on the robot, satisfy the no-slip constraint.
    Under tracing nothing can be checked; the projection is then the least-squares one.
    """
    N = n_coordinates(n)
    if np.shape(y) != (2 * N,):
        raise StateError(f"y0 must have shape ({2 * N},) = 2(2n+5) for n = {n}, got {np.shape(y)}")
    E = rig.embedding(n)
    E_pinv = np.linalg.pinv(E)
    if not isinstance(y, jax.core.Tracer):
        # Checked in numpy: concrete values may arrive while an enclosing function is traced.
        y_np = np.asarray(y, dtype=float)
        if not np.all(np.isfinite(y_np)):
            raise StateError("y0 must be finite")
        back = np.concatenate([E @ (E_pinv @ y_np[:N]), E @ (E_pinv @ y_np[N:])])
        bad = np.flatnonzero(np.abs(back - y_np) > STATE_TOL * (1 + np.abs(y_np)))
        if bad.size:
            names = state_names(n)
            raise StateError(
                f"initial state not allowed on the {rig.name!r} rig: {', '.join(names[i] for i in bad)} "
                f"must be zero or follow the rig's free coordinates ({', '.join(rig.free_names(n))})"
            )
        if rig.nonholonomic:
            check_no_slip(y_np, n)
    y = jnp.asarray(y, dtype=float)
    return jnp.concatenate([E_pinv @ y[:N], E_pinv @ y[N:]])


def expand_state(rig: AbstractRig, n: int, y_r: Float[Array, " R"]) -> Float[Array, " S"]:
    """The full state `(E q_r, E q_r_dot)` of a rig state."""
    E = jnp.asarray(rig.embedding(n))
    k = E.shape[1]
    return jnp.concatenate([E @ y_r[:k], E @ y_r[k:]])


def minimal_size(rig: AbstractRig, n: int) -> int:
    """Length of `to_minimal`'s state: the rig's state less one rate per no-slip constraint."""
    return 2 * rig.embedding(n).shape[1] - (1 if rig.nonholonomic else 0)


def from_minimal(rig: AbstractRig, n: int, s: Float[Array, " D"]) -> Float[Array, " R"]:
    """The rig's state `(q_r, q_r_dot)` from minimal coordinates, no-slip by construction.

    On the robot the minimal rates replace `(X_dot, Y_dot)` by the forward speed `v`:
    `X_dot = v cos(phi)`, `Y_dot = v sin(phi)`, so every `s` satisfies
    `sin(phi) X_dot - cos(phi) Y_dot = 0` exactly (an estimated state cannot slip);
    other rigs have no constraint and `s` is their state. Differentiable.
    """
    if not rig.nonholonomic:
        return s
    k = rig.embedding(n).shape[1]
    phi, v = s[2], s[k]
    return jnp.concatenate([s[:k], jnp.stack([v * jnp.cos(phi), v * jnp.sin(phi)]), s[k + 1:]])


def to_minimal(rig: AbstractRig, n: int, y_r: Float[Array, " R"]) -> Float[Array, " D"]:
    """Minimal coordinates of a rig state: on the robot `v = cos(phi) X_dot + sin(phi) Y_dot`,
    the projection of the velocity on the heading (exact for a state that does not slip)."""
    if not rig.nonholonomic:
        return y_r
    k = rig.embedding(n).shape[1]
    phi = y_r[2]
    v = jnp.cos(phi) * y_r[k] + jnp.sin(phi) * y_r[k + 1]
    return jnp.concatenate([y_r[:k], v[None], y_r[k + 2:]])


def minimal_names(rig: AbstractRig, n: int) -> list[str]:
    """Names of the minimal coordinates (`v` for the robot's forward speed)."""
    free = list(rig.free_names(n))
    rates = [f"{c}_dot" for c in free]
    if rig.nonholonomic:
        rates = ["v"] + rates[2:]
    return free + rates
