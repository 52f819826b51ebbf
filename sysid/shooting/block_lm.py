"""Levenberg-Marquardt on the block structure of multiple shooting.

Unknowns: one state `s_k` (size `d`) per segment and the shared parameters `z`
(size `p`). Residual rows come in two kinds:

- measurements of segment k: `r_k(s_k, z)`, Jacobian blocks `A_k = dr_k/ds_k`,
  `B_k = dr_k/dz`;
- the continuity defect after segment k: `c_k = w_k (F_k(s_k, z) - s_{k+1})`, with
  `F_k` the simulated end state, `Phi_k = dF_k/ds_k`, `G_k = dF_k/dz` and the
  weight `w_k` (the penalty; zero where segment k+1 starts another log).

So `J^T J` is block tridiagonal in the states, bordered by the parameters. The
step eliminates the states block by block (a block Cholesky / Thomas sweep over
the segments, `lax.scan`), then solves the `p x p` Schur complement for `z`:
`O(N (d + p)^3)` work and no dense `(N d + p)^2` matrix. The same Schur
complement at zero damping is the parameters' information with the segment states
as nuisance values: its inverse times the residual variance is their covariance.
`dense_jacobian` assembles the full matrix, for tests only.

The loop, the acceptance rule, the damping update and the statistical stop are
`sysid.solvers.loop`'s, shared with the dense fit; `BlockElimination` is the step
it takes on this structure.
"""

from __future__ import annotations

from typing import Any, Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int, PyTree

from sysid.solvers import loop
from sysid.solvers.loop import AbstractDescent
from sysid.solvers.progress import Progress, as_progress


class Blocks(eqx.Module):
    """Residuals and Jacobian blocks at one point (`N` segments, `R` rows each)."""

    r: Float[Array, "N R"]
    A: Float[Array, "N R d"]
    B: Float[Array, "N R p"]
    e: Float[Array, "N d"]  # F_k - s_{k+1} (unweighted; anything where w_k = 0)
    Phi: Float[Array, "N d d"]
    G: Float[Array, "N d p"]
    w: Float[Array, " N"]

    def residuals(self) -> Float[Array, " M"]:
        return jnp.concatenate([self.r.reshape(-1), (self.w[:, None] * self.e).reshape(-1)])

    def cost(self) -> Float[Array, ""]:
        return 0.5 * jnp.sum(self.residuals() ** 2)

    def apply(self, ds: Float[Array, "N d"], dz: Float[Array, " p"]) -> Float[Array, " M"]:
        """`J @ (ds, dz)`."""
        meas = jnp.einsum("nrd,nd->nr", self.A, ds) + jnp.einsum("nrp,p->nr", self.B, dz)
        next_ds = jnp.concatenate([ds[1:], jnp.zeros_like(ds[:1])])
        defect = self.w[:, None] * (jnp.einsum("nij,nj->ni", self.Phi, ds) + self.G @ dz - next_ds)
        return jnp.concatenate([meas.reshape(-1), defect.reshape(-1)])


class Normal(eqx.Module):
    """`J^T J` and `J^T r` in blocks: diagonal and upper off-diagonal state blocks, the border."""

    D: Float[Array, "N d d"]
    U: Float[Array, "N d d"]  # U_k = H[k, k+1] (U_{N-1} unused)
    C: Float[Array, "N d p"]  # H[k, z]
    P: Float[Array, "p p"]  # H[z, z]
    gs: Float[Array, "N d"]
    gz: Float[Array, " p"]


def normal_equations(b: Blocks) -> Normal:
    w2 = b.w**2
    w2_prev = jnp.concatenate([jnp.zeros(1), w2[:-1]])
    e_prev = jnp.concatenate([jnp.zeros_like(b.e[:1]), b.e[:-1]])
    G_prev = jnp.concatenate([jnp.zeros_like(b.G[:1]), b.G[:-1]])
    eye = jnp.eye(b.A.shape[-1])
    PhiT = jnp.swapaxes(b.Phi, 1, 2)
    D = (jnp.einsum("nri,nrj->nij", b.A, b.A) + w2[:, None, None] * PhiT @ b.Phi
         + w2_prev[:, None, None] * eye)
    U = -w2[:, None, None] * PhiT
    C = jnp.einsum("nri,nrj->nij", b.A, b.B) + w2[:, None, None] * PhiT @ b.G - w2_prev[:, None, None] * G_prev
    P = jnp.einsum("nri,nrj->ij", b.B, b.B) + jnp.einsum("n,nki,nkj->ij", w2, b.G, b.G)
    gs = jnp.einsum("nri,nr->ni", b.A, b.r) + w2[:, None] * jnp.einsum("nji,nj->ni", b.Phi, b.e) - w2_prev[:, None] * e_prev
    gz = jnp.einsum("nri,nr->i", b.B, b.r) + jnp.einsum("n,nki,nk->i", w2, b.G, b.e)
    return Normal(D, U, C, P, gs, gz)


