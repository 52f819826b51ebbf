"""Identifiability at an estimate: which parameters the data determine, and how well.

Uncertainties follow the Gauss-Newton approximation: with the Jacobian `J` of the
weighted residuals (divided by each output's noise sigma) in the physical
parameters, the covariance is `(J^T J)^-1` when those sigmas are the noise model's
(given, or maximum-likelihood estimates: the command line's fit), and `s^2 (J^T J)^-1`
with the residual variance `s^2 = sum r^2 / (m - rank)` when they are only a first
guess (`scale_by_residuals`, the library default); 95 % intervals are
`estimate +- 1.96 stderr` (normal quantile: logs have thousands of samples).

Identifiability is judged on `J` in relative coordinates (`d theta / theta`) with
unit-norm columns, so units and sizes do not matter: a singular value below
`RANK_TOL` (relative to the largest) means a direction the data cannot see at all,
below `ILL_TOL` one they barely see. The parameters with weight on such directions
are named, get no standard error or interval (null in JSON, NaN here), and the
combinations of them that the data do determine are given as products of powers
(for example `K_t/R_a`) with their own estimate and interval.

Everything here is numpy on the host: it runs once per fit, on a `(M, p)` matrix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, Sequence

import numpy as np
from jaxtyping import Float

Z95 = 1.959963984540054  # two-sided 95 % quantile of the standard normal
RANK_TOL = 1e-7  # relative singular value: direction invisible to the data
ILL_TOL = 1e-4  # relative singular value: direction barely determined (cond(J^T J) > 1e8)
INVOLVED_TOL = 0.05  # weight of a parameter on a poorly determined direction that counts


@dataclass(frozen=True)
class Combination:
    """A combination of unidentifiable parameters that the data do determine.

    `kind` "product": `prod theta_i^c_i` (all involved values log-parametrised, as
    `K_t/R_a`); "sum": `sum c_i theta_i` otherwise (as `gamma[0] + gamma[1]`). Both
    are local statements, from the linearisation at the estimate.
    """

    exponents: dict[str, float]
    estimate: float
    stderr: float
    kind: str = "product"

    @property
    def expression(self) -> str:
        if self.kind == "sum":
            terms = []
            for k, (name, c) in enumerate(self.exponents.items()):
                sign = "-" if c < 0 else ("+" if k else "")
                coef = "" if math.isclose(abs(c), 1.0, rel_tol=1e-6) else f"{abs(c):.4g}*"
                terms.append(f"{sign} {coef}{name}".strip() if k else f"{sign}{coef}{name}")
            return " ".join(terms)

        def term(name, c):
            a = abs(c)
            return name if a == 1 else f"{name}^{_nice(a)}"

        num = [term(n, c) for n, c in self.exponents.items() if c > 0]
        den = [term(n, c) for n, c in self.exponents.items() if c < 0]
        top = "*".join(num) if num else "1"
        if not den:
            return top
        return f"{top}/{den[0]}" if len(den) == 1 else f"{top}/({'*'.join(den)})"

    @property
    def ci95(self) -> tuple[float, float]:
        return (self.estimate - Z95 * self.stderr, self.estimate + Z95 * self.stderr)

    def to_json(self) -> dict[str, Any]:
        return {"expression": self.expression, "kind": self.kind, "exponents": self.exponents,
                "estimate": self.estimate, "stderr": self.stderr, "ci95": list(self.ci95)}


def _nice(x: float) -> str:
    f = Fraction(x).limit_denominator(12)
    return str(f.numerator) if f.denominator == 1 else f"({f.numerator}/{f.denominator})"


@dataclass(frozen=True)
class Identifiability:
    """`status`: "ok", "ill_conditioned" or "rank_deficient"; `condition`: of the
    column-normalised `J^T J`; `rank` of `J`; `unidentifiable`: the labels involved;
    `combinations`: what the data determine among them; `note`: in words."""

    status: str
    condition: float
    rank: int
    unidentifiable: list[str] = field(default_factory=list)
    combinations: list[Combination] = field(default_factory=list)
    note: str = ""

    def to_json(self, n_free: int) -> dict[str, Any]:
        """The `identifiability` entry of a result file (NaN and inf still to be made null)."""
        return {
            "status": self.status,
            "condition_number": self.condition,
            "rank": self.rank,
            "n_free": n_free,
            "unidentifiable": self.unidentifiable,
            "combinations": [c.to_json() for c in self.combinations],
            "note": self.note,
        }


def _rref(C: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Reduced row echelon form: combinations with one leading parameter each."""
    C = C.copy()
    rows, cols = C.shape
    r = 0
    for c in range(cols):
        if r == rows:
            break
        piv = r + int(np.argmax(np.abs(C[r:, c])))
        if abs(C[piv, c]) < tol:
            continue
        C[[r, piv]] = C[[piv, r]]
        C[r] /= C[r, c]
        for k in range(rows):
            if k != r:
                C[k] -= C[k, c] * C[r]
        r += 1
    return C[:r]


