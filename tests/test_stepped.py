"""The stepped-beam basis and self-weight stiffness against an independent FE beam.

`fe_reference.py` shares no code with the model. Frequencies of the clamped rig
come in pairs (two identical beams), so each beam's modes are every other value.
"""

from __future__ import annotations

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import twfbip_jax as tj
from twfbip_jax.physics.basis.stepped import stepped_modes
from twfbip_jax.physics.integrals import modal_integrals
from twfbip_jax.analysis.linearize import modal_pencil, natural_frequencies, natural_frequencies_hz
from twfbip_jax.physics.params import Params

from fe_reference import SteppedBeam, frequencies_hz, moment_tip_closed_form, tip_per_patch_moment

FIELDS = ("L", "t_b", "b", "E_b", "rho_b", "L_p", "t_p", "b_p", "E_p", "rho_p")
N_ELEMENTS = 300  # Hermite cubics: ~1e-9 relative at mode 4, ~1e-8 at mode 8


def fe_beam(p: Params) -> SteppedBeam:
    return SteppedBeam.from_fields(**{k: float(getattr(p, k)) for k in FIELDS})


def one_beam(freqs) -> np.ndarray:
    """One beam's frequencies from the clamped rig's pairs (checking that they pair)."""
    f = np.asarray(freqs)
    np.testing.assert_allclose(f[0::2], f[1::2], rtol=1e-9)
    return f[0::2]


