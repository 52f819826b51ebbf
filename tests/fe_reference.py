"""Test-only finite-element reference for the stepped clamped-free beam.

Shares no code with `twfbip_jax`: numpy/scipy only, properties computed here from
the raw Table I fields. Euler-Bernoulli beam, Hermite cubic elements (DOFs `w, w'`
per node), a node at `L_p`, consistent mass matrix, optional geometric stiffness of
an axial force `N(x)` (the beam's own weight). Element matrices are integrated by
Gauss-Legendre quadrature with enough points to be exact for the polynomial
integrands (properties are constant on each element, `N` is linear on it).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.linalg


@dataclasses.dataclass(frozen=True)
class SteppedBeam:
    """Two-segment beam: `EI1, mu1` on `[0, L_p]`, `EI2, mu2` on `[L_p, L]` (SI)."""

    L: float
    L_p: float
    EI1: float
    mu1: float
    EI2: float
    mu2: float

    @classmethod
    def from_fields(cls, L, t_b, b, E_b, rho_b, L_p, t_p, b_p, E_p, rho_p) -> "SteppedBeam":
        """The model's section properties (docs/model.md): `I_b = b t_b^3/12`, `I_p = b_p t_p^3/12 + b_p t_p zbar^2`."""
        zbar = (t_b + t_p) / 2
        EI_b = E_b * b * t_b**3 / 12
        EI_p = E_p * (b_p * t_p**3 / 12 + b_p * t_p * zbar**2)
        mu_b, mu_p = rho_b * b * t_b, rho_p * b_p * t_p
        return cls(L=L, L_p=L_p, EI1=EI_b + EI_p, mu1=mu_b + mu_p, EI2=EI_b, mu2=mu_b)


def _mesh(beam: SteppedBeam, n_elements: int) -> np.ndarray:
    """Node positions: uniform on each segment, a node at `L_p`, ~`n_elements` in all."""
    n1 = max(1, round(n_elements * beam.L_p / beam.L))
    n2 = max(1, n_elements - n1)
    return np.concatenate([np.linspace(0, beam.L_p, n1 + 1), np.linspace(beam.L_p, beam.L, n2 + 1)[1:]])


def _hermite(xi: np.ndarray, h: float):
    """Cubic Hermite shape functions on `[0, h]` at `xi in [0, 1]`, and d/dx, d2/dx2."""
    N = np.stack([1 - 3 * xi**2 + 2 * xi**3, h * (xi - 2 * xi**2 + xi**3), 3 * xi**2 - 2 * xi**3, h * (-xi**2 + xi**3)])
    dN = np.stack([-6 * xi + 6 * xi**2, h * (1 - 4 * xi + 3 * xi**2), 6 * xi - 6 * xi**2, h * (-2 * xi + 3 * xi**2)]) / h
    d2N = np.stack([-6 + 12 * xi, h * (-4 + 6 * xi), 6 - 12 * xi, h * (-2 + 6 * xi)]) / h**2
    return N, dN, d2N


def assemble(beam: SteppedBeam, n_elements: int, axial_weight_g: float = 0.0):
    """Global `(K, M, nodes)` with the clamp's two DOFs removed.

    DOFs per node are `(w, h w')` with `h = L / n_elements`: scaling the rotations by
    the element size keeps `K` and `M` well balanced. `axial_weight_g > 0` adds the
    geometric stiffness of the compressive weight of the beam above `x` (gravity `g`
    along the beam, towards the clamp): the potential `-1/2 g int (int_x^L mu) w'^2 dx`.
    """
    nodes = _mesh(beam, n_elements)
    n_dof = 2 * len(nodes)
    K = np.zeros((n_dof, n_dof))
    M = np.zeros((n_dof, n_dof))
    h_ref = beam.L / n_elements
    scale = np.array([1.0, 1.0 / h_ref, 1.0, 1.0 / h_ref])
    for e in range(len(nodes) - 1):
        N, dN, d2N, w, EI, mu, above = _element(beam, nodes[e], nodes[e + 1])
        N, dN, d2N = (a * scale[:, None] for a in (N, dN, d2N))
        ke = EI * (d2N * w) @ d2N.T
        me = mu * (N * w) @ N.T
        if axial_weight_g:
            ke = ke - axial_weight_g * (dN * (w * above)) @ dN.T
        dofs = slice(2 * e, 2 * e + 4)
        K[dofs, dofs] += ke
        M[dofs, dofs] += me
    return K[2:, 2:], M[2:, 2:], nodes


