"""A small finite-element Euler-Bernoulli beam: the independent check of the modal model.

Numpy only, no code shared with `twfbip_jax` (section properties are computed
here from the raw Table I fields). Two-segment clamped-free beam, Hermite cubic
elements with DOFs `(w, h w')` per node (rotations scaled by the element size to keep
the matrices balanced), a node at `L_p`, consistent mass, and optionally the geometric
stiffness of the beam's own weight. The eigenvalues are refined by the Rayleigh
quotient summed element by element (curvatures at Gauss points), which avoids the
`~cond(K) eps` error of the eigen-solver at a few hundred elements. The tests keep
their own copy (`tests/fe_reference.py`) so that neither checks itself.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

_GAUSS_POINTS, _GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(6)  # exact to degree 11


@dataclasses.dataclass(frozen=True)
class FEBeam:
    """`EI1, mu1` on `[0, L_p]` (beam + patch), `EI2, mu2` on `[L_p, L]` (beam), SI units."""

    L: float
    L_p: float
    EI1: float
    mu1: float
    EI2: float
    mu2: float

    @classmethod
    def from_params(cls, p) -> "FEBeam":
        """From a `Params` (only its raw fields are read; the section formulas of docs/model.md)."""
        f = {k: float(getattr(p, k)) for k in ("L", "t_b", "b", "E_b", "rho_b", "L_p", "t_p", "b_p", "E_p", "rho_p")}
        zbar = (f["t_b"] + f["t_p"]) / 2
        EI_b = f["E_b"] * f["b"] * f["t_b"] ** 3 / 12
        EI_p = f["E_p"] * (f["b_p"] * f["t_p"] ** 3 / 12 + f["b_p"] * f["t_p"] * zbar**2)
        mu_b = f["rho_b"] * f["b"] * f["t_b"]
        mu_p = f["rho_p"] * f["b_p"] * f["t_p"]
        return cls(L=f["L"], L_p=f["L_p"], EI1=EI_b + EI_p, mu1=mu_b + mu_p, EI2=EI_b, mu2=mu_b)

    def weight_above(self, x):
        """`int_x^L mu ds` [kg]: the axial load per unit gravity."""
        return self.mu2 * (self.L - x) + (self.mu1 - self.mu2) * np.maximum(self.L_p - x, 0.0)


def _nodes(beam: FEBeam, n_elements: int) -> np.ndarray:
    n1 = max(1, round(n_elements * beam.L_p / beam.L))
    n2 = max(1, n_elements - n1)
    return np.concatenate([np.linspace(0.0, beam.L_p, n1 + 1), np.linspace(beam.L_p, beam.L, n2 + 1)[1:]])


def _element(beam: FEBeam, x0: float, x1: float, h_ref: float):
    """Scaled Hermite functions (4, G), their x-derivatives, Gauss weights, properties."""
    h = x1 - x0
    s = (_GAUSS_POINTS + 1) / 2
    # Rotation DOFs are h_ref w': their shape functions carry h / h_ref.
    r = h / h_ref
    N = np.stack([1 - 3 * s**2 + 2 * s**3, r * (s - 2 * s**2 + s**3), 3 * s**2 - 2 * s**3, r * (s**3 - s**2)])
    dN = np.stack([6 * (s**2 - s), r * (1 - 4 * s + 3 * s**2), 6 * (s - s**2), r * (3 * s**2 - 2 * s)]) / h
    d2N = np.stack([12 * s - 6, r * (6 * s - 4), 6 - 12 * s, r * (6 * s - 2)]) / h**2
    patch = 0.5 * (x0 + x1) < beam.L_p
    return N, dN, d2N, _GAUSS_WEIGHTS * h / 2, (beam.EI1 if patch else beam.EI2), (beam.mu1 if patch else beam.mu2), \
        beam.weight_above(x0 + s * h)


def _assemble(beam: FEBeam, n_elements: int, g_axial: float):
    nodes = _nodes(beam, n_elements)
    h_ref = beam.L / n_elements
    size = 2 * len(nodes)
    K, M = np.zeros((size, size)), np.zeros((size, size))
    for e in range(len(nodes) - 1):
        N, dN, d2N, w, EI, mu, above = _element(beam, nodes[e], nodes[e + 1], h_ref)
        k = EI * (d2N * w) @ d2N.T - g_axial * (dN * (w * above)) @ dN.T
        K[2 * e : 2 * e + 4, 2 * e : 2 * e + 4] += k
        M[2 * e : 2 * e + 4, 2 * e : 2 * e + 4] += mu * (N * w) @ N.T
    return K[2:, 2:], M[2:, 2:], nodes, h_ref  # clamp: w(0) = w'(0) = 0


def _rayleigh(beam: FEBeam, nodes, h_ref, u, g_axial) -> float:
    full = np.concatenate([[0.0, 0.0], u])
    num = den = 0.0
    for e in range(len(nodes) - 1):
        N, dN, d2N, w, EI, mu, above = _element(beam, nodes[e], nodes[e + 1], h_ref)
        ue = full[2 * e : 2 * e + 4]
        num += EI * w @ (ue @ d2N) ** 2 - g_axial * (w * above) @ (ue @ dN) ** 2
        den += mu * w @ (ue @ N) ** 2
    return num / den


def fe_frequencies_hz(beam: FEBeam, count: int = 4, n_elements: int = 300, g_axial: float = 0.0) -> np.ndarray:
    """First `count` clamped-free frequencies [Hz]; `g_axial` is gravity along the upright beam."""
    K, M, nodes, h_ref = _assemble(beam, n_elements, g_axial)
    # Generalised symmetric eigenproblem by Cholesky (numpy only: experiments run
    # without the test extras); the Rayleigh quotient below then refines each value.
    C = np.linalg.cholesky(M)
    Cinv = np.linalg.inv(C)
    _, y = np.linalg.eigh(Cinv @ K @ Cinv.T)
    vecs = Cinv.T @ y[:, :count]
    lam = np.array([_rayleigh(beam, nodes, h_ref, vecs[:, k], g_axial) for k in range(count)])
    return np.sqrt(np.where(lam > 0, lam, np.nan)) / (2 * math.pi)


def fe_tip_per_moment(beam: FEBeam, n_elements: int = 20) -> float:
    """Static tip deflection per unit patch moment [m / (N m)] (load on the rotation at `L_p`).

    Exact at any mesh with a node at `L_p`: the deflection is piecewise quadratic/linear.
    """
    K, _, nodes, h_ref = _assemble(beam, n_elements, 0.0)
    i = int(np.argmin(np.abs(nodes - beam.L_p)))
    F = np.zeros(K.shape[0])
    F[2 * i - 1] = 1.0 / h_ref  # the work conjugate of the scaled rotation h_ref w'
    return float(np.linalg.solve(K, F)[-2])
