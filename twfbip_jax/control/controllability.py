"""Which inputs reach which modes of the linearised robot: ranks and modal controllability.

`controllability_rank` is the rank of `[B, AB, ..., A^(s-1) B]` (by SVD with a relative
tolerance, on a balanced scale: the columns of `A^k B` are normalised, since beam
coordinates are ~1e-5 of the rigid ones). `modal_controllability` uses the left
eigenvectors `w_i` of `A` (rows of `V^-1`, the right eigenvectors normalised to unit
length): `|w_i^T b|` is how strongly input `b` excites mode `i`; zero means the mode
cannot be moved from that input (the PBH test).
"""

from __future__ import annotations

import numpy as np

from twfbip_jax.structure.coordinates import state_names
from twfbip_jax.inputs.policies import INPUTS

INPUT_GROUPS = {"wheels": ("Va1", "Va2"), "patches": ("V1", "V2"), "all": INPUTS}


def controllability_rank(A, B, *, rel_tol: float = 1e-9) -> int:
    """Rank of the controllability matrix of `(A, B)`."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    blocks, Ak_B = [], B
    for _ in range(A.shape[0]):
        norms = np.linalg.norm(Ak_B, axis=0)
        blocks.append(Ak_B / np.where(norms > 0, norms, 1.0))
        Ak_B = A @ Ak_B
    s = np.linalg.svd(np.concatenate(blocks, axis=1), compute_uv=False)
    return int(np.sum(s > rel_tol * s[0]))


def modal_controllability(A, B, n: int, inputs=INPUTS) -> list[dict]:
    """One row per eigenvalue (one per complex pair): `eigenvalue`, `freq_hz`, `damping`,
    `largest_state` (the largest entry of the right eigenvector, in SI units: the beam
    coordinates are micrometres, so read the beam modes by their frequency), and `gain`:
    `{input: |w_i^T b|}` with the eigenvector scaled to unit length."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    lam, V = np.linalg.eig(A)
    V = V / np.linalg.norm(V, axis=0)
    W = np.linalg.inv(V)  # rows: left eigenvectors with w_i^T v_i = 1
    names = state_names(n)
    rows = []
    for i in np.argsort(np.abs(lam)):
        if lam[i].imag < 0:
            continue  # the conjugate's twin
        wn = abs(lam[i])
        rows.append({
            "eigenvalue": complex(lam[i]),
            "freq_hz": float(lam[i].imag / (2 * np.pi)),
            "damping": float(-lam[i].real / wn) if wn > 0 else 0.0,
            "largest_state": names[int(np.argmax(np.abs(V[:, i])))],
            "gain": {u: float(abs(W[i] @ B[:, k])) for k, u in enumerate(inputs)},
        })
    return rows


def controllability_report(A, B, n: int, keep=None) -> dict:
    """Ranks per input group (over the states `keep`, default all) and the modal table."""
    keep = list(range(A.shape[0])) if keep is None else list(keep)
    A_k = np.asarray(A)[np.ix_(keep, keep)]
    ranks = {g: controllability_rank(A_k, np.asarray(B)[keep][:, [INPUTS.index(u) for u in us]])
             for g, us in INPUT_GROUPS.items()}
    return {"n_states": len(keep), "rank": ranks, "modes": modal_controllability(A, B, n)}
