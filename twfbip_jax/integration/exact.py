"""The exact solution of a linear rig at its samples (a matrix exponential per interval).

On the clamped rig the bases are locked, and the beams' modal equations are linear
in the state with constant coefficients: `y' = A y + g(t)`, where the forcing `g`
is the piezo voltages through the patches' gains (docs/model.md; `Clamped.linear`,
tested by superposition). Between two samples of a logged input the voltage is a
polynomial of degree at most three (held, linear or pchip: `signals.Sampled`), so
`g` is too, and the state at the next sample is exactly

    y(t_k + h) = e^{hA} y(t_k) + sum_j P_j c_jk,

with `c_jk` the coefficients of `g` on the interval in the local time `s = (t - t_k) / h`
and `P_j = int_0^1 e^{hA(1-s)} h s^j ds`. All of `e^{hA}` and the `P_j` come from one
exponential of a block matrix (Van Loan's method: the polynomial's coefficients ride
as extra states whose derivatives shift them down). The run is then a linear
recurrence over the samples. No step size, no tolerance, no error to check: the only
error is round-off, and the fit's residual is an analytic function of the parameters.

Measured on the clamped 6-parameter fit of a 4 s, 1 kHz log (load 3): the residual
costs 0.17 s and the residual with its Jacobian 0.25 s, against 1.0 s and 3.4 s with
Tsit5 on the sample grid; the whole `twfbip fit` is in BENCHMARKS.md.

The coefficients of `g` are recovered from four evaluations inside each interval (at
`s = 1/8, 3/8, 5/8, 7/8`), away from the ends where a held input jumps: exact for
any input that is a cubic or lower between consecutive samples, whatever its
signal type. An input that is not (a chirp given as a function) is interpolated by
that cubic, an error of order `h^4` per interval; the fit's inputs are always logged
samples.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
from jaxtyping import Array, Float

from twfbip_jax.eom.dynamics import System, vector_field

DEGREE = 3  # a pchip segment is a cubic
NODES = (np.arange(DEGREE + 1) + 0.5) / (DEGREE + 1)  # inside the interval, clear of its ends
# g(s) = sum_j c_j s^j from g at NODES: the inverse Vandermonde matrix.
FROM_NODES = np.linalg.inv(NODES[:, None] ** np.arange(DEGREE + 1)[None, :])
FACTORIALS = np.array([1.0, 1.0, 2.0, 6.0])[: DEGREE + 1]


def check_linear(system: System) -> None:
    """ValueError unless the rig is linear and the motor policy adds no state feedback on the patches."""
    rig = system.model.rig
    if not rig.linear:
        raise ValueError(f"the exact solution needs a linear rig; the {rig.name!r} rig is not (use a solver)")
    if system.motor.drives_patches or system.motor.holds_samples:
        raise ValueError("the exact solution needs open-loop piezo voltages and no held controller state; this "
                         "motor policy feeds the state back to the patches or holds a sample (use a solver)")


def propagators(A: Float[Array, "R R"], h: Float[Array, ""]) -> tuple[Float[Array, "R R"], Float[Array, "D R R"]]:
    """`(e^{hA}, P)` for one interval of length `h`: `P[j]` maps the coefficient of `s^j` of the forcing."""
    R = A.shape[0]
    D = DEGREE + 1
    # z = (y, x_0, ..., x_D-1) with dy/ds = hA y + h x_0 and dx_j/ds = x_j+1: from
    # x_j(0) = j! c_j, x_0(s) = sum_j c_j s^j is the forcing.
    F = jnp.zeros(((D + 1) * R, (D + 1) * R), dtype=A.dtype)
    F = F.at[:R, :R].set(h * A).at[:R, R:2 * R].set(h * jnp.eye(R))
    for j in range(1, D):
        F = F.at[j * R:(j + 1) * R, (j + 1) * R:(j + 2) * R].set(jnp.eye(R))
    top = jsl.expm(F)[:R]
    Phi = top[:, :R]
    P = jnp.stack([top[:, (j + 1) * R:(j + 2) * R] * FACTORIALS[j] for j in range(D)])
    return Phi, P


def linear_model(system: System, ts: Float[Array, " K"], R: int) -> tuple[Float[Array, "R R"], Float[Array, "K-1 D R"]]:
    """`A` and the coefficients of the forcing `g(t) = f(t, 0)` in `s` on every interval of `ts`.

    The field is exactly affine in the state, so `A e_i = f(t, e_i) - f(t, 0)`: one
    batch of field evaluations gives `A` and the forcing together (a Jacobian by
    autodiff would compile the field's derivative as well, twice the compile)."""
    h = jnp.diff(ts)
    t = (ts[:-1, None] + h[:, None] * jnp.asarray(NODES)[None, :]).reshape(-1)
    eye = jnp.eye(R, dtype=ts.dtype)
    times = jnp.concatenate([jnp.full(R + 1, ts[0]), t])
    states = jnp.concatenate([jnp.zeros((1, R), dtype=ts.dtype), eye, jnp.zeros((t.shape[0], R), dtype=ts.dtype)])
    f = jax.vmap(lambda tt, y: vector_field(tt, y, system))(times, states)
    A = (f[1:R + 1] - f[0]).T
    g = f[R + 1:].reshape(h.shape[0], NODES.size, R)
    return A, jnp.einsum("jn,knr->kjr", jnp.asarray(FROM_NODES), g)


def solve_linear(system: System, y0: Float[Array, " R"], ts: Float[Array, " K"]) -> Float[Array, "K R"]:
    """The states at `ts` (from `ts[0]`, where the state is `y0`) of a linear rig (`check_linear`).

    `ts` must be uniform (`signals.uniform_samples`): one exponential serves every interval. (A
    log with jittered sample times would need one per interval; the fit solves those
    with fixed steps instead.)"""
    check_linear(system)
    R = y0.shape[0]
    A, c = linear_model(system, ts, R)
    Phi, P = propagators(A, ts[1] - ts[0])

    def advance(y, d_k):
        y = Phi @ y + d_k
        return y, y

    _, ys = jax.lax.scan(advance, y0, jnp.einsum("jrs,kjs->kr", P, c))
    return jnp.concatenate([y0[None], ys])
