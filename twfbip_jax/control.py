"""A balancing controller: LQR on the linearisation about upright rest.

The open-loop robot falls (the tilt modes grow at about 3.25 1/s). `lqr_gain` solves
the continuous algebraic Riccati equation through the stable invariant subspace of
the Hamiltonian matrix; `balancing_controller` designs on the robot's linearisation
with the motor voltages as inputs and returns a `LinearFeedback` policy in full
coordinates. The lateral position `Y` is left out of the design: at upright rest it
is a pure integrator of `Y_dot`, which the no-slip constraint holds at zero, so no
input can move it (the robot must turn to get there).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .coordinates import coordinate_names, n_coordinates
from .linearize import linearize
from .model import Model
from .params import Params
from .policies import LinearFeedback


def lqr_gain(A, B, Q, R) -> Float[Array, "m s"]:
    """`K` minimising `int x^T Q x + u^T R u` for `dx/dt = A x + B u` (`u = -K x`)."""
    A, B, Q, R = (np.asarray(M, dtype=float) for M in (A, B, Q, R))
    s = A.shape[0]
    Rinv_Bt = np.linalg.solve(R, B.T)
    H = np.block([[A, -B @ Rinv_Bt], [-Q, -A.T]])
    w, V = np.linalg.eig(H)
    stable = V[:, w.real < 0]
    if stable.shape[1] != s:
        raise ValueError(
            f"no stabilising LQR gain: the Hamiltonian has {stable.shape[1]} stable eigenvalues, expected {s} "
            "(the system is not stabilisable or Q does not observe an unstable mode)"
        )
    P = np.real(stable[s:] @ np.linalg.inv(stable[:s]))
    return jnp.asarray(Rinv_Bt @ (P + P.T) / 2)


def balancing_controller(
    params: Params,
    *,
    tilt_weight: float = 1e4,
    travel_weight: float = 1.0,
    rate_weight: float = 1.0,
    voltage_weight: float = 1.0,
    motor_reaction: bool = False,
) -> LinearFeedback:
    """LQR motor-voltage feedback that holds the robot upright (robot rig).

    Weights: `tilt_weight` on `theta_j^2` [1/rad^2], `travel_weight` on `X^2` and
    `phi^2`, `rate_weight` on every rate squared, `voltage_weight` on `V_aj^2` [1/V^2];
    modal coordinates get a small weight so that the beams are not fought.
    """
    n = params.n_modes
    N = n_coordinates(n)
    A, B = linearize(params, Model(motor_reaction=motor_reaction))
    A, B = np.asarray(A), np.asarray(B)[:, 2:]  # motor voltages only
    keep = [k for k in range(2 * N) if k != 1]  # drop Y (uncontrollable integrator)
    A_k, B_k = A[np.ix_(keep, keep)], B[keep]
    names = coordinate_names(n)
    weights = []
    for k in keep:
        name = names[k % N]
        if k >= N:
            weights.append(rate_weight)
        elif name.startswith("theta"):
            weights.append(tilt_weight)
        elif name in ("X", "phi"):
            weights.append(travel_weight)
        else:
            weights.append(1e-6 * tilt_weight)
    K_k = lqr_gain(A_k, B_k, np.diag(weights), voltage_weight * np.eye(2))
    K = np.zeros((2, 2 * N))
    K[:, keep] = np.asarray(K_k)
    return LinearFeedback(K)
