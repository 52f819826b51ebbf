"""Profile likelihood intervals: fix one value, re-optimise the others, watch the cost rise.

For a free element `theta_i` the profile is `q(theta_i) = 2 (min_{others} cost - cost_hat) / s^2`,
the likelihood-ratio statistic: the weighted residuals are in units of the noise (`s^2 = 1` when the
sigmas are the noise model's, the residual variance otherwise), so `cost` is the negative
log-likelihood up to a constant. The 95 % profile interval is where `q` stays below the chi-square
quantile with one degree of freedom (3.84, `threshold`). For a model linear in its parameters `q` is
exactly `((theta_i - estimate) / stderr)^2` and the interval is the Wald one; where they differ, the
linearisation is off. A side on which `q` never reaches the threshold before a bound (the grid's
limit `Z_LIMIT` in the optimiser's coordinates, or a simulation that fails) is open: the parameter is
practically non-identifiable there (Raue et al., Bioinformatics 2009), and `null` in the JSON. The
sigmas are held at the fit's values (the noise model's maximum-likelihood estimate, whose own
uncertainty is negligible with thousands of samples).

The grid is walked outward on both sides of every profiled value at once: each step is one batch of
Levenberg-Marquardt solves (`sysid.solvers.lm.solve`, one row per side of each value), every row
warm-started from its neighbour on the grid, extrapolated along the path (the first step along the
Wald covariance's conditional direction, the later ones by the secant through the last two points).
The value held fixed travels inside the solver's state (`Pinned`): the batch needs no per-row
arguments, and one compiled solve serves every value, side and grid point. The grid's spacing is the
Wald interval's: `points` steps reach 1.25 times its half-width, after which the steps grow by
`GROWTH` each, so a flat side reaches the bound in a few more steps.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from sysid.results.identifiability import RANK_TOL, Z95
from sysid.solvers.lm import Status, solve

CHI2_95 = 3.841458820694124  # chi-square quantile, one degree of freedom, 95 % (= Z95^2)
Z_LIMIT = 12.0  # largest excursion of a profiled value in the optimiser's coordinates: a bound
SPAN = 1.25  # the first `points` grid steps reach this many Wald half-widths
GROWTH = 1.6  # step growth past the Wald span
EXTRA_STEPS = 16  # grid steps past the Wald span before giving up (the excursion is past Z_LIMIT by then)
UNKNOWN_STEP = 0.25  # first step in z where the Wald standard error is undefined


class ProfileError(ValueError):
    """A profiled name is not a free element of the fit, or the profile cannot start."""


class Pinned(eqx.Module):
    """`linearise` for `lm.solve` on the state `w = [z, pinned, pin]` (three blocks of `p`).

    Where `pinned` is 1 the value is held at `pin`: its Jacobian column is zero, so the
    solver never moves it, and the last two blocks have zero columns too. Each row of a
    batch thus carries which value it holds and where, without per-row arguments.
    """

    linearise: Callable[[Float[Array, " p"], Any], tuple]

    def __call__(self, w: Float[Array, " 3p"], args: Any):
        p = w.shape[0] // 3
        free = w[p:2 * p] < 0.5
        z = jnp.where(free, w[:p], w[2 * p:])
        r, J, _ = self.linearise(z, args)
        J = jnp.where(free[None, :], J, 0.0)
        return r, jnp.concatenate([J, jnp.zeros((J.shape[0], 2 * p), J.dtype)], axis=1), None


def pinned_state(z: Float[np.ndarray, " p"], index: int | None, value: float = 0.0) -> np.ndarray:
    """The solver state of `Pinned`: `z` with element `index` held at `value` (none held: `index` None)."""
    p = len(z)
    mask, pin = np.zeros(p), np.zeros(p)
    z = np.array(z, dtype=float)
    if index is not None:
        mask[index], pin[index], z[index] = 1.0, value, value
    return np.concatenate([z, mask, pin])


def covariance_z(J: Float[np.ndarray, "M p"], sigma2: float) -> np.ndarray:
    """Gauss-Newton covariance `s^2 (J^T J)^-1` in the optimiser's coordinates; NaN rows and columns for
    the values on a direction the data do not see (relative singular value below `RANK_TOL`)."""
    J = np.asarray(J, dtype=float)
    col = np.linalg.norm(J, axis=0)
    col = np.where(col > 0, col, 1.0)
    _, s, Vt = np.linalg.svd(J / col, full_matrices=False)
    keep = s > RANK_TOL * s[0]
    V = Vt[keep].T
    cov = (V / s[keep] ** 2) @ V.T / np.outer(col, col) * sigma2
    null = Vt[~keep]
    unseen = np.any(np.abs(null) > 1e-6, axis=0) if null.size else np.zeros(J.shape[1], bool)
    cov[unseen, :] = np.nan
    cov[:, unseen] = np.nan
    return cov


@dataclass(frozen=True)
class ParameterProfile:
    """The profile of one value: grid `values` (sorted, the estimate among them) with `q` there,
    `interval` (None for an open side), the Wald interval, and the sides left `open`."""

    label: str
    estimate: float
    wald: tuple[float, float]
    interval: tuple[float | None, float | None]
    values: np.ndarray
    q: np.ndarray
    converged: np.ndarray
    open: tuple[str, ...] = ()

    @property
    def identifiable(self) -> bool:
        return not self.open

    @property
    def verdict(self) -> str:
        if not self.open:
            return "identifiable"
        if len(self.open) == 2 and np.nanmax(self.q, initial=0.0) < CHI2_95:
            return "non-identifiable: the profile is flat on both sides"
        return f"practically non-identifiable: the profile stays below the threshold on the {' and '.join(self.open)} side"

    def to_json(self) -> dict[str, Any]:
        return {"estimate": self.estimate, "interval": list(self.interval), "wald": list(self.wald),
                "open": list(self.open), "verdict": self.verdict, "values": self.values.tolist(),
                "q": self.q.tolist(), "converged": self.converged.tolist()}


@dataclass(frozen=True)
class Profile:
    """Profiles of several values at one estimate; `cost` at the re-optimised estimate, `level` and the
    chi-square `threshold`; `min_q`: the lowest `q` met (below about -0.1 the fit was not at the
    optimum); `seconds` the wall time of the whole walk, `solves` the batches it took."""

    profiles: list[ParameterProfile]
    cost: float
    level: float = 0.95
    threshold: float = CHI2_95
    sigma2: float = 1.0
    min_q: float = 0.0
    seconds: float = math.nan
    solves: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, label: str) -> ParameterProfile:
        for p in self.profiles:
            if p.label == label:
                return p
        raise KeyError(label)

    @property
    def non_identifiable(self) -> list[str]:
        return [p.label for p in self.profiles if not p.identifiable]

    def to_json(self) -> dict[str, Any]:
        def side(v):
            return None if v is None or not np.isfinite(v) else float(v)

        return {
            "level": self.level, "threshold": self.threshold, "cost": self.cost, "sigma2": self.sigma2,
            "intervals": {p.label: [side(p.interval[0]), side(p.interval[1])] for p in self.profiles},
            "wald": {p.label: [side(p.wald[0]), side(p.wald[1])] for p in self.profiles},
            "estimates": {p.label: p.estimate for p in self.profiles},
            "non_identifiable": self.non_identifiable,
            "profiles": {p.label: p.to_json() for p in self.profiles},
            "min_q": self.min_q, "seconds": self.seconds,
            "seconds_per_parameter": self.seconds / max(len(self.profiles), 1), "solves": self.solves,
            **self.extra,
        }

    def summary(self) -> str:
        def num(v):
            return "open" if v is None or not np.isfinite(v) else f"{v:.6g}"

        lines = [f"{'parameter':<14} {'estimate':>12} {'profile ' + format(self.level, '.0%') + ' interval':>30} "
                 f"{'Wald interval':>30}  verdict"]
        for p in self.profiles:
            prof = f"[{num(p.interval[0])}, {num(p.interval[1])}]"
            wald = f"[{num(p.wald[0])}, {num(p.wald[1])}]"
            lines.append(f"{p.label:<14} {p.estimate:12.6g} {prof:>30} {wald:>30}  {p.verdict}")
        if self.min_q < -0.1:
            lines.append(f"note: the profile found a cost lower than the estimate's (q = {self.min_q:.3g}): "
                         "the fit was not at the optimum; refit from the profile's best point")
        return "\n".join(lines)


def _crossing(t0: float, q0: float, t1: float, q1: float, threshold: float) -> float:
    """Where the signed root `sqrt(q)` reaches `sqrt(threshold)` between two grid points, linearly:
    exact for a quadratic profile (a model linear in its parameters)."""
    a, b, c = math.sqrt(max(q0, 0.0)), math.sqrt(max(q1, 0.0)), math.sqrt(threshold)
    if b <= a:
        return t1
    return t0 + (c - a) / (b - a) * (t1 - t0)


def profile_likelihood(
    linearise: Callable, args: Any, z_hat: Float[np.ndarray, " p"], which: Sequence[int], *,
    labels: Sequence[str], to_values: Callable, n_samples: int, sigma2: float = 1.0, points: int = 8,
    level: float = 0.95, tol: float = 0.01, max_steps: int = 60, say: Callable[[str], None] | None = None,
) -> Profile:
    """Profiles of the elements `which` of `z` for the least-squares problem `linearise(z, args) ->
    (r, J, aux)` (`sysid.solvers.lm.solve`'s), started at its estimate `z_hat` (re-optimised first).

    `to_values(z)`: the physical values (elementwise transforms of `z`, as `FreeParameters.values`),
    in which the intervals are given; `sigma2`: the residual variance that scales the cost (1 when
    the residuals are weighted by the noise model); `points`: grid steps per side up to 1.25 Wald
    half-widths; `tol`: the solver's stop in standard errors (tighter than a fit's: the cost
    differences are the result). Returns a `Profile`.
    """
    say = say or (lambda msg: None)
    if not 0 < level < 1:
        raise ProfileError(f"level must be in (0, 1), got {level}")
    if points < 1:
        raise ProfileError(f"points must be >= 1, got {points}")
    threshold = float(_chi2_1(level))
    z_hat = np.asarray(z_hat, dtype=float)
    p = len(z_hat)
    which = list(which)
    if not which:
        raise ProfileError("no value to profile")
    solver = Pinned(linearise)
    rows = [(i, side) for i in which for side in (-1, 1)]
    started = time.perf_counter()

    def run(W):
        sol = solve(solver, np.asarray(W), args, n_samples=n_samples, max_steps=max_steps, tol=tol)
        return np.asarray(sol.z), np.asarray(sol.cost), np.asarray(sol.status), np.asarray(sol.J)

    # The estimate again, on the batch's own compiled solve (a rebuilt problem may sit a little off it).
    Z, cost, status, J = run(np.stack([pinned_state(z_hat, None)] * len(rows)))
    if not np.isfinite(cost[0]):
        raise ProfileError("the simulation fails at the estimate: nothing to profile")
    z_hat, cost_hat = Z[0, :p], float(cost[0])
    cov = covariance_z(J[0, :, :p], sigma2)
    dvalues = np.diag(np.asarray(jax.jacfwd(to_values)(jnp.asarray(z_hat))))
    values_hat = np.asarray(to_values(jnp.asarray(z_hat)))
    solves = 1

    # Per row: the grid offsets t (from z_hat[i]), q there, the solver's points, convergence.
    offsets = [[0.0] for _ in rows]
    qs = [[0.0] for _ in rows]
    points_z = [[z_hat.copy()] for _ in rows]
    ok = [[True] for _ in rows]
    ends: list[float | None] = [None] * len(rows)
    active = [True] * len(rows)
    steps = []
    for i, side in rows:
        se = math.sqrt(cov[i, i]) if np.isfinite(cov[i, i]) and cov[i, i] > 0 else math.nan
        steps.append(SPAN * Z95 * se / points if np.isfinite(se) else UNKNOWN_STEP)
    for k in range(1, points + EXTRA_STEPS + 1):
        W = []
        for r, (i, side) in enumerate(rows):
            z_last, t_last = points_z[r][-1], offsets[r][-1]
            if not active[r]:
                W.append(pinned_state(z_last, i, z_last[i]))
                continue
            h = steps[r] * (GROWTH ** max(0, k - points))
            t = t_last + side * h
            if len(points_z[r]) >= 2:  # secant through the last two points
                guess = z_last + (z_last - points_z[r][-2]) * (h / abs(t_last - offsets[r][-2]))
            elif np.all(np.isfinite(cov[:, i])):  # the Wald path: the others' conditional mean
                guess = z_hat + cov[:, i] / cov[i, i] * (side * h)
            else:
                guess = z_last.copy()
            W.append(pinned_state(guess, i, z_hat[i] + t))
        Z, cost, status, _ = run(np.stack(W))
        solves += 1
        for r, (i, side) in enumerate(rows):
            if not active[r]:
                continue
            t = float(Z[r, 2 * p + i] - z_hat[i])
            if not np.isfinite(cost[r]) or status[r] == Status.FAILED:
                active[r] = False  # the model fails here: a bound
                continue
            q = 2.0 * (float(cost[r]) - cost_hat) / sigma2
            offsets[r].append(t)
            qs[r].append(q)
            ok[r].append(bool(status[r] == Status.CONVERGED))
            z_new = Z[r, :p].copy()
            z_new[i] = z_hat[i] + t
            points_z[r].append(z_new)
            if q >= threshold:
                ends[r] = _crossing(abs(offsets[r][-2]), qs[r][-2], abs(t), q, threshold) * side
                active[r] = False
            elif abs(t) >= Z_LIMIT:
                active[r] = False
        remaining = sum(active)
        say(f"profile step {k}: {remaining} of {len(rows)} sides still below the threshold")
        if not remaining:
            break
    seconds = time.perf_counter() - started

    profiles = []
    for i in which:
        lo_r, hi_r = rows.index((i, -1)), rows.index((i, 1))
        t = np.array(offsets[lo_r][::-1] + offsets[hi_r][1:])
        zs = np.tile(z_hat, (len(t), 1))
        zs[:, i] = z_hat[i] + t
        vals = np.asarray(jax.vmap(to_values)(jnp.asarray(zs)))[:, i]
        q = np.array(qs[lo_r][::-1] + qs[hi_r][1:])
        conv = np.array(ok[lo_r][::-1] + ok[hi_r][1:])

        def value_at(offset):
            if offset is None:
                return None
            zz = z_hat.copy()
            zz[i] += offset
            return float(np.asarray(to_values(jnp.asarray(zz)))[i])

        lo, hi = value_at(ends[lo_r]), value_at(ends[hi_r])
        # The transforms are monotone but may decrease: order the ends by value.
        if lo is not None and hi is not None and lo > hi:
            lo, hi = hi, lo
        se_v = abs(dvalues[i]) * math.sqrt(cov[i, i]) if np.isfinite(cov[i, i]) else math.nan
        wald = (values_hat[i] - Z95 * se_v, values_hat[i] + Z95 * se_v)
        open_sides = tuple(name for name, e in (("lower", lo), ("upper", hi)) if e is None)
        order = np.argsort(vals)
        profiles.append(ParameterProfile(labels[i], float(values_hat[i]), wald, (lo, hi), vals[order], q[order],
                                         conv[order], open_sides))
    min_q = float(min(min(q) for q in qs))
    return Profile(profiles, cost_hat, level, threshold, sigma2, min_q, seconds, solves)


def _chi2_1(level: float) -> float:
    """The chi-square quantile with one degree of freedom: the square of the normal's two-sided one."""
    return float(jax.scipy.special.ndtri(0.5 + 0.5 * level) ** 2)