_GAUSS = np.polynomial.legendre.leggauss(6)  # exact to degree 11: the mass integrand is degree 6


def _element(beam: SteppedBeam, x0: float, x1: float):
    """Shape functions at the element's Gauss points, weights, and its properties."""
    h = x1 - x0
    xi = (_GAUSS[0] + 1) / 2
    on_patch = 0.5 * (x0 + x1) < beam.L_p
    EI = beam.EI1 if on_patch else beam.EI2
    mu = beam.mu1 if on_patch else beam.mu2
    x = x0 + xi * h
    above = beam.mu2 * (beam.L - x) + (beam.mu1 - beam.mu2) * np.maximum(beam.L_p - x, 0.0)
    return (*_hermite(xi, h), _GAUSS[1] * h / 2, EI, mu, above)


def _rayleigh_quotient(beam: SteppedBeam, nodes: np.ndarray, u: np.ndarray, h_ref: float, axial_weight_g: float):
    """`omega^2` of the shape `u` from element-wise energies.

    Summing positive element energies (curvature at the Gauss points, squared) avoids
    the cancellation of `u^T K u` with `K ~ EI / h^3`: the eigen-solver's `omega_1^2`
    is only good to ~cond(K) eps ~ 1e-8 at a few hundred elements, its Rayleigh
    quotient to ~1e-13 (second order in the eigenvector's error).
    """
    full = np.concatenate([[0.0, 0.0], u])
    full[1::2] /= h_ref
    strain = kinetic = 0.0
    for e in range(len(nodes) - 1):
        N, dN, d2N, w, EI, mu, above = _element(beam, nodes[e], nodes[e + 1])
        ue = full[2 * e : 2 * e + 4]
        strain += EI * np.sum(w * (d2N.T @ ue) ** 2) - axial_weight_g * np.sum(w * above * (dN.T @ ue) ** 2)
        kinetic += mu * np.sum(w * (N.T @ ue) ** 2)
    return strain / kinetic


def frequencies_hz(beam: SteppedBeam, n_elements: int = 400, count: int = 4, axial_weight_g: float = 0.0) -> np.ndarray:
    """First `count` clamped-free natural frequencies [Hz] (NaN for a buckled mode)."""
    K, M, nodes = assemble(beam, n_elements, axial_weight_g)
    if axial_weight_g == 0:
        # The inverse pencil (M, K) puts the low modes at the top of its spectrum,
        # where the eigen-solver's error is smallest relative to them.
        n = K.shape[0]
        inv_lam, vecs = scipy.linalg.eigh(M, K, subset_by_index=[n - count, n - 1])
        order = np.argsort(inv_lam)[::-1]
    else:  # K may be indefinite (past buckling)
        lam, vecs = scipy.linalg.eigh(K, M, subset_by_index=[0, count - 1])
        order = np.argsort(lam)
    h_ref = beam.L / n_elements
    lam = np.array([_rayleigh_quotient(beam, nodes, vecs[:, k], h_ref, axial_weight_g) for k in order])
    return np.sqrt(np.where(lam > 0, lam, np.nan)) / (2 * math.pi)


def tip_per_patch_moment(beam: SteppedBeam, n_elements: int = 20) -> float:
    """Static tip deflection per unit patch moment [m / (N m)].

    The patch's moment pair `Gamma V` at `x = 0` and `x = L_p`: the one at the clamp
    acts on a locked DOF, so the load is `Gamma V` on the rotation DOF at `L_p`. The
    exact solution is piecewise quadratic/linear, which Hermite cubics reproduce at
    any mesh with a node at `L_p`; a coarse mesh keeps rounding small.
    """
    K, _, nodes = assemble(beam, n_elements)
    i_patch = int(np.argmin(np.abs(nodes - beam.L_p)))
    h_ref = beam.L / n_elements
    F = np.zeros(K.shape[0])
    F[2 * i_patch + 1 - 2] = 1.0 / h_ref  # work conjugate of the scaled rotation h w'
    u = scipy.linalg.solve(K, F, assume_a="pos")
    return float(u[-2])


def moment_tip_closed_form(beam: SteppedBeam) -> float:
    """The same deflection by hand: curvature `1/EI_1` on `[0, L_p]`, straight beyond."""
    return beam.L_p * (beam.L - beam.L_p / 2) / beam.EI1
