"""LQR design on the linearisation about upright rest: balancing, with or without the patches.

The open-loop robot falls (the tilt modes grow at about 3.25 1/s). `lqr_gain` solves
the continuous algebraic Riccati equation through the stable invariant subspace of
the Hamiltonian matrix; `lqr_controller` designs on the robot's linearisation with
the motor voltages (and optionally the piezo voltages) as inputs and returns a
`LinearFeedback` policy in full coordinates. The lateral position `Y` is left out of
the design: at upright rest it is a pure integrator of `Y_dot`, which the no-slip
constraint holds at zero, so no input can move it (the robot must turn to get there).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from twfbip_jax.structure.coordinates import coordinate_names, n_coordinates
from twfbip_jax.analysis.linearize import linearize
from twfbip_jax.structure.model import Model
from twfbip_jax.physics.params import Params
from twfbip_jax.inputs.policies import INPUTS, MOTOR_INPUTS, LinearFeedback

# Voltage limits [V] of the saturation: a 12 V motor supply and a +-100 V piezo amplifier.
DEFAULT_LIMITS_V = {"V1": 100.0, "V2": 100.0, "Va1": 12.0, "Va2": 12.0}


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


@dataclass(frozen=True)
class LQRWeights:
    """Diagonal LQR weights (per SI unit squared).

    tilt on `theta_j^2` [1/rad^2]; travel on `X^2` and `phi^2`; rate on every rigid
    rate squared; modal on `q_ji^2` and modal_rate on `q_ji_dot^2` (the beams: small
    unless the patches damp them); motor_voltage on `V_aj^2` and piezo_voltage on
    `V_j^2` [1/V^2].
    """

    tilt: float = 1e4
    travel: float = 1.0
    rate: float = 1.0
    modal: float = 1e-2
    modal_rate: float = 1e-6
    motor_voltage: float = 1.0
    piezo_voltage: float = 1e-4

    @classmethod
    def from_dict(cls, values: dict) -> "LQRWeights":
        """Weights from a `{name: number}` mapping (e.g. a `--weights` JSON file); unknown names are an error."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(values) - names
        if unknown:
            raise ValueError(f"unknown LQR weight(s) {sorted(unknown)}; valid: {', '.join(sorted(names))}")
        for k, v in values.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
                raise ValueError(f"LQR weight {k} must be a finite number >= 0, got {v!r}")
        return cls(**{k: float(v) for k, v in values.items()})

    def state_diagonal(self, n: int) -> np.ndarray:
        """The diagonal of `Q` over the full state `(q, q_dot)`."""
        q, rates = [], []
        for name in coordinate_names(n):
            if name.startswith("theta"):
                q.append(self.tilt)
                rates.append(self.rate)
            elif name in ("X", "Y", "phi"):
                q.append(self.travel)
                rates.append(self.rate)
            else:
                q.append(self.modal)
                rates.append(self.modal_rate)
        return np.asarray(q + rates)

    def input_diagonal(self, inputs) -> np.ndarray:
        return np.asarray([self.piezo_voltage if u in ("V1", "V2") else self.motor_voltage for u in inputs])


# Tracking needs a stiffer position loop than balancing in place: the along-track
# error is the integral of the speed error, and its weight sets how fast it is removed.
TRACKING_WEIGHTS = LQRWeights(travel=1e4, rate=100.0)
# The drive's patch loop (`patch_loop`): weights on the beam states only. A drive bends the
# beams mostly quasi-statically, under the accelerations and the lean (at n = 1, 83 % of the
# tip's mean square is slower than a 0.12 s moving average), so the patches must hold the
# modal coordinates, not only damp them: modal 1e11 per m^2 weighs 10 um of modal deflection
# like 0.03 rad of tilt under the balancing weights.
PATCH_LOOP_WEIGHTS = LQRWeights(tilt=0.0, travel=0.0, rate=0.0, modal=1e11, modal_rate=1e-6, piezo_voltage=1.0)

# The default weights reach the second bending modes (about 43 Hz at n = 2) hardly at all:
# their modal-rate weight 1e-6 is nothing beside the tilt's 1e4, and those modes are already
# ten times better damped than the first. A modal-rate weight of 30 damps the second modes
# (n = 2) 6.7 times faster than the motor-only LQR at the same weights, the first 7.6-9 times,
# and a 1 mm tip deflection in either order asks at most 53 V of a patch (the linear closed
# loop; docs/control.md, Active beam damping). The slowest rigid rate stays 0.19 1/s.
BEAM_DAMPING_WEIGHTS = LQRWeights(modal_rate=30.0)


def designed_states(n: int) -> list[int]:
    """The state indices an LQR design uses: all but `Y` (uncontrollable at rest)."""
    return [k for k in range(2 * n_coordinates(n)) if k != 1]


def linear_model(params: Params, inputs=MOTOR_INPUTS, *, motor_reaction: bool = False):
    """`(A, B)` of the robot about upright rest, `B` restricted to the named inputs (numpy)."""
    A, B = linearize(params, Model(motor_reaction=motor_reaction))
    cols = [INPUTS.index(u) for u in inputs]
    return np.asarray(A), np.asarray(B)[:, cols]


