"""Robust losses: a fit that a few wild samples (a laser losing its target) cannot drag.

`--loss huber` (or `huber:K`) and `--loss cauchy` (`cauchy:K`) replace the squared
residual `u^2 / 2` (`u` the residual in noise sigmas) by

    huber:  u^2 / 2 for |u| <= K, K |u| - K^2 / 2 beyond   (K default 1.345)
    cauchy: K^2 / 2 log(1 + (u / K)^2)                      (K default 2.385)

solved as iteratively reweighted least squares: each sample's residual is multiplied
by the square root of its weight `w = psi(u) / u` (Huber: `min(1, K / |u|)`, Cauchy:
`1 / (1 + (u / K)^2)`), the Levenberg-Marquardt solves the weighted problem, the
weights are recomputed from its residuals, and so on until they settle
(`sysid.problem.noise.fit_noise` does the rounds, with the noise model's). The
defaults are the usual ones: 95 % of least squares' efficiency on Gaussian noise.
With a robust loss, a noise sigma that is estimated is the RMS of the residuals
within 3 robust sigmas (corrected for the cut), which spikes do not inflate.

The covariance of an M-estimate is the sandwich `A^-1 B A^-1` with `A = J^T diag(psi'(u)) J`
and `B = J^T diag(psi(u)^2) J` (Huber, *Robust Statistics*, 1981, sec. 7.6), `J` the
Jacobian of `u`: for least squares (`psi(u) = u`) it is `(J^T J)^-1` when the
residuals have unit variance. A sample whose weight is below `OUTLIER_WEIGHT` is
reported as an outlier (its time and column), and the fit plot marks it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from jaxtyping import Float

DEFAULT_K = {"huber": 1.345, "cauchy": 2.385}
LOSSES = ("squared",) + tuple(DEFAULT_K)
#: A sample with less than this weight is an outlier (Huber: |u| > 4 K, 5.4 sigmas at the default).
OUTLIER_WEIGHT = 0.25
MAD_TO_SIGMA = 1.482602218505602
SCALE_CUT = 3.0
# E[u^2 | |u| <= 3] of a standard normal: the variance the cut leaves.
TRUNCATED_VARIANCE = 1.0 - 2 * SCALE_CUT * np.exp(-SCALE_CUT**2 / 2) / np.sqrt(2 * np.pi) / 0.9973002039367398


class LossError(ValueError):
    """A `--loss` specification cannot be read."""


@dataclass(frozen=True)
class Loss:
    """A loss on residuals in noise sigmas: `kind` one of `LOSSES`, `k` its tuning constant."""

    kind: str = "squared"
    k: float = float("inf")

    @classmethod
    def parse(cls, spec: str | None) -> "Loss":
        """`"huber"`, `"huber:2"`, `"cauchy"`, `"cauchy:3"`, `"squared"` (or None: least squares)."""
        if spec is None or spec.strip() in ("squared", "l2", "ls"):
            return cls()
        kind, _, k_text = spec.strip().partition(":")
        if kind not in DEFAULT_K:
            raise LossError(f"--loss {spec!r}: unknown loss; expected one of {', '.join(LOSSES)} (huber:K, cauchy:K "
                            "with K in noise sigmas)")
        if not k_text:
            return cls(kind, DEFAULT_K[kind])
        try:
            k = float(k_text)
        except ValueError:
            raise LossError(f"--loss {spec!r}: K must be a number of noise sigmas, e.g. {kind}:2") from None
        if not (np.isfinite(k) and k > 0):
            raise LossError(f"--loss {spec!r}: K must be a finite number of noise sigmas > 0")
        return cls(kind, k)

    @property
    def robust(self) -> bool:
        return self.kind != "squared"

    @property
    def name(self) -> str:
        return "squared" if not self.robust else f"{self.kind}:{self.k:g}"

    def psi(self, u: Float[np.ndarray, "..."]) -> Float[np.ndarray, "..."]:
        """The derivative of the loss: the influence of a residual `u`."""
        if self.kind == "huber":
            return np.clip(u, -self.k, self.k)
        if self.kind == "cauchy":
            return u / (1 + (u / self.k) ** 2)
        return u

    def dpsi(self, u: Float[np.ndarray, "..."]) -> Float[np.ndarray, "..."]:
        """`psi'(u)`, for the sandwich covariance."""
        if self.kind == "huber":
            return (np.abs(u) <= self.k).astype(float)
        if self.kind == "cauchy":
            a = (u / self.k) ** 2
            return (1 - a) / (1 + a) ** 2
        return np.ones_like(u)

    def weights(self, u: Float[np.ndarray, "..."]) -> Float[np.ndarray, "..."]:
        """IRLS weights `psi(u) / u` (1 at u = 0)."""
        if self.kind == "huber":
            return np.minimum(1.0, self.k / np.maximum(np.abs(u), 1e-300))
        if self.kind == "cauchy":
            return 1.0 / (1 + (u / self.k) ** 2)
        return np.ones_like(u)


def robust_sigma(r: Float[np.ndarray, " K"]) -> float:
    """Noise sigma from residuals that may hold spikes: the RMS of those within
    `SCALE_CUT` robust sigmas (1.4826 median |r|), corrected for the cut.

    On Gaussian residuals it is the maximum-likelihood sigma of least squares to a
    fraction of a percent (the median alone would differ by several percent, and move
    the columns' relative weights), while a spike does not enter it.
    """
    r = np.asarray(r, float)
    if not r.size:
        return 0.0
    s0 = MAD_TO_SIGMA * np.median(np.abs(r))
    kept = r[np.abs(r) <= SCALE_CUT * s0]
    return float(np.sqrt(np.mean(kept**2) / TRUNCATED_VARIANCE)) if kept.size else float(s0)


def sandwich(u: Float[np.ndarray, " M"], J: Float[np.ndarray, "M p"], loss: Loss) -> Float[np.ndarray, "p p"]:
    """Covariance of the estimate in the fit's coordinates: `A^+ B A^+` from the unweighted
    residuals `u` (noise sigmas, masked samples zero) and their Jacobian `J`."""
    dpsi = loss.dpsi(u)
    A = J.T @ (dpsi[:, None] * J)
    # Cauchy's psi' is negative beyond K: if that leaves A indefinite, use the IRLS
    # weights' Hessian (also positive definite, and the same for well-fitted samples).
    if np.min(np.linalg.eigvalsh(A)) <= 0:
        A = J.T @ (loss.weights(u)[:, None] * J)
    B = J.T @ (loss.psi(u)[:, None] ** 2 * J)
    Ainv = np.linalg.pinv(A)
    return Ainv @ B @ Ainv


@dataclass(frozen=True)
class Outliers:
    """Per log and column: how many samples the loss down-weighted (weight < 1) and the
    times of the outliers (weight < `OUTLIER_WEIGHT`)."""

    loss: Loss
    names: list[tuple[str, ...]]
    down_weighted: list[Float[np.ndarray, " m"]]
    times: list[list[Float[np.ndarray, " n"]]]
    rows: list[list[np.ndarray]]

    @classmethod
    def find(cls, loss: Loss, names: Sequence[tuple[str, ...]], t: Sequence[np.ndarray],
             weights: Sequence[Float[np.ndarray, "K m"]], masks: Sequence[np.ndarray]) -> "Outliers":
        down, times, rows = [], [], []
        for ts, w, mask in zip(t, weights, masks):
            w = np.where(mask, w, 1.0)
            down.append(np.sum(w < 1.0 - 1e-12, axis=0))
            rows.append([np.flatnonzero(w[:, j] < OUTLIER_WEIGHT) for j in range(w.shape[1])])
            times.append([np.asarray(ts)[i] for i in rows[-1]])
        return cls(loss, list(names), down, times, rows)

    def to_json(self) -> dict:
        return {
            "loss": self.loss.name, "outlier_weight": OUTLIER_WEIGHT,
            "logs": [
                {n: {"down_weighted": int(d[j]), "outliers": int(len(ts[j])), "outlier_times": ts[j].tolist()}
                 for j, n in enumerate(names)}
                for names, d, ts in zip(self.names, self.down_weighted, self.times)
            ],
        }

    @property
    def summary(self) -> str:
        parts = [f"{n} {len(ts[j])}" for names, ts in zip(self.names, self.times) for j, n in enumerate(names)
                 if len(ts[j])]
        return (f"robust loss {self.loss.name}: outliers (weight < {OUTLIER_WEIGHT:g}) per column: "
                + (", ".join(parts) if parts else "none"))