def _tridiagonal_solve(D, U, Rhs):
    """Solve the symmetric block-tridiagonal system (diagonal `D`, upper `U`) for each column of `Rhs` `(N, d, q)`."""

    def forward(carry, xs):
        D_prev, U_prev, R_prev = carry
        D_k, U_k, R_k = xs
        L = jnp.linalg.solve(D_prev, U_prev).T  # U_{k-1}^T D'_{k-1}^{-1} (D' symmetric)
        D_new = D_k - L @ U_prev
        R_new = R_k - L @ R_prev
        return (D_new, U_k, R_new), (D_new, R_new)

    d = D.shape[-1]
    zero = (jnp.eye(d), jnp.zeros((d, d)), jnp.zeros_like(Rhs[0]))
    _, (Dp, Rp) = jax.lax.scan(forward, zero, (D, U, Rhs))

    def backward(x_next, xs):
        D_k, U_k, R_k = xs
        x = jnp.linalg.solve(D_k, R_k - U_k @ x_next)
        return x, x

    U_used = jnp.concatenate([U[:-1], jnp.zeros_like(U[:1])])  # no block after the last
    _, X = jax.lax.scan(backward, jnp.zeros_like(Rhs[0]), (Dp, U_used, Rp), reverse=True)
    return X


def schur(H: Normal, damping=0.0):
    """`(S, Xz, Xg)`: the parameters' Schur complement and `H_ss^{-1} [H_sz, g_s]` (damped
    by `damping * diag`, Marquardt's scaling)."""
    D = H.D + damping * jax.vmap(lambda M: jnp.diag(jnp.diag(M)))(H.D)
    P = H.P + damping * jnp.diag(jnp.diag(H.P))
    X = _tridiagonal_solve(D, H.U, jnp.concatenate([H.C, H.gs[:, :, None]], axis=2))
    Xz, Xg = X[..., :-1], X[..., -1]
    S = P - jnp.einsum("ndi,ndj->ij", H.C, Xz)
    return S, Xz, Xg


def step(H: Normal, damping=0.0) -> tuple[Float[Array, "N d"], Float[Array, " p"]]:
    """The (damped) Gauss-Newton step `(ds, dz)` solving `(J^T J + damping diag) delta = -J^T r`."""
    S, Xz, Xg = schur(H, damping)
    dz = -jnp.linalg.solve(S, H.gz - jnp.einsum("ndi,nd->i", H.C, Xg))
    ds = -Xg - jnp.einsum("ndp,p->nd", Xz, dz)
    return ds, dz


def dense_jacobian(b: Blocks) -> Float[Array, "M q"]:
    """The full Jacobian in the unknowns `(s_0, ..., s_{N-1}, z)` (tests and small problems)."""
    N, _, d = b.A.shape
    p = b.B.shape[-1]
    eye = jnp.eye(N * d + p)
    cols = jax.vmap(lambda v: b.apply(v[: N * d].reshape(N, d), v[N * d:]), out_axes=1)(eye)
    return cols


def n_unknowns(b: Blocks) -> int:
    return b.A.shape[0] * b.A.shape[2] + b.B.shape[2]


# A whisker of damping (relative to each diagonal entry) where no damping is meant: a
# segment state the data do not see at all (the lateral position Y of a log without a Y
# column: nothing else depends on it) makes the states' block singular, and its elimination
# at zero damping numerical noise (on a balancing log's fit: the parameters' information 3 %
# asymmetric, its eigenvalues 12-51 % off); at this damping it equals the Schur complement
# through the dense pseudo-inverse to 1e-3.
WHISKER = 1e-12


def _distance(H: Normal, cost, n_free_dof):
    """Gauss-Newton step length in standard errors over all unknowns: sqrt(g^T H^-1 g) / s."""
    ds, dz = step(H, WHISKER)
    quad = -(jnp.sum(H.gs * ds) + H.gz @ dz)
    variance = 2 * cost / jnp.maximum(n_free_dof, 1)
    return jnp.sqrt(jnp.maximum(quad, 0.0) / jnp.maximum(variance, 1e-300))