@pytest.fixture(scope="module")
def paper_fe():
    beam = fe_beam(Params.paper(8))
    return {
        "freq": frequencies_hz(beam, N_ELEMENTS, 8),
        "freq_coarse": frequencies_hz(beam, N_ELEMENTS // 2, 8),
        "freq_weight": frequencies_hz(beam, N_ELEMENTS, 4, axial_weight_g=9.81),
        "tip": tip_per_patch_moment(beam),
        "beam": beam,
    }


def test_fe_reference_is_converged(paper_fe):
    # Error O(h^4): the fine mesh is 16x closer than the coarse one's distance to it.
    err = np.abs(paper_fe["freq_coarse"][:4] / paper_fe["freq"][:4] - 1) / 15
    assert np.all(err < 1e-7), err
    # The patch moment's static deflection is piecewise quadratic: FE is exact for it.
    assert paper_fe["tip"] == pytest.approx(moment_tip_closed_form(paper_fe["beam"]), rel=1e-9)


@pytest.mark.parametrize("n", [2, 4])
def test_stepped_frequencies_match_fe(paper_fe, n):
    f = one_beam(natural_frequencies(Params.paper(n), tj.Model(rig=tj.Clamped(), basis=tj.SteppedBasis()))["freq_hz"])
    assert f.shape == (n,)
    np.testing.assert_allclose(f, paper_fe["freq"][:n], rtol=1e-6)


def test_stepped_roots_give_the_ritz_frequencies(paper_fe):
    # The Rayleigh-Ritz frequencies of the exact modes are the roots themselves, and
    # mode 8 (b_2 (L - L_p) ~ 21) is as accurate as mode 1.
    p = Params.paper(8)
    modes = stepped_modes(p, 8)
    beam = fe_beam(p)
    from_roots = np.asarray(modes.b2) ** 2 * math.sqrt(beam.EI2 / beam.mu2) / (2 * math.pi)
    f = one_beam(natural_frequencies(p, tj.Model(rig=tj.Clamped(), basis=tj.SteppedBasis()))["freq_hz"])
    np.testing.assert_allclose(f, from_roots, rtol=1e-10)
    np.testing.assert_allclose(f, paper_fe["freq"], rtol=1e-7)


def test_uniform_frequencies_approach_fe_from_above(paper_fe):
    first_three = np.array([
        one_beam(natural_frequencies(Params.paper(n), tj.Model(rig=tj.Clamped()))["freq_hz"])[:3].tolist() + [np.nan] * (3 - min(n, 3))
        for n in range(1, 9)
    ])
    fe = paper_fe["freq"][:3]
    for k in range(3):
        f = first_three[k:, k]  # mode k+1 exists from n = k+1 on
        assert np.all(f > fe[k] * (1 + 1e-6)), (k, f, fe[k])
        assert np.all(np.diff(f) < 0), (k, f)


def test_stepped_equals_uniform_without_patch():
    p = Params.paper(8).replace(E_p=0.0, rho_p=0.0)
    xs = jnp.linspace(0.0, float(p.L), 41)
    a = jax.vmap(lambda x: tj.SteppedBasis().shapes(p, 8, x))(xs)
    b = jax.vmap(lambda x: tj.UniformBasis().shapes(p, 8, x))(xs)
    for k in range(3):
        scale = np.max(np.abs(np.asarray(b[k])), axis=0)
        assert np.max(np.abs(np.asarray(a[k] - b[k])) / scale) < 1e-11


def test_boundary_and_junction_conditions():
    p = Params.paper(8)
    basis = tj.SteppedBasis()
    beam = fe_beam(p)
    L, L_p = float(p.L), float(p.L_p)
    shapes = jax.jit(lambda x: basis.shapes(p, 8, x))
    third = jax.jit(jax.jacfwd(lambda x: basis.shapes(p, 8, x)[2]))
    W = lambda x: shapes(jnp.asarray(x))
    W3 = lambda x: third(jnp.asarray(x))  # W'''
    at0, atL = W(0.0), W(L)
    assert np.max(np.abs(np.asarray(at0[0]))) < 1e-14 and np.max(np.abs(np.asarray(at0[1]))) < 1e-12
    assert np.max(np.abs(np.asarray(atL[2]) * L**2)) < 1e-9  # free: no moment
    assert np.max(np.abs(np.asarray(W3(L)) * L**3)) < 1e-8  # free: no shear
    np.testing.assert_allclose(np.asarray(atL[0]), [2.0, -2.0] * 4, rtol=1e-12)  # normalisation
    # Continuity at the patch end of w, w', EI w'' and (EI w'')', from either side.
    left, right = W(np.nextafter(L_p, 0.0)), W(np.nextafter(L_p, 1.0))
    scale = np.asarray([1.0, 1 / L, 1 / L**2])
    for k in range(2):
        np.testing.assert_allclose(np.asarray(left[k]), np.asarray(right[k]), atol=1e-9 * 8**k / L**k)
    np.testing.assert_allclose(beam.EI1 * np.asarray(left[2]), beam.EI2 * np.asarray(right[2]),
                               atol=1e-9 * beam.EI2 * 64 * scale[2])
    shear_l = beam.EI1 * np.asarray(W3(np.nextafter(L_p, 0.0)))
    shear_r = beam.EI2 * np.asarray(W3(np.nextafter(L_p, 1.0)))
    np.testing.assert_allclose(shear_l, shear_r, atol=1e-9 * beam.EI2 * 512 / L**3)


def test_stepped_modes_are_orthogonal():
    p = Params.paper(8)
    I = modal_integrals(p, tj.SteppedBasis())
    for A in (np.asarray(I.stiffness), np.asarray(I.modal_mass)):
        d = np.sqrt(np.diag(A))
        off = A / np.outer(d, d) - np.eye(8)
        assert np.max(np.abs(off)) < 1e-10


def test_self_weight_shift_matches_fe(paper_fe):
    p = Params.paper(4)
    f = one_beam(natural_frequencies(p, tj.Model(rig=tj.Clamped(), basis=tj.SteppedBasis(), self_weight_stiffness=True))["freq_hz"])
    np.testing.assert_allclose(f, paper_fe["freq_weight"], rtol=1e-6)
    assert np.all(f < paper_fe["freq"][:4])  # the upright beam's weight softens it


@pytest.mark.parametrize("basis", ["uniform", "stepped"])
def test_greenhill_critical_load(basis):
    """A uniform cantilever buckles under its own weight at q L^3 / EI = 7.837."""
    p = Params.paper(4).replace(E_p=0.0, rho_p=0.0)
    EI = float(p.E_b * p.b * p.t_b**3 / 12)
    mu = float(p.rho_b * p.b * p.t_b)
    L = float(p.L)

    def lowest_eigenvalue(g):
        M, K = modal_pencil(p.replace(g=g), tj.Model(rig=tj.Clamped(), basis=tj.BASES[basis](), self_weight_stiffness=True))
        return scipy.linalg.eigh(np.asarray(K), np.asarray(M), eigvals_only=True)[0]

    # Bisection on g for the first clamped-rig frequency to vanish.
    lo, hi = 0.0, 1000.0
    assert lowest_eigenvalue(lo) > 0 > lowest_eigenvalue(hi)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if lowest_eigenvalue(mid) > 0 else (lo, mid)
    load = 0.5 * (lo + hi) * mu * L**3 / EI
    assert load == pytest.approx(7.837, rel=0.01)
    assert load >= 7.837 * (1 - 1e-4)  # Ritz: from above
    # Just past it, the upright beam has a growing mode instead of its first frequency.
    past = natural_frequencies(p.replace(g=1.02 * hi), tj.Model(rig=tj.Clamped(), basis=tj.BASES[basis](), self_weight_stiffness=True))
    assert len(past["growth_rate_per_s"]) == 2


def test_static_tip_per_volt(paper_fe):
    gamma = float(Params.paper().gamma[0])
    fe_tip = gamma * paper_fe["tip"]

    @functools.partial(jax.jit, static_argnums=(1, 2))
    def modal_tip(p, n, basis):
        I = modal_integrals(p, tj.BASES[basis]())
        q = jnp.linalg.solve(I.stiffness, gamma * I.slope_at_patch)
        return I.tip @ q

    # Exact modes: the modal series of a point moment converges like n^-2.
    errors = [abs(float(modal_tip(Params.paper(n), n, "stepped")) / fe_tip - 1) for n in (2, 4, 8)]
    assert errors[2] < 3e-3 and errors[1] < 1e-2 and errors[0] < 6e-2, errors
    assert abs(float(modal_tip(Params.paper(8), 8, "uniform")) / fe_tip - 1) > errors[2]


def test_frequency_gradient_matches_finite_differences():
    p = Params.paper(4)
    x0 = jnp.array([float(p.E_b), float(p.L_p)])

    def freqs(x):
        q = eqx.tree_at(lambda P: (P.E_b, P.L_p), p, (x[0], x[1]))
        return natural_frequencies_hz(q, tj.Model(rig=tj.Clamped(), basis=tj.SteppedBasis()))[::2]

    J = np.asarray(jax.jacfwd(freqs)(x0))
    freqs_jit = jax.jit(freqs)
    for k in range(2):
        h = 1e-5 * float(x0[k])
        e = jnp.zeros(2).at[k].set(h)
        fd = (np.asarray(freqs_jit(x0 + e)) - np.asarray(freqs_jit(x0 - e))) / (2 * h)
        np.testing.assert_allclose(J[:, k], fd, rtol=1e-6, atol=1e-8 * np.max(np.abs(fd)))


def test_root_derivatives_in_reverse_mode():
    # jax.grad transposes the implicit-function JVP of the root solve.
    p = Params.paper(4)

    def b2_sum(x):
        q = eqx.tree_at(lambda P: (P.E_b, P.L_p, P.E_p), p, (x[0], x[1], x[2]))
        modes = stepped_modes(q, 4)
        return jnp.sum(modes.b2 * p.L) + jnp.sum(modes.coef)

    x0 = jnp.array([float(p.E_b), float(p.L_p), float(p.E_p)])
    np.testing.assert_allclose(
        np.asarray(jax.jit(jax.grad(b2_sum))(x0)), np.asarray(jax.jit(jax.jacfwd(b2_sum))(x0)), rtol=1e-9
    )


def test_modes_under_jit_and_vmap_with_traced_parameters():
    p = Params.paper(8)
    E_p = jnp.array([0.0, 15e9, float(p.E_p), 90e9])
    batch = jax.vmap(lambda e: eqx.tree_at(lambda P: P.E_p, p, e))(E_p)
    b2 = jax.jit(jax.vmap(lambda q: stepped_modes(q, 8).b2))(batch)
    for i, e in enumerate(np.asarray(E_p)):
        beam = fe_beam(p.replace(E_p=e))
        fe = frequencies_hz(beam, 200, 8)
        f = np.asarray(b2[i]) ** 2 * math.sqrt(beam.EI2 / beam.mu2) / (2 * math.pi)
        np.testing.assert_allclose(f, fe, rtol=1e-6)


def test_experiments_fe_beam_agrees_with_test_reference(paper_fe):
    """The convergence study's own FE beam (numpy only, used by `twfbip reproduce`) gives
    the test reference's numbers: two independent codes, checked against each other."""
    from experiments.fe_beam import FEBeam, fe_frequencies_hz, fe_tip_per_moment

    p = Params.paper(2)
    beam = FEBeam.from_params(p)
    np.testing.assert_allclose(fe_frequencies_hz(beam, 4), paper_fe["freq"][:4], rtol=1e-7)
    np.testing.assert_allclose(fe_frequencies_hz(beam, 4, g_axial=9.81), paper_fe["freq_weight"], rtol=1e-7)
    np.testing.assert_allclose(fe_tip_per_moment(beam), paper_fe["tip"], rtol=1e-9)
