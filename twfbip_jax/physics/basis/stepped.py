"""Exact clamped-free modes of the two-segment (beam + patch) Euler-Bernoulli beam.

Segment 1, `[0, L_p]`: `EI_1 = beam_EI + patch_EI`, `mu_1 = beam_mu + patch_mu`;
segment 2, `[L_p, L]`: the bare beam, `EI_2`, `mu_2`. At a frequency `omega` each
segment solves `EI w'''' = omega^2 mu w` with wavenumber `b_k = (omega^2 mu_k / EI_k)^(1/4)`.

Each segment is written in the two solutions that already meet its own end
condition, in a form that stays O(1) at every mode (no `cosh - sinh` cancellation):

- segment 1 (clamped at 0, `xi = b_1 x`, `phi_1 = b_1 L_p`):
  `P_1 = (e^-xi - cos xi + sin xi) / 2` and `Q_1 = e^-phi_1 (sinh xi - sin xi) / 2`;
- segment 2 (free at L, `tau = b_2 (L - x)`, `phi_2 = b_2 (L - L_p)`):
  `P_2 = (e^-tau + cos tau - sin tau) / 2` and `Q_2 = e^-phi_2 (sinh tau + sin tau) / 2`.

`P` carries the oscillation and the boundary layer at its own end, `Q` the part
that grows towards the junction, scaled there to O(1); for a short segment
(`phi -> 0`) the pair tends to the `x^2, x^3` solutions, so neither end of the
spectrum loses digits. Continuity of `w, w', EI w'', (EI w'')'` at `L_p`, each row
divided by `b_2^k` (and `EI_2`), gives a 4x4 transfer matrix `M(s)` in the unknowns
`(C, D, c, d)` of `w = C P_1 + D Q_1` and `w = c P_2 + d Q_2`: its entries are O(1) and its
determinant vanishes exactly at the eigenfrequencies.

The frequency variable is the total phase `s = b_1 L_p + b_2 (L - L_p)`: modes are
about `pi` apart in `s` whatever the step, and `s_n <= z_n (1 + kappa L_p / (L - L_p))`
(`z_n` the uniform roots, `kappa = b_1 / b_2`), the bound of a rigid root segment,
since `EI_1 >= EI_2` and `mu_1 >= mu_2`. The first `n` roots are bracketed by sign
changes of `det M` on a fixed grid below that bound and refined by bisection, all in
`jax.numpy` with a fixed number of steps (jit/vmap-safe, parameters traced); their
derivatives come from the implicit function theorem (`jax.custom_jvp`).

The mode is the null vector of `M`, normalised to the uniform basis's tip
deflection, `W_i(L) = 2 (-1)^(i+1)`, so that without a patch this basis equals
`UniformBasis` exactly. (A clamped-free mode with a motionless tip would defeat this
normalisation; none occurs for a stiffer, heavier root segment in practice, and the
tests check the modes over a wide range of patches.)
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from twfbip_jax.physics.params import Params, beam_EI, beam_mu, patch_EI, patch_mu
from twfbip_jax.physics.basis._base import AbstractBasis
from twfbip_jax.physics.basis.uniform import uniform_beta_L

# Where the root scan starts: below every first root (s_1 = 1.875 for a uniform beam),
# but away from s = 0, where the four solutions of each segment degenerate.
S_MIN = 0.3
# Grid points of the root scan per mode sought: roots are ~pi apart in s and the
# grid spacing is ~(s_max / (POINTS_PER_MODE n)), about 0.07 for the paper's beam.
POINTS_PER_MODE = 48
BISECTION_STEPS = 60  # bracket width / 2^60: far below double precision


# --- the segment solutions and their derivatives --------------------------------

def _clamped_pair(xi, phi):
    """`(P_1, Q_1)` and their first three derivatives in `xi`, shape (4, 2)."""
    em, c, s = jnp.exp(-xi), jnp.cos(xi), jnp.sin(xi)
    # e^-phi sinh(xi) and e^-phi cosh(xi) without overflow: xi <= phi on the segment.
    ep, emm = jnp.exp(xi - phi), jnp.exp(-xi - phi)
    sh, ch, e = 0.5 * (ep - emm), 0.5 * (ep + emm), jnp.exp(-phi)
    P = jnp.stack([em - c + s, -em + s + c, em + c - s, -em - s - c]) / 2
    Q = jnp.stack([sh - e * s, ch - e * c, sh + e * s, ch + e * c]) / 2
    return jnp.stack([P, Q], axis=-1)


def _free_pair(tau, phi):
    """`(P_2, Q_2)` and their first three derivatives in `tau`, shape (4, 2)."""
    em, c, s = jnp.exp(-tau), jnp.cos(tau), jnp.sin(tau)
    ep, emm = jnp.exp(tau - phi), jnp.exp(-tau - phi)
    sh, ch, e = 0.5 * (ep - emm), 0.5 * (ep + emm), jnp.exp(-phi)
    P = jnp.stack([em + c - s, -em - s - c, em - c + s, -em + s + c]) / 2
    Q = jnp.stack([sh + e * s, ch + e * c, sh - e * s, ch - e * c]) / 2
    return jnp.stack([P, Q], axis=-1)


# --- the characteristic matrix in nondimensional form ----------------------------
# c = (f_1, kappa, r): f_1 = phi_1 / s = kappa L_p / (kappa L_p + L - L_p),
# kappa = b_1 / b_2, r = EI_1 / EI_2. These three numbers fix the spectrum in s.

def _transfer_matrix(s, c):
    f1, kappa, r = c[0], c[1], c[2]
    phi1, phi2 = s * f1, s * (1 - f1)
    k = jnp.arange(4.0)
    # Row k: the k-th x-derivative divided by b_2^k, the moment and shear rows times EI/EI_2.
    left = (kappa**k * jnp.where(k >= 2, r, 1.0))[:, None] * _clamped_pair(phi1, phi1)
    # d/dx = -b_2 d/dtau on segment 2.
    right = ((-1.0) ** k)[:, None] * _free_pair(phi2, phi2)
    return jnp.concatenate([left, -right], axis=1)


# The six ways to split the columns into two pairs, with the sign of the permutation:
# det M = sum sign * det(rows 0,1 / cols i,j) * det(rows 2,3 / the other two cols).
_PAIRS = (((0, 1), (2, 3), 1.0), ((0, 2), (1, 3), -1.0), ((0, 3), (1, 2), 1.0),
          ((1, 2), (0, 3), 1.0), ((1, 3), (0, 2), -1.0), ((2, 3), (0, 1), 1.0))


def _det4(m):
    """Laplace expansion in 2x2 minors: a polynomial in M, smooth where M is singular."""
    def minor(r, c):
        return m[r[0], c[0]] * m[r[1], c[1]] - m[r[0], c[1]] * m[r[1], c[0]]

    return sum(sign * minor((0, 1), top) * minor((2, 3), bottom) for top, bottom, sign in _PAIRS)


def _characteristic(s, c):
    """`det M(s)`: zero exactly at the eigenfrequencies."""
    return _det4(_transfer_matrix(s, c))


def _scan_upper_bound(n: int, c, L_p_over_L2):
    """`s` below which the first `n` roots lie (rigid-root-segment bound, plus margin)."""
    z_n = uniform_beta_L(n)[-1]
    return 1.05 * z_n * (1 + c[1] * L_p_over_L2) + 1.0


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _roots(n: int, c, s_max):
    """The first `n` roots in `s` of `det M(s; c)` (NaN where fewer were bracketed)."""
    m = POINTS_PER_MODE * (n + 1)
    grid = S_MIN + (s_max - S_MIN) * jnp.linspace(0.0, 1.0, m)
    D = jax.vmap(lambda s: _characteristic(s, c))(grid)
    sign = jnp.where(D >= 0, 1, -1)
    change = sign[1:] != sign[:-1]
    count = jnp.cumsum(change)
    ks = jnp.arange(1, n + 1)
    # Index of the k-th sign change: the first interval where the count reaches k.
    idx = jax.vmap(lambda k: jnp.argmax(count >= k))(ks)
    found = count[-1] >= ks
    lo, hi = grid[idx], grid[idx + 1]
    f_lo = D[idx]

    def bisect(_, bracket):
        lo, hi, f_lo = bracket
        mid = 0.5 * (lo + hi)
        f_mid = jax.vmap(lambda s: _characteristic(s, c))(mid)
        same = jnp.sign(f_mid) == jnp.sign(f_lo)
        return jnp.where(same, mid, lo), jnp.where(same, hi, mid), jnp.where(same, f_mid, f_lo)

    lo, hi, _ = jax.lax.fori_loop(0, BISECTION_STEPS, bisect, (lo, hi, f_lo))
    return jnp.where(found, 0.5 * (lo + hi), jnp.nan)


@_roots.defjvp
def _roots_jvp(n, primals, tangents):
    # Implicit function theorem on det M(s(c), c) = 0: ds = -(dD/dc . dc) / (dD/ds).
    c, s_max = primals
    dc, _ = tangents
    s = _roots(n, c, s_max)
    dD_ds = jax.vmap(jax.grad(_characteristic, argnums=0), in_axes=(0, None))(s, c)
    dD_dc = jax.vmap(jax.grad(_characteristic, argnums=1), in_axes=(0, None))(s, c)
    return s, -(dD_dc @ dc) / dD_ds


class SteppedModes(eqx.Module):
    """The first `n` modes of one parameter set: wavenumbers and segment coefficients."""

    b1: Float[Array, " n"]
    b2: Float[Array, " n"]
    coef: Float[Array, "n 4"]  # (C, D, c, d), normalised to W(L) = 2 (-1)^(i+1)


def stepped_modes(params: Params, n: int) -> SteppedModes:
    """Wavenumbers and normalised coefficients of the first `n` stepped-beam modes."""
    EI1 = beam_EI(params) + patch_EI(params)
    mu1 = beam_mu(params) + patch_mu(params)
    EI2, mu2 = beam_EI(params), beam_mu(params)
    L_p, L2 = params.L_p, params.L - params.L_p
    kappa = ((mu1 / mu2) * (EI2 / EI1)) ** 0.25
    f1 = kappa * L_p / (kappa * L_p + L2)
    c = jnp.stack([f1, kappa, EI1 / EI2])
    s_max = jax.lax.stop_gradient(_scan_upper_bound(n, c, L_p / L2))
    s = _roots(n, c, s_max)
    b2 = s / (kappa * L_p + L2)

    def null_vector(s_i):
        # The tip coefficient c is the normalisation (W(L) = c), so set c = 1 and solve
        # the four junction equations for (C, D, d) in the least-squares sense (they
        # are consistent at a root): QR keeps it smooth and well conditioned.
        m = _transfer_matrix(s_i, c)
        A, rhs = m[:, jnp.array([0, 1, 3])], -m[:, 2]
        Q, R = jnp.linalg.qr(A)
        C, D, d = jax.scipy.linalg.solve_triangular(R, Q.T @ rhs)
        return jnp.stack([C, D, jnp.ones_like(C), d])

    v = jax.vmap(null_vector)(s)
    tip_sign = jnp.where(jnp.arange(n) % 2 == 0, 2.0, -2.0)
    coef = v * tip_sign[:, None]
    return SteppedModes(b1=kappa * b2, b2=b2, coef=coef)


def stepped_shapes(
    params: Params, modes: SteppedModes, x: Float[Array, ""]
) -> tuple[Float[Array, " n"], Float[Array, " n"], Float[Array, " n"]]:
    """`(W, W', W'')` of the modes at `x` in [0, L] (`W''` of the segment `x` is in;
    at `x = L_p` exactly, segment 1's)."""
    L_p, L = params.L_p, params.L
    b1, b2, coef = modes.b1, modes.b2, modes.coef

    def one(b1, b2, coef):
        # Each segment's formula is evaluated on its own segment only (clipped x),
        # so neither grows outside it.
        x1, x2 = jnp.minimum(x, L_p), jnp.maximum(x, L_p)
        left = _clamped_pair(b1 * x1, b1 * L_p) @ coef[:2]
        right = _free_pair(b2 * (L - x2), b2 * (L - L_p)) @ coef[2:]
        w1 = jnp.stack([left[0], b1 * left[1], b1**2 * left[2]])
        w2 = jnp.stack([right[0], -b2 * right[1], b2**2 * right[2]])
        return jnp.where(x <= L_p, w1, w2)

    out = jax.vmap(one)(b1, b2, coef)  # (n, 3)
    return out[:, 0], out[:, 1], out[:, 2]


class SteppedBasis(AbstractBasis):
    """Exact clamped-free modes of the beam with its patch on `[0, L_p]`."""

    def shapes(self, params: Params, n: int, x):
        return stepped_shapes(params, stepped_modes(params, n), x)