class BlockElimination(AbstractDescent):
    """The step of `sysid.solvers.loop` on the unknowns `(s, z)` by block elimination of the
    segment states (`step`); `fn(s, z, args) -> (Blocks, aux)`."""

    fn: Callable[[Array, Array, Any], tuple[Blocks, PyTree]]

    def linearise(self, x, args):
        s, z = x
        return self.fn(s, z, args)

    def cost(self, b: Blocks):
        return b.cost()

    def normal(self, b: Blocks) -> Normal:
        return normal_equations(b)

    def step(self, H: Normal, damping):
        return step(H, damping)

    def predicted(self, b: Blocks, H: Normal, dx):
        ds, dz = dx
        Jd = b.apply(ds, dz)
        return -(jnp.sum(H.gs * ds) + H.gz @ dz + 0.5 * Jd @ Jd)

    def distance(self, b: Blocks, H: Normal, cost, n_samples):
        return _distance(H, cost, n_samples - n_unknowns(b))


class BlockSolution(eqx.Module):
    s: Float[Array, "N d"]
    z: Float[Array, " p"]
    blocks: Blocks
    aux: PyTree
    cost: Float[Array, ""]
    distance: Float[Array, ""]
    damping: Float[Array, ""]  # the loop's at the end: where a continuation round starts
    steps: Int[Array, ""]
    status: Int[Array, ""]


@eqx.filter_jit
def _advance(linearise, state: loop.LoopState, first, args, n_samples, max_steps, tol) -> loop.LoopState:
    return loop.run(BlockElimination(linearise), state, first, args, n_samples, max_steps, tol)


def block_levenberg_marquardt(
    linearise: Callable[[Array, Array, Any], tuple[Blocks, PyTree]], s0, z0, args: Any = None, *,
    n_samples: int, max_steps: int = 100, tol: float = 0.1, progress: bool | Progress = False,
    desc: str = "fit (multiple shooting)", start: tuple[Blocks, PyTree] | None = None,
    damping: float | Array = loop.INITIAL_DAMPING,
) -> BlockSolution:
    """Levenberg-Marquardt from `(s0, z0)` on `linearise(s, z, args) -> (Blocks, aux)`.

    `n_samples`: measured residuals (the dof of the stop's variance are
    `n_samples - N d - p`). Compiled once per structure: `args`' arrays (the penalty
    among them), the limits and the tolerance are runtime values. `start`: the blocks
    and outputs of `linearise` at `(s0, z0)` with `args` when known (a continuation
    round re-weights the last round's), which saves evaluating them again. `damping`: the
    first step's (a continuation round takes the last round's final one; a runtime value).
    """
    s0, z0 = jnp.asarray(s0, float), jnp.asarray(z0, float)
    descent = BlockElimination(linearise)
    n, tol_ = jnp.asarray(n_samples), jnp.asarray(tol, dtype=float)
    if start is None:
        # Traced as the loop's `filter_jit` traces it (Python floats in `args` static, not
        # traced as `jax.eval_shape` would trace them): the loop's own trace of `linearise`
        # then reuses the jitted solves traced here. On the balancing benchmark the loop's
        # trace takes 1.4 s after this one's 8.6 s.
        shapes = eqx.filter_eval_shape(linearise, s0, z0, args)
        b0, aux0 = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)
        start = (b0, aux0, jnp.asarray(False))
    else:
        start = (*start, jnp.asarray(True))
    state, first = loop.initial(descent, (s0, z0), args, n, tol_, start, damping=jnp.asarray(damping, float))
    progress = as_progress(progress)
    progress.start(max_steps, desc)
    try:
        st = loop.drive(lambda state, f, limit: _advance(linearise, state, f, args, n, limit, tol_), state, first,
                        max_steps, progress)
    finally:
        progress.close()
    s, z = st.x
    return BlockSolution(s, z, st.lin, st.aux, st.cost, st.distance, st.damping, st.steps, st.status)


def parameter_information(b: Blocks) -> Float[np.ndarray, "p p"]:
    """The Schur complement `H_zz - H_zs H_ss^-1 H_sz` at no damping (`WHISKER`): the parameters'
    information with every segment state a nuisance value (its inverse is their covariance
    up to the residual variance; the diagonal of the full inverse's `zz` block, not of `H_zz^-1`)."""
    S, _, _ = schur(normal_equations(b), WHISKER)
    return np.asarray(S)
