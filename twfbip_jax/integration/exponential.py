"""The beams' linear modal part integrated exactly: an exponential Runge-Kutta solver.

On the split of `modal_split`, `y' = A y + N(t, y)` with `A` the field's Jacobian at
rest in the beams' columns and `N = f - A y` the remainder, which is not stiff (its
fastest eigenvalue is the Baumgarte rate, about 40 1/s, against 5,859 rad/s for the
whole field at n = 8). An exponential integrator takes `e^{hA}` and its
phi-functions `phi_k(hA)` exactly and quadratures only `N`, so its step follows the
accuracy of the motion alone, never the stability limit of the highest mode.

The scheme is Cox and Matthews' ETDRK4 (four stages at `0, 1/2, 1/2, 1`; order four,
and exact for the clamped rig's linear part with a held input), written in
Hochbruck and Ostermann's phi-function form. The step-size controller gets an embedded
estimate of order three: the same step with the last stage's `N` replaced by `N` at
the new solution (the exponential form of classical RK4's FSAL embedding with weights
`(1/6, 1/3, 1/3, 0, 1/6)`), so the error is `h (4 phi_3 - phi_2)(hA) (N_4 - N_5)`.
Between steps the solution is the exponential quadrature of the quadratic that
interpolates `N` at the stage times `0, h/2, h` (`ExponentialInterpolation`): the
step's end value exactly at `h`, of order three inside, with the stiff part exact.

The phi-functions are needed per step size, and the steps are adaptive. Rather than one
augmented matrix exponential per step (an `(R + 3)`-sized `expm` per stage), `A` is
diagonalised once per solve, `A = V diag(lambda) V^-1`: then `phi_k(hA)` is `phi_k(h
lambda)` on each eigenvector, a scalar function per eigenvalue and step, and the stages
work on the eigen-coordinates `u = V^-1 y`. The factors are taken of `A` with its
gradient stopped, and `N` is formed with that same constant matrix, so the tangents are
those of the full field `f` (the split cancels in them exactly) and no derivative of an
eigen-decomposition is ever taken (it would be singular: the two beams' modes coincide).
`A` has zero eigenvalues on the bases' columns and on the extra states (travel, held
input); it is diagonalisable because its beam block is not singular.

`ExponentialRK` has the split's term structure (`modal_split.wants_split` sees a pair of
terms), so `simulate` hands it the split unchanged.
"""

from __future__ import annotations

import math
from typing import Callable, ClassVar

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, Complex, Float, PyTree

SERIES_BELOW = 1.0  # |z| under which phi_k(z) is summed as its series (no cancellation)
SERIES_TERMS = 20  # at |z| < 1 the remainder is below 1/20! ~ 4e-19
MAX_PHI = 3


def phi_functions(z: Complex[Array, "*shape"]) -> tuple[Complex[Array, "*shape"], ...]:
    """`(phi_0, ..., phi_3)(z)` elementwise: `phi_0 = e^z`, `phi_{k+1}(z) = (phi_k(z) - 1/k!) / z`.

    The recurrence cancels where `|z|` is small; there the series `sum_j z^j / (j + k)!`."""
    small = jnp.abs(z) < SERIES_BELOW
    zs = jnp.where(small, z, 0.0)
    zl = jnp.where(small, 1.0, z)
    out = []
    direct = jnp.exp(zl)
    for k in range(MAX_PHI + 1):
        series = jnp.zeros_like(zs)
        for j in range(SERIES_TERMS - 1, -1, -1):  # Horner
            series = series * zs + 1.0 / float(math.factorial(j + k))
        out.append(jnp.where(small, series, direct))
        direct = (direct - 1.0 / math.factorial(k)) / zl
    return tuple(out)


def phi_matrices(A: Float[Array, "M M"], h) -> tuple[Complex[Array, "M M"], ...]:
    """`phi_k(hA)`, k = 0..3, through the eigen-decomposition of `A` (what the solver applies)."""
    lam, V = jnp.linalg.eig(A)
    W = jnp.linalg.inv(V)
    return tuple((V * p[None, :]) @ W for p in phi_functions(h * lam))


def _eigen(A: Float[Array, "M M"]):
    """`(lambda, V, V^-1)` of `A`, its gradient stopped (module docstring)."""
    lam, V = jnp.linalg.eig(jax.lax.stop_gradient(A))
    return lam, V, jnp.linalg.inv(V)