def lqr_controller(
    params: Params,
    weights: LQRWeights = LQRWeights(),
    *,
    with_piezo: bool = False,
    limits_V: dict | None = None,
    smooth: bool = False,
    motor_reaction: bool = False,
    linear: tuple | None = None,
) -> LinearFeedback:
    """LQR feedback that holds the robot upright, from the motors (and the patches with `with_piezo`).

    The inputs saturate at `limits_V` (default `DEFAULT_LIMITS_V`); `linear` passes a
    precomputed `linear_model(params, INPUTS)` to skip the linearisation.
    """
    n = params.n_modes
    inputs = INPUTS if with_piezo else MOTOR_INPUTS
    A, B_all = linear_model(params, INPUTS, motor_reaction=motor_reaction) if linear is None else linear
    B = B_all[:, [INPUTS.index(u) for u in inputs]]
    keep = designed_states(n)
    Q = np.diag(weights.state_diagonal(n)[keep])
    K_k = lqr_gain(A[np.ix_(keep, keep)], B[keep], Q, np.diag(weights.input_diagonal(inputs)))
    K = np.zeros((len(inputs), 2 * n_coordinates(n)))
    K[:, keep] = np.asarray(K_k)
    limits = {**DEFAULT_LIMITS_V, **(limits_V or {})}
    return LinearFeedback(K, inputs=inputs, limits=[limits[u] for u in inputs], smooth=smooth)


def balancing_controller(
    params: Params,
    *,
    tilt_weight: float = 1e4,
    travel_weight: float = 1.0,
    rate_weight: float = 1.0,
    voltage_weight: float = 1.0,
    motor_reaction: bool = False,
) -> LinearFeedback:
    """LQR motor-voltage feedback that holds the robot upright (robot rig), without saturation.

    Weights: `tilt_weight` on `theta_j^2` [1/rad^2], `travel_weight` on `X^2` and
    `phi^2`, `rate_weight` on every rate squared, `voltage_weight` on `V_aj^2` [1/V^2];
    modal coordinates get a small weight so that the beams are not fought.
    """
    w = LQRWeights(tilt=tilt_weight, travel=travel_weight, rate=rate_weight, modal=1e-6 * tilt_weight,
                   modal_rate=rate_weight, motor_voltage=voltage_weight)
    return lqr_controller(params, w, limits_V={"Va1": np.inf, "Va2": np.inf}, motor_reaction=motor_reaction)


def closed_loop_matrix(A, B, policy: LinearFeedback) -> np.ndarray:
    """`A - B K` of a linear feedback on `(A, B)` with all four inputs' columns in `B` (unsaturated)."""
    B = np.asarray(B)
    cols = [INPUTS.index(u) for u in policy.inputs] if B.shape[1] == 4 else slice(None)
    return np.asarray(A) - B[:, cols] @ np.asarray(policy.gain)


def patch_loop(
    params: Params,
    motors: LinearFeedback,
    weights: LQRWeights = PATCH_LOOP_WEIGHTS,
    *,
    limits_V: dict | None = None,
    motor_reaction: bool = False,
    linear: tuple | None = None,
) -> LinearFeedback:
    """The motor feedback `motors` with a patch loop added: a four-input `LinearFeedback` whose
    motor rows are `motors`' gain and whose patch rows are the LQR of the closed motor loop
    `A - B_m K_m` with the patches as inputs (`weights`: its state and piezo-voltage weights).

    Designed around the closed motor loop, so that the motors keep their law and the
    robot's motion stays the motors' (a joint design with heavy modal weights moves the
    robot more gently instead: docs/control.md, Tracking); the patch gains still reach the
    tilts, since the lean is what bends the beams. The patches saturate at `limits_V`
    (default `DEFAULT_LIMITS_V`), with `motors`' saturation kind.
    """
    if motors.inputs != MOTOR_INPUTS:
        raise ValueError(f"patch_loop: motors must be a feedback on {MOTOR_INPUTS}, got {motors.inputs}")
    n = params.n_modes
    A, B_all = linear_model(params, INPUTS, motor_reaction=motor_reaction) if linear is None else linear
    K_m = np.asarray(motors.gain)
    A_m = np.asarray(A) - np.asarray(B_all)[:, 2:] @ K_m
    keep = designed_states(n)
    piezo = INPUTS[:2]
    K_p = np.zeros((2, 2 * n_coordinates(n)))
    K_p[:, keep] = np.asarray(lqr_gain(A_m[np.ix_(keep, keep)], np.asarray(B_all)[keep][:, :2],
                                        np.diag(weights.state_diagonal(n)[keep]), np.diag(weights.input_diagonal(piezo))))
    limits = {**DEFAULT_LIMITS_V, **(limits_V or {})}
    return LinearFeedback(np.vstack([K_p, K_m]), inputs=INPUTS,
                          limits=np.concatenate([[limits[u] for u in piezo], np.asarray(motors.limits)]),
                          smooth=motors.smooth)
