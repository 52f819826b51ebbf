"""Uniform-beam modes: roots, boundary conditions and orthogonality up to mode 8."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import twfbip_jax as tj
from twfbip_jax.physics.integrals import modal_integrals


def test_beta_L_roots():
    z = np.array(tj.uniform_beta_L(8))
    np.testing.assert_allclose(z[:3], [1.8751040687, 4.6940911330, 7.8547574382], rtol=1e-10)
    # The same equation divided by cosh z, which stays O(1).
    np.testing.assert_allclose(np.cos(z) + 1 / np.cosh(z), 0, atol=1e-14)
    # Asymptote (2i - 1) pi / 2 for the higher roots.
    np.testing.assert_allclose(z[4:], (2 * np.arange(5, 9) - 1) * np.pi / 2, rtol=1e-6)


def test_mode_8_boundary_conditions_without_cancellation():
    p = tj.Params.paper(8)
    basis = tj.UniformBasis()
    z = np.array(tj.uniform_beta_L(8))
    W0, dW0, _ = basis.shapes(p, 8, jnp.asarray(0.0))
    np.testing.assert_allclose(W0, 0, atol=1e-12)
    np.testing.assert_allclose(dW0, 0, atol=1e-9 / float(p.L))
    # Free end: W''(L) = W'''(L) = 0, relative to the scale beta^2 and beta^3.
    d2 = lambda x: basis.shapes(p, 8, x)[2]
    W2L = d2(p.L)
    W3L = jax.jacfwd(d2)(p.L)
    beta = z / float(p.L)
    np.testing.assert_allclose(W2L / beta**2, 0, atol=1e-9)
    np.testing.assert_allclose(W3L / beta**3, 0, atol=1e-9)
    WL = basis.shapes(p, 8, p.L)[0]
    np.testing.assert_allclose(np.abs(WL), 2.0, rtol=1e-12)


def test_modes_orthonormal_on_bare_beam():
    # Without the patch, int mu W_i W_k = mu L delta_ik and int EI W_i'' W_k'' = EI beta_i^4 L delta_ik.
    p = tj.Params.paper(8).replace(E_p=0.0, rho_p=0.0)
    I = modal_integrals(p, tj.UniformBasis())
    mu, EI, L = float(tj.beam_mu(p)), float(tj.beam_EI(p)), float(p.L)
    np.testing.assert_allclose(I.modal_mass / (mu * L), np.eye(8), atol=1e-10)
    beta4 = (np.array(tj.uniform_beta_L(8)) / L) ** 4
    np.testing.assert_allclose(I.stiffness / (EI * L * np.sqrt(np.outer(beta4, beta4))), np.eye(8), atol=1e-10)


def test_analytic_cantilever_frequencies():
    """Clamped rig, no gravity, no patch: (beta_i L)^2 / L^2 sqrt(EI / rho A), i = 1..4."""
    p = tj.Params.paper(4).replace(g=0.0, E_p=0.0, rho_p=0.0)
    f = tj.natural_frequencies(p, tj.Model(rig=tj.Clamped()))["freq_hz"]
    analytic = np.asarray(tj.uniform_cantilever_hz(p, tj.uniform_beta_L(4)))
    np.testing.assert_allclose(f[0::2], analytic, rtol=1e-6)
    np.testing.assert_allclose(f[1::2], analytic, rtol=1e-6)  # beam 2 is the same beam


def test_patch_stiffens_first_mode(paper2):
    bare = tj.natural_frequencies(paper2.replace(E_p=0.0, rho_p=0.0), tj.Model(rig=tj.Clamped()))["freq_hz"][0]
    with_patch = tj.natural_frequencies(paper2, tj.Model(rig=tj.Clamped()))["freq_hz"][0]
    assert with_patch > bare * 1.1