class ExponentialInterpolation(diffrax.AbstractLocalInterpolation):
    """The state inside a step: `y0` plus the exponential quadrature of `N`'s quadratic (module docstring)."""

    t0: Float[Array, ""]
    t1: Float[Array, ""]
    y0: PyTree[Array]
    lam: Complex[Array, " M"]
    V: Complex[Array, "M M"]
    # Eigen-coordinates of f(y0) = A y0 + N_0, and of the quadratic's coefficients in s / h.
    f0: Complex[Array, " M"]
    c1: Complex[Array, " M"]
    c2: Complex[Array, " M"]

    def _at(self, t):
        z0, unravel = ravel_pytree(self.y0)
        tau = t - self.t0
        h = self.t1 - self.t0
        theta = tau / jnp.where(h == 0, 1.0, h)
        _, p1, p2, p3 = phi_functions(tau * self.lam)
        # p(s) = N_0 + c1 (s/h) + c2 (s/h)^2, and int_0^tau e^{(tau-s)A} s^k ds = k! tau^(k+1) phi_(k+1)(tau A).
        du = tau * (p1 * self.f0 + theta * p2 * self.c1 + 2.0 * theta**2 * p3 * self.c2)
        return unravel(z0 + jnp.real(self.V @ du))

    def evaluate(self, t0, t1=None, left: bool = True) -> PyTree[Array]:
        del left
        if t1 is not None:
            return jax.tree.map(lambda a, b: a - b, self._at(t1), self._at(t0))
        return self._at(t0)


class ExponentialRK(diffrax.AbstractSolver):
    """ETDRK4 on the split `(N, A y)` with an embedded order-3 error estimate (module docstring).

    The terms are `modal_split.terms`' pair: the remainder `f - A y` and the linear term,
    whose vector field is linear in the state (its matrix is read off by `jax.jacfwd`)."""

    term_structure: ClassVar = diffrax.MultiTerm[tuple[diffrax.AbstractTerm, diffrax.AbstractTerm]]
    interpolation_cls: ClassVar[Callable[..., ExponentialInterpolation]] = ExponentialInterpolation

    def order(self, terms):
        return 4

    def error_order(self, terms):
        return 4  # the embedded solution is of order three: its local error is O(h^4)

    def init(self, terms, t0, t1, y0, args):
        z0, unravel = ravel_pytree(y0)
        linear = terms.terms[1]
        A = jax.jacfwd(lambda z: ravel_pytree(linear.vf(t0, unravel(z), args))[0])(jnp.zeros_like(z0))
        A = jax.lax.stop_gradient(A)
        lam, V, W = _eigen(A)
        return A, lam, V, W

    def func(self, terms, t0, y0, args):
        explicit, linear = terms.terms
        return jax.tree.map(jnp.add, explicit.vf(t0, y0, args), linear.vf(t0, y0, args))

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del made_jump  # nothing is carried from one step to the next but the factors of A
        A, lam, V, W = solver_state
        z0, unravel = ravel_pytree(y0)
        h = t1 - t0

        def N(t, z):
            # f - A z with the constant A of the factors: the sum of both terms is f itself,
            # tangents included (module docstring).
            y = unravel(z)
            f = ravel_pytree(self.func(terms, t, y, args))[0]
            return W @ (f - A @ z)

        def state(du):
            return z0 + jnp.real(V @ du)

        _, q1, _, _ = phi_functions(0.5 * h * lam)
        _, p1, p2, p3 = phi_functions(h * lam)
        half = 0.5 * h * q1  # (h/2) phi_1(hA/2)
        e_half = 1.0 + 0.5 * h * lam * q1  # e^{hA/2}, without cancelling its 1
        lu0 = lam * (W @ z0)  # A y0 in eigen-coordinates
        n_a = N(t0, z0)
        du_a = half * (lu0 + n_a)
        n_b = N(t0 + 0.5 * h, state(du_a))
        n_c = N(t0 + 0.5 * h, state(half * (lu0 + n_b)))
        n_d = N(t1, state(e_half * du_a + half * (lu0 + 2.0 * n_c - n_a)))
        n_m = 0.5 * (n_b + n_c)
        f0 = lu0 + n_a
        du_1 = h * (p1 * f0 + (-3.0 * p2 + 4.0 * p3) * n_a + (4.0 * p2 - 8.0 * p3) * n_m + (4.0 * p3 - p2) * n_d)
        z1 = state(du_1)
        n_5 = N(t1, z1)
        error = jnp.real(V @ (h * (4.0 * p3 - p2) * (n_d - n_5)))
        dense = dict(y0=y0, lam=lam, V=V, f0=f0, c1=-3.0 * n_a + 4.0 * n_m - n_d, c2=2.0 * n_a - 4.0 * n_m + 2.0 * n_d)
        return unravel(z1), unravel(error), dense, solver_state, diffrax.RESULTS.successful


def exponential_solver() -> ExponentialRK:
    """The exponential integrator of the beams' split (`SOLVERS["exponential"]`)."""
    return ExponentialRK()
