"""The exact solution of the clamped rig at its samples (a small matrix exponential per beam).

On the clamped rig the bases are locked, and each beam's modal equations are linear
with constant coefficients (`physics.clamped`): in the beam's state `z = (q_j, q_j')`,
`z' = A_j z + b_j V_j(t)`, driven by the beam's piezo voltage (docs/model.md;
`Clamped.linear`, tested by superposition and against the vector field). Between two
samples of a logged input the voltage is a polynomial of degree at most three (held,
linear or a cubic (pchip, spline): `signals.Sampled`), and the state at the next sample is exactly

    z(t_k + h) = e^{hA} z(t_k) + sum_m p_m c_mk,

with `c_mk` the voltage's coefficients on the interval in the local time `s = (t - t_k) / h`
and `p_m = int_0^1 e^{hA(1-s)} h b s^m ds`. `e^{hA}` and the `p_m` come from one
exponential of a block matrix (Van Loan's method: the polynomial's coefficients ride as
extra states whose derivatives shift them down), of size `2n + 4` per beam. The run is
then a linear recurrence over the samples. No step size, no tolerance, no error to
check: the only error is round-off, and the fit's residual is an analytic function of
the parameters.

The exponential is a Taylor polynomial of the matrix scaled to unit norm, then squared
back (`expm`): one branch, where `jax.scipy.linalg.expm` compiles five Padé degrees and an
LU solve, each under the Jacobian's tangents. With the beams' matrices in place of the
robot's vector field this is a small program: the compile of the clamped fit's solver step
(residuals, Jacobian and the Levenberg-Marquardt loop, 4 s at 1 kHz) fell from 21.6 to 7.0
CPU seconds (BENCHMARKS.md, "Wall time of `twfbip fit`").

The voltage's coefficients are recovered from four evaluations inside each interval (at
`s = 1/8, 3/8, 5/8, 7/8`), away from the ends where a held input jumps: exact for
any input that is a cubic or lower between consecutive samples, whatever its
signal type. An input that is not (a chirp given as a function) is interpolated by
that cubic, an error of order `h^4` per interval; the fit's inputs are always logged
samples.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from twfbip_jax.eom import small_linalg
from twfbip_jax.eom.dynamics import System, inputs
from twfbip_jax.physics.clamped import BeamEquations, beam_equations
from twfbip_jax.structure.rigs import Clamped

DEGREE = 3  # a pchip or spline segment is a cubic
NODES = (np.arange(DEGREE + 1) + 0.5) / (DEGREE + 1)  # inside the interval, clear of its ends
# g(s) = sum_j c_j s^j from g at NODES: the inverse Vandermonde matrix.
FROM_NODES = np.linalg.inv(NODES[:, None] ** np.arange(DEGREE + 1)[None, :])
FACTORIALS = np.array([1.0, 1.0, 2.0, 6.0])[: DEGREE + 1]
TAYLOR_DEGREE = 18  # at unit norm the remainder of e^X is below 1/19! ~ 1e-17
MAX_SQUARINGS = 64  # a scaled norm of 2^64: beyond any sampled beam (e^X is then NaN, as scipy's overflow)


def check_linear(system: System) -> None:
    """ValueError unless the rig is the clamped one and the motor policy adds no state feedback on the patches."""
    rig = system.model.rig
    if not rig.linear or not isinstance(rig, Clamped):
        raise ValueError(f"the exact solution needs a linear rig; the {rig.name!r} rig is not (use a solver)")
    if system.motor.drives_patches or system.motor.holds_samples:
        raise ValueError("the exact solution needs open-loop piezo voltages and no held controller state; this "
                         "motor policy feeds the state back to the patches or holds a sample (use a solver)")


def expm(X: Float[Array, "N N"]) -> Float[Array, "N N"]:
    """`e^X`: a Taylor polynomial of `X` scaled to 1-norm at most 1, squared back.

    One branch and a fixed-length scan of squarings (those past the needed number keep
    the value), so that it differentiates in forward and reverse mode alike; the
    number of squarings is a constant of the derivative (the scaling is exact, a power of two)."""
    norm = jnp.max(jnp.sum(jnp.abs(jax.lax.stop_gradient(X)), axis=0))
    s = jnp.maximum(jnp.ceil(jnp.log2(jnp.maximum(norm, 1e-300))), 0.0)
    scaled = X * 2.0 ** -s
    eye = jnp.eye(X.shape[0], dtype=X.dtype)
    E = eye
    for k in range(TAYLOR_DEGREE, 0, -1):  # Horner: I + X (I + X/2 (I + X/3 (...)))
        E = eye + scaled @ E / k

    def square(E, i):
        return jnp.where(i < s, E @ E, E), None

    E, _ = jax.lax.scan(square, E, jnp.arange(MAX_SQUARINGS, dtype=s.dtype))
    return jnp.where(s <= MAX_SQUARINGS, E, jnp.nan)


def beam_matrices(eq: BeamEquations) -> tuple[Float[Array, "2 N N"], Float[Array, "2 N"]]:
    """Per beam, `A` and `b` of `z' = A z + b V(t)` in `z = (q_j, q_j')`, `N = 2n`."""
    n = eq.mass.shape[0]
    # One factor of the modal mass for every right-hand side (pure XLA, as the field's).
    rhs = jnp.concatenate([eq.stiffness, jnp.diag(eq.damping[0]), jnp.diag(eq.damping[1]), eq.b.T], axis=1)
    x = small_linalg.cho_solve(small_linalg.cholesky(eq.mass), rhs)
    stiffness, damping, b = x[:, :n], jnp.stack([x[:, n:2 * n], x[:, 2 * n:3 * n]]), x[:, 3 * n:].T
    zero, eye = jnp.zeros((n, n), dtype=x.dtype), jnp.eye(n, dtype=x.dtype)
    A = jnp.stack([jnp.block([[zero, eye], [-stiffness, -damping[j]]]) for j in range(2)])
    return A, jnp.concatenate([jnp.zeros_like(b), b], axis=1)


def propagators(A: Float[Array, "N N"], b: Float[Array, " N"], h: Float[Array, ""]) -> tuple[Float[Array, "N N"], Float[Array, "D N"]]:
    """`(e^{hA}, p)` for one interval of length `h`: `p[m]` the state's response to the voltage's coefficient of `s^m`."""
    N = A.shape[0]
    D = DEGREE + 1
    # w = (z, x_0, ..., x_D-1) with dz/ds = hA z + h b x_0 and dx_m/ds = x_m+1: from
    # x_m(0) = m! c_m, x_0(s) = sum_m c_m s^m is the voltage.
    shift = jnp.asarray(np.eye(D, k=1))
    F = jnp.block([[h * A, h * b[:, None], jnp.zeros((N, D - 1), dtype=A.dtype)],
                   [jnp.zeros((D, N), dtype=A.dtype), shift]])
    top = expm(F)[:N]
    return top[:, :N], (top[:, N:] * jnp.asarray(FACTORIALS)[None, :]).T


def voltage_coefficients(system: System, ts: Float[Array, " K"]) -> Float[Array, "K-1 D 2"]:
    """The piezo voltages as the rig applies them, as polynomials in `s` on every interval of `ts`."""
    h = jnp.diff(ts)
    t = (ts[:-1, None] + h[:, None] * jnp.asarray(NODES)[None, :]).reshape(-1)
    rest = jnp.zeros(system.embedding.shape[0], dtype=ts.dtype)
    V = jax.vmap(lambda tt: inputs(tt, rest, rest, system)[0])(t).reshape(h.shape[0], NODES.size, 2)
    return jnp.einsum("mn,knj->kmj", jnp.asarray(FROM_NODES), V)


def solve_linear(system: System, y0: Float[Array, " R"], ts: Float[Array, " K"]) -> Float[Array, "K R"]:
    """The states at `ts` (from `ts[0]`, where the state is `y0`) of the clamped rig (`check_linear`).

    `ts` must be uniform (`signals.uniform_samples`): one exponential per beam serves every
    interval. (A log with jittered sample times would need one per interval; the fit
    solves those with fixed steps instead.)"""
    check_linear(system)
    n = system.params.n_modes
    eq = beam_equations(system.params, system.integrals, system.model.self_weight_stiffness)
    A, b = beam_matrices(eq)
    Phi, p = jax.vmap(propagators, in_axes=(0, 0, None))(A, b, ts[1] - ts[0])
    d = jnp.einsum("jmr,kmj->kjr", p, voltage_coefficients(system, ts))
    # State per beam, z_j = (q_j, q_j'), from y = (q_1, q_2, q_1', q_2').
    z0 = jnp.concatenate([y0[:2 * n].reshape(2, n), y0[2 * n:].reshape(2, n)], axis=1)

    def advance(z, d_k):
        z = jnp.einsum("jab,jb->ja", Phi, z) + d_k
        return z, z

    _, zs = jax.lax.scan(advance, z0, d)
    ys = jnp.concatenate([zs[:, :, :n].reshape(-1, 2 * n), zs[:, :, n:].reshape(-1, 2 * n)], axis=1)
    return jnp.concatenate([y0[None], ys])