def analyse(
    J_z: Float[np.ndarray, "M p"], r: Float[np.ndarray, " M"], n_samples: int, values: Float[np.ndarray, " p"],
    dvalues_dz: Float[np.ndarray, " p"], labels: Sequence[str], log_space: Sequence[bool] | None = None,
    scale_by_residuals: bool = True,
) -> tuple[Float[np.ndarray, " p"], Float[np.ndarray, "p p"], Identifiability, float]:
    """Standard errors, correlation, identifiability and residual variance at an estimate.

    `scale_by_residuals=False`: the residuals are weighted by the noise model's sigmas,
    whose covariance is `(J^T J)^-1` as it stands; the residual variance is still
    returned (about 1 when the model and the sigmas are right).

    `log_space[i]`: parameter i is fitted in log space (combinations of such
    parameters are given as products of powers); default: every positive value.
    """
    p = len(labels)
    # Relative coordinates: d theta / theta (d theta itself for a value of zero).
    rel = np.where(values != 0, values, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        J_rel = J_z / dvalues_dz[None, :] * rel[None, :]
    J_rel = np.where(np.isfinite(J_rel), J_rel, 0.0)
    norms = np.linalg.norm(J_rel, axis=0)
    dead = norms == 0
    Jn = J_rel / np.where(dead, 1.0, norms)[None, :]
    Jn[:, dead] = 0.0
    _, S, Vt = np.linalg.svd(Jn, full_matrices=False)
    s_rel = S / S[0] if S[0] > 0 else np.zeros_like(S)
    condition = float(1.0 / s_rel[-1] ** 2) if s_rel[-1] > 0 else float("inf")
    weak = s_rel < ILL_TOL
    rank = int(np.sum(s_rel >= RANK_TOL))
    dof = max(n_samples - rank, 1)
    variance = float(np.sum(r**2) / dof)
    # Covariance in normalised coordinates from the well-determined directions only.
    keep = ~weak
    cov_n = (Vt[keep].T / S[keep] ** 2) @ Vt[keep] * (variance if scale_by_residuals else 1.0)
    cov_rel = cov_n / np.outer(np.where(dead, 1.0, norms), np.where(dead, 1.0, norms))
    involved = np.zeros(p, bool)
    if weak.any():
        # Weight of each parameter on the poorly determined directions, back in relative units.
        N = (Vt[weak] / np.where(dead, 1.0, norms)[None, :]).T  # (p, k) directions of d theta/theta
        N /= np.linalg.norm(N, axis=0, keepdims=True)
        involved = np.max(np.abs(N), axis=1) > INVOLVED_TOL
    involved |= dead
    stderr = np.sqrt(np.maximum(np.diag(cov_rel), 0.0)) * np.abs(rel)
    stderr[involved] = np.nan
    cov_theta = cov_rel * np.outer(rel, rel)  # signed: a negative value flips its correlations
    sd = np.sqrt(np.maximum(np.diag(cov_theta), 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        corr = cov_theta / np.outer(sd, sd)
    corr[involved, :] = np.nan
    corr[:, involved] = np.nan
    np.fill_diagonal(corr, np.where(involved, np.nan, 1.0))
    if not weak.any() and not dead.any():
        return stderr, corr, Identifiability("ok", condition, rank), variance
    names = [labels[i] for i in np.flatnonzero(involved)]
    status = "rank_deficient" if rank < p else "ill_conditioned"
    combos: list[Combination] = []
    idx = np.flatnonzero(involved & ~dead)
    if weak.any() and idx.size:
        Nsub = N[idx]
        # Combinations c with c . n = 0 for every poorly determined direction n.
        _, s2, vt2 = np.linalg.svd(Nsub.T, full_matrices=True)
        n_null = idx.size - int(np.sum(s2 > 1e-6))
        C = vt2[idx.size - n_null:] if n_null > 0 else np.zeros((0, idx.size))
        C = _rref(C)
        logs = np.asarray(values > 0 if log_space is None else log_space, bool)
        monomial = bool(np.all(logs[idx]) and np.all(values[idx] > 0))
        if not monomial:
            # Linear combinations sum c_i theta_i: coefficients in absolute units.
            C = C / rel[idx][None, :]
            C = _rref(C)
        C = np.round(C * 12) / 12 if monomial else C  # nice exponents; exact up to rounding
        for c in C:
            if not np.any(c):
                continue
            full = np.zeros(p)
            full[idx] = c
            named = {labels[i]: float(ci) for i, ci in zip(idx, c) if ci != 0}
            if monomial:
                g = float(np.prod(values[idx] ** c))
                se = abs(g) * math.sqrt(max(float(full @ cov_rel @ full), 0.0))
                combos.append(Combination(named, g, se, "product"))
            else:
                cov_theta_full = cov_rel * np.outer(rel, rel)
                g = float(full @ values)
                se = math.sqrt(max(float(full @ cov_theta_full @ full), 0.0))
                combos.append(Combination(named, g, se, "sum"))
    words = "cannot be identified separately" if status == "rank_deficient" else "are poorly determined"
    note = (
        f"J^T J is {'rank-deficient' if status == 'rank_deficient' else 'badly conditioned'} "
        f"(rank {rank} of {p}, condition number {condition:.3g}): {', '.join(names)} {words} from these logs"
    )
    if dead.any():
        note += f"; {', '.join(labels[i] for i in np.flatnonzero(dead))} do not affect the measured outputs"
    if combos:
        note += "; the data determine only " + ", ".join(c.expression for c in combos)
    note += ". No standard errors or intervals are given for these parameters; fix some of them or add outputs/logs that separate them."
    return stderr, corr, Identifiability(status, condition, rank, names, combos, note), variance