def element_indices(labels: Sequence[str], names: Sequence[str]) -> list[int]:
    """Indices of the free elements `names` name: a label (`zeta[1,1]`, `y0.theta1[0]`) or a whole
    field (`zeta`: all its free elements); `ProfileError` names one that is not free."""
    out: list[int] = []
    for name in names:
        name = name.replace(" ", "")
        hits = [k for k, label in enumerate(labels) if label == name]
        if not hits:
            hits = [k for k, label in enumerate(labels) if label.split("[")[0] == name]
        if not hits:
            raise ProfileError(f"{name!r} is not a free value of the fit; its free values are {', '.join(labels)}")
        out.extend(k for k in hits if k not in out)
    return out


def profile_problem(
    problem, names: Sequence[str], *, sigma2: float = 1.0, points: int = 8, level: float = 0.95,
    z_hat: Float[np.ndarray, " p"] | None = None, say: Callable[[str], None] | None = None,
) -> Profile:
    """Profiles of the free values `names` (labels such as `zeta[1,1]`, or whole fields) of a fit's
    `sysid.problem.residuals.Problem`, from its estimate `z_hat` (default `z = 0`: a problem rebuilt
    from a result file, `sysid.uncertainty.rebuild`, starts there)."""
    from sysid.problem.residuals import residuals_and_jacobian

    labels = problem.free.labels
    which = element_indices(labels, names)
    z_hat = np.zeros(len(labels)) if z_hat is None else np.asarray(z_hat, dtype=float)
    return profile_likelihood(residuals_and_jacobian, problem, z_hat, which, labels=labels,
                              to_values=problem.free.values, n_samples=problem.n_samples, sigma2=sigma2,
                              points=points, level=level, say=say)
