"""The rolling robot's KKT system, solved by block elimination in the heading frame.

The equations of motion with the no-side-slip multiplier are

    M q_ddot = r + A^T lam,     A q_ddot = -A_dot q_dot - 2 beta A q_dot   (Baumgarte)

with `M = B^T M_nu B` (`body_frame.py`) and `A = (sin phi, -cos phi, 0, ...)`. In the
heading frame, `z = B q_ddot`, the constraint row is `A = -e_v^T B`, so the system
becomes `M_nu z = B r - lam e_v` with `z_v` known: the constraint fixes the lateral
acceleration, and the lateral row gives `lam` afterwards. What is left has `M_nu`'s
arrow shape: the forward and yaw rates `(u, phi_dot)` couple to each side's block
`D_j` (rows `theta_dot_j, q_dot_j`), the sides do not couple to each other, and each
side's coupling is one column `g_j` scaled by `(1, s_j a)`. Eliminating the sides
leaves a 2x2 system for `(z_u, z_phi)`; the sides follow by back substitution.
Cost: two `(n+1)`-square Cholesky factors and a 2x2 solve, instead of a `(2n+5)`-square
factor and a rank-one update; no custom call (it cannot deadlock under `shard_map`).
The result is the KKT system's solution, not an approximation of it:
tests/test_fast_dynamics.py compares it with LAPACK on the full system at 1e-12.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp

from twfbip_jax.physics.body_frame import Entries, from_quasi, momentum_nu, side_block, to_quasi
from twfbip_jax.structure.coordinates import SIDES, modal_slice
from twfbip_jax.eom.scalars import Scalars, dot, unpack
from twfbip_jax.eom.small_linalg import cho_solve_entries, cholesky_entries


def solve_rolling(e: Entries, phi, r: Sequence, lateral_acceleration) -> tuple[Scalars, object]:
    """`(q_ddot, lam)` from the entries `e` of `M_nu` at heading `phi`, the right-hand
    side `r` (generalised forces and velocity terms, full coordinates) and the lateral
    acceleration `z_v = (B q_ddot)_v` that the constraint imposes.

    The heading-frame system is `K (z, lam) = (B r, z_v)` with the symmetric
    `K = [[M_nu, e_v], [e_v^T, 0]]`, solved through `lax.custom_linear_solve`: its
    derivatives (forward and reverse, in `r` and in the entries) are solves with the
    same `K` and products with it (`momentum_nu`), not derivatives of the elimination's
    square roots and divisions, which XLA compiled into a reverse pass 9x the forward's.
    """
    n = len(e.s0)
    N = 2 * n + 5
    b = to_quasi(phi, r)

    # One array in and out (not a tuple of scalars): JAX's transpose of custom_linear_solve
    # fails on a symbolic-zero cotangent, which an unused entry (lam, in the vector field) is.
    def matvec(x):
        xs = unpack(x)
        z, lam = xs[:N], xs[N]
        Mz = momentum_nu(e, z)
        return jnp.stack([m + lam if i == 1 else m for i, m in enumerate(Mz)] + [z[1]])

    def solve(_, c):
        cs = unpack(c)
        z, lam = _eliminate(e, n, cs[:N], cs[N])
        return jnp.stack(z + (lam,))

    x = unpack(jax.lax.custom_linear_solve(matvec, jnp.stack(b + (lateral_acceleration,)), solve, symmetric=True))
    return from_quasi(phi, x[:N]), x[N]


def _eliminate(e: Entries, n: int, b: Sequence, z_v):
    """`(z, lam)` with `M_nu z + lam e_v = b` and `z`'s lateral entry `z_v`."""
    b_phi = b[2] - e.v_phi * z_v
    h, rest, kappa, eps = [], [], [], []
    for j in range(2):
        L = cholesky_entries(side_block(e, j))
        b_side = (b[3 + j],) + tuple(b[modal_slice(j, n)])
        h.append(cho_solve_entries(L, e.g[j]))  # D_j^-1 g_j
        rest.append(cho_solve_entries(L, b_side))  # D_j^-1 b_j
        kappa.append(dot(e.g[j], h[j]))
        eps.append(dot(e.g[j], rest[j]))
    s1, s2 = SIDES
    a = e.a
    # The Schur complement on (u, phi_dot), and its right-hand side.
    A11 = e.uu - kappa[0] - kappa[1]
    A12 = -a * (s1 * kappa[0] + s2 * kappa[1])
    A22 = e.phi_phi - a**2 * (kappa[0] + kappa[1])
    r1 = b[0] - eps[0] - eps[1]
    r2 = b_phi - a * (s1 * eps[0] + s2 * eps[1])
    det = A11 * A22 - A12 * A12
    z_u = (A22 * r1 - A12 * r2) / det
    z_phi = (A11 * r2 - A12 * r1) / det
    sides = [[x - y * (z_u + SIDES[j] * a * z_phi) for x, y in zip(rest[j], h[j])] for j in range(2)]
    lam = b[1] - e.vv * z_v - e.v_phi * z_phi
    z = (z_u, z_v, z_phi, sides[0][0], sides[1][0]) + tuple(sides[0][1:]) + tuple(sides[1][1:])
    return z, lam
