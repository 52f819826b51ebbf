"""The kinetic energy in the heading frame's quasi-velocities: `M(q)` entry by entry.

`kinematics.py` writes the bodies' positions and gets their velocities by `jvp`;
that is the reference. Here the same energy is written in the rates seen from the
robot: forward speed `u = X_dot cos phi + Y_dot sin phi`, lateral speed
`v = -X_dot sin phi + Y_dot cos phi` (zero when the wheels do not slip), and the
other rates as they are: `nu = B(phi) q_dot`, `B = diag(R(phi), 1, ..., 1)` with `R`
a rotation. In those rates a point of beam j at arc length `x` moves, along its
bending direction, its undeformed axis and the robot's left, at

    c U + x theta_dot + W . q_dot_j,    s U - theta_dot W . q_j,    v + phi_dot (x s + c W . q_j)

with `c, s = cos, sin theta_j` and `U = u + s_j a phi_dot` the pivot's forward speed
(derivation: docs/model.md, "The mass matrix in the heading frame"). Integrated over
the beam against `mu`, with the base, wheel and rotor terms, `T = 1/2 nu^T M_nu nu`
where `M_nu` depends on `theta_j` and `q_j` only through `cos`, `sin` and three
scalars per side (`f . q_j`, `s0 . q_j`, `q_j^T S q_j` of the modal integrals), and
`M(q) = B^T M_nu B`. Every entry is a few multiplications; no derivative is taken
to build `M`. tests/test_fast_dynamics.py holds it to the autodiff reference at 1e-12.

The functions here take and return tuples of scalars (why: `scalars.py`);
`mass_matrix` and `kinetic_energy` take arrays, for the general path and the tests.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import jax.numpy as jnp
from jaxtyping import Array, Float

from twfbip_jax.structure.coordinates import SIDES, modal_slice
from twfbip_jax.physics.integrals import ModalIntegrals
from twfbip_jax.physics.params import Params
from twfbip_jax.eom.scalars import Scalars, dot, unpack


def to_quasi(phi, x: Sequence) -> Scalars:
    """`B(phi) x`: the first two entries rotated into the heading frame (`(u, v)` from `(X_dot, Y_dot)`)."""
    c, s = jnp.cos(phi), jnp.sin(phi)
    return (c * x[0] + s * x[1], c * x[1] - s * x[0]) + tuple(x[2:])


def from_quasi(phi, z: Sequence) -> Scalars:
    """`B(phi)^T z` (`B` is orthogonal, so also `B^-1 z`)."""
    c, s = jnp.cos(phi), jnp.sin(phi)
    return (c * z[0] - s * z[1], s * z[0] + c * z[1]) + tuple(z[2:])


class Entries(NamedTuple):
    """The entries of `M_nu`: configuration-dependent ones and the constants among them.

    In the quasi-velocities `(u, v, phi_dot, theta_dot_1, theta_dot_2, q_dot_1, q_dot_2)`:
    `uu` u u (all that moves forward), `vv` v v (all that moves sideways), `v_phi`
    v phi_dot (the beams' first moment about the axle), `phi_phi` the yaw inertia with
    the beams' lean and bending; per side j, `g_j = (g0_j, c_j f)`: the pivot speed
    `U_j` against `(theta_dot_j, q_dot_j)`, `d_j` the tilt inertia; constants `s0`
    (theta_dot_j q_dot_j, `int mu x W`) and `S` (q_dot_j q_dot_j, the modal mass).
    u and phi_dot do not couple (the sides' levers s_j a cancel); v couples with phi_dot only.
    """

    uu: Array
    vv: Array
    v_phi: Array
    phi_phi: Array
    g: tuple  # per side: (n + 1) scalars
    d: tuple  # per side
    s0: tuple  # n scalars
    S: tuple  # n x n scalars (rows)
    a: Array  # half the base spacing: U_j = u + s_j a phi_dot


def entries(q: Sequence, p: Params, I: ModalIntegrals) -> Entries:
    """`M_nu`'s entries at the coordinates `q` (a tuple of scalars)."""
    n = p.n_modes
    f0, f = I.first[0], unpack(I.first[1:])  # int mu x, int mu W
    S00 = I.second[0, 0]
    s0 = unpack(I.second[0, 1:])
    S = tuple(unpack(I.second[1 + i, 1:]) for i in range(n))
    m_t = I.mass + p.m_b  # moves with the pivot
    k_w = p.m_w + p.I_wy / p.r_w**2  # the wheel's mass and spin, both at the wheel's forward speed
    phi_phi = 2 * (m_t + 4 * k_w) * p.a**2 + 2 * (p.I_wz + p.I_bz)
    v_phi = 0.0
    g, d = [], []
    for j in range(2):
        c, s = jnp.cos(q[3 + j]), jnp.sin(q[3 + j])
        w = q[modal_slice(j, n)]
        f_w, s0_w = dot(f, w), dot(s0, w)
        w_S_w = dot(w, [dot(row, w) for row in S])
        phi_phi = phi_phi + S00 * s**2 + 2 * s * c * s0_w + c**2 * w_S_w
        v_phi = v_phi + f0 * s + c * f_w
        g.append((c * f0 - s * f_w,) + tuple(c * f_i for f_i in f))
        d.append(S00 + w_S_w + p.I_by)
    return Entries(2 * (m_t + k_w), 2 * (m_t + p.m_w), v_phi, phi_phi, tuple(g), tuple(d), s0, S, p.a)


def side_block(e: Entries, j: int) -> list[list]:
    """Side j's own block of `M_nu`, rows and columns `(theta_dot_j, q_dot_j)`."""
    n = len(e.s0)
    return [[e.d[j]] + list(e.s0)] + [[e.s0[i]] + list(e.S[i]) for i in range(n)]


def momentum_nu(e: Entries, nu: Sequence) -> Scalars:
    """`M_nu nu`, from the entries."""
    n = len(e.s0)
    u, v, phi_dot = nu[0], nu[1], nu[2]
    rates = [(nu[3 + j],) + tuple(nu[modal_slice(j, n)]) for j in range(2)]
    lean = [dot(e.g[j], rates[j]) for j in range(2)]  # what U_j multiplies
    U = [u + SIDES[j] * e.a * phi_dot for j in range(2)]
    p_u = e.uu * u + lean[0] + lean[1]
    p_v = e.vv * v + e.v_phi * phi_dot
    p_phi = e.v_phi * v + e.phi_phi * phi_dot + e.a * (SIDES[0] * lean[0] + SIDES[1] * lean[1])
    sides = [
        [e.g[j][k] * U[j] + dot(row, rates[j]) for k, row in enumerate(side_block(e, j))] for j in range(2)
    ]
    return (p_u, p_v, p_phi, sides[0][0], sides[1][0]) + tuple(sides[0][1:]) + tuple(sides[1][1:])


def momentum_s(q: Sequence, q_dot: Sequence, p: Params, I: ModalIntegrals) -> Scalars:
    """`dT/dq_dot = B^T M_nu B q_dot` on tuples of scalars."""
    return from_quasi(q[2], momentum_nu(entries(q, p, I), to_quasi(q[2], q_dot)))


def kinetic_energy_s(q: Sequence, q_dot: Sequence, p: Params, I: ModalIntegrals):
    """T of docs/model.md (paper eq 14) as `1/2 nu^T M_nu nu`, on tuples of scalars."""
    nu = to_quasi(q[2], q_dot)
    return 0.5 * dot(nu, momentum_nu(entries(q, p, I), nu))


def mass_matrix_nu(q: Float[Array, " N"], p: Params, I: ModalIntegrals) -> Float[Array, "N N"]:
    """`M_nu(theta, q_j)` as an array: the columns are `momentum_nu` of the unit rates."""
    N = q.shape[0]
    e = entries(unpack(q), p, I)
    unit = lambda k: tuple(jnp.asarray(float(i == k)) for i in range(N))
    return jnp.stack([jnp.stack(jnp.broadcast_arrays(*momentum_nu(e, unit(k)))) for k in range(N)], axis=1)


def mass_matrix(q: Float[Array, " N"], p: Params, I: ModalIntegrals) -> Float[Array, "N N"]:
    """`M(q) = B^T M_nu B`: the kinetic energy's matrix in the rates `q_dot`."""
    phi = q[2]
    M_nu = mass_matrix_nu(q, p, I)
    rows = jnp.stack(from_quasi(phi, unpack(M_nu)))
    return jnp.stack(from_quasi(phi, unpack(rows.T)), axis=1)


def kinetic_energy(q: Float[Array, " N"], q_dot: Float[Array, " N"], p: Params, I: ModalIntegrals):
    """`kinetic_energy_s` on arrays: the same value as `kinematics.kinetic_energy`."""
    return kinetic_energy_s(unpack(q), unpack(q_dot), p, I)
