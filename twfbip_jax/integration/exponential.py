"""The beams' linear modal part integrated exactly: an exponential Runge-Kutta solver.

On the split of `modal_split`, `y' = A y + N(t, y)` with `A` the field's Jacobian at
rest in the beams' columns and `N = f - A y` the remainder, which is not stiff (its
fastest eigenvalue is the Baumgarte rate, about 40 1/s, against 5,859 rad/s for the
whole field at n = 8). An exponential integrator takes `e^{hA}` and its
phi-functions `phi_k(hA)` exactly and quadratures only `N`, so its step follows the
accuracy of the motion alone, never the stability limit of the highest mode.

The scheme is Cox and Matthews' ETDRK4 (four stages at `0, 1/2, 1/2, 1`; order four,
and exact for the clamped rig's linear part with a held input), written in
Hochbruck and Ostermann's phi-function form. The step-size controller's error estimate
is the difference between the step and the exponential trapezoid rule
`u_0 + h (phi_1(hA) f(y_0) + phi_2(hA) (N_5 - N_1))`, with `N_5` the remainder at the new
solution (a fifth evaluation per step): an estimate of order two, whose `h^3 N''` sees
how fast the remainder moves within the step. The sharper embedding of order three (the
exponential form of classical RK4's FSAL pair, `h (4 phi_3 - phi_2)(hA) (N_4 - N_5)`)
measures only the error of the last stage, and on the robot the solve's true error was
3e3 (n = 2) to 2e5 (n = 8) times its tolerance with it (BENCHMARKS.md, "The exponential integrator").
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
input); it is diagonalisable when its beam block is (distinct or decoupled modes) and
not singular, so that the zero eigenvalues have a full set of eigenvectors.

`ExponentialRK` has the split's term structure (`modal_split.wants_split` sees a pair of
terms), so `simulate` hands it the split unchanged.

What it buys (BENCHMARKS.md): its steps do not grow with the modes (1,572 at n = 2, 1,298
at n = 8 on the straight run at rtol 1e-8, against Dopri8's 396 and 3,427), but the
remainder is, most likely, not slow once the bases tilt (the beams' terms through the configuration's
mass matrix, which `A`, fixed at rest, leaves in `N`, move at the modal frequencies), and
at equal accuracy it costs 4.4x Dopri8 at n = 2 and 2.2x at n = 8. `Automatic` does not
choose it.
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


def _eigen(A: Float[Array, "M M"]):
    """`(lambda, V, V^-1)` of `A`, its gradient stopped (module docstring)."""
    lam, V = jnp.linalg.eig(jax.lax.stop_gradient(A))
    return lam, V, jnp.linalg.inv(V)


def phi_matrices(A: Float[Array, "M M"], h) -> tuple[Complex[Array, "M M"], ...]:
    """`phi_k(hA)`, k = 0..3, through the eigen-decomposition of `A`, as the solver applies them."""
    lam, V, W = _eigen(A)
    return tuple((V * p[None, :]) @ W for p in phi_functions(h * lam))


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
    """ETDRK4 on the split `(N, A y)`, its error estimated against the exponential trapezoid rule (module docstring).

    The terms are `modal_split.terms`' pair: the remainder `f - A y` and the linear term,
    whose vector field is linear in the state (its matrix is read off by `jax.jacfwd`)."""

    term_structure: ClassVar = diffrax.MultiTerm[tuple[diffrax.AbstractTerm, diffrax.AbstractTerm]]
    interpolation_cls: ClassVar[Callable[..., ExponentialInterpolation]] = ExponentialInterpolation

    def order(self, terms):
        return 4

    def error_order(self, terms):
        return 3  # the trapezoid rule's local error is O(h^3)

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
        g, a, p2, p3 = _tableau(h * lam)
        lu0 = lam * (W @ z0)  # A y0 in eigen-coordinates

        def stage(n_s, i):
            # u_i - u_0 = h (g_i A u_0 + sum_j a_ij N_j), then N_i there, in eigen-coordinates:
            # N = f - A y with the constant A of the factors, so that the terms' sum is f itself,
            # tangents included (module docstring).
            du = h * (g[i] * lu0 + jnp.sum(a[i] * n_s, axis=0))
            z = z0 + jnp.real(V @ du)
            f = ravel_pytree(self.func(terms, t0 + jnp.asarray(NODES)[i] * h, unravel(z), args))[0]
            return n_s.at[i].set(W @ (f - A @ z)), z

        n_s, zs = jax.lax.scan(stage, jnp.zeros((STAGES,) + lam.shape, lam.dtype), jnp.arange(STAGES))
        n_m = 0.5 * (n_s[1] + n_s[2])
        # The new solution less the exponential trapezoid rule on N at 0 and at the new state
        # (module docstring): h [(4 phi_3 - 2 phi_2) N_1 + (4 phi_2 - 8 phi_3) N_m
        # + (4 phi_3 - phi_2) N_4 - phi_2 N_5].
        error = jnp.real(V @ (h * ((4.0 * p3 - 2.0 * p2) * n_s[0] + (4.0 * p2 - 8.0 * p3) * n_m
                                   + (4.0 * p3 - p2) * n_s[3] - p2 * n_s[4])))
        dense = dict(y0=y0, lam=lam, V=V, f0=lu0 + n_s[0], c1=-3.0 * n_s[0] + 4.0 * n_m - n_s[3],
                     c2=2.0 * n_s[0] - 4.0 * n_m + 2.0 * n_s[3])
        return unravel(zs[-1]), unravel(error), dense, solver_state, diffrax.RESULTS.successful


# Stage times of ETDRK4 as c_i h; the fifth stage is the new solution itself.
NODES = np.array([0.0, 0.5, 0.5, 1.0, 1.0])
STAGES = NODES.size


def _tableau(z: Complex[Array, " M"]) -> tuple[Complex[Array, "S M"], Complex[Array, "S S M"],
                                                Complex[Array, " M"], Complex[Array, " M"]]:
    """Cox and Matthews' ETDRK4 in increment form at `z = h lambda`: stage `i` is
    `u_i = u_0 + h (g_i lambda u_0 + sum_j a_ij N_j)`, each coefficient a function of `z`.

    With `q_1 = phi_1(z / 2)`: `u_2 - u_0 = (h/2) q_1 (lambda u_0 + N_1)`, `u_3` likewise with
    `N_2`, `u_4 = e^{z/2} u_2 + (h/2) q_1 (2 N_3 - N_1)` (so `g_4 = phi_1(z)`), and the new
    solution `phi_1 (lambda u_0 + N_1) + (-3 phi_2 + 4 phi_3) N_1 + (2 phi_2 - 4 phi_3)(N_2 + N_3)
    + (4 phi_3 - phi_2) N_4`: the exponential quadrature of the quadratic through N at 0, h/2
    (the mean of N_2 and N_3) and h. Also returns `phi_2(z)`, `phi_3(z)`, for the error estimate."""
    _, q1, _, _ = phi_functions(0.5 * z)
    _, p1, p2, p3 = phi_functions(z)
    e_half = 1.0 + 0.5 * z * q1  # e^{z/2}, without cancelling its 1
    zero = jnp.zeros_like(z)
    g = jnp.stack([zero, 0.5 * q1, 0.5 * q1, p1, p1])
    rows = [
        [zero] * STAGES,
        [0.5 * q1] + [zero] * 4,
        [zero, 0.5 * q1] + [zero] * 3,
        [0.5 * q1 * (e_half - 1.0), zero, q1, zero, zero],
        [p1 - 3.0 * p2 + 4.0 * p3, 2.0 * p2 - 4.0 * p3, 2.0 * p2 - 4.0 * p3, 4.0 * p3 - p2, zero],
    ]
    return g, jnp.stack([jnp.stack(r) for r in rows]), p2, p3
