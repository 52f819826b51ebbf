"""Prior distributions of free values: whitened residual terms (a MAP fit) and a log-density.

A prior is written as `montecarlo --vary` writes a distribution, `NAME~DIST(a,b)`
(`twfbip_jax.ensembles.distributions`; `NAME` an element `zeta[1,1]` or a whole field,
then every free element of it). Each prior adds one term to the residual vector, in units
of its own spread, so that `0.5 sum r^2` over data and priors is the negative log-posterior
and Levenberg-Marquardt finds the MAP estimate with the Gauss-Newton covariance of the
posterior (the Laplace approximation):

- `normal(mean, sd)`: `(theta - mean) / sd`, on the value's own scale;
- `lognormal(median, factor)`: `(log theta - log median) / log factor`, on log scale (the MAP
  of `log theta`; the log-density adds the `-log theta` of the lognormal's density);
- `uniform(lo, hi)`: bounds. Zero inside, and outside a steep wall, `distance / (WALL * (hi - lo))`,
  continuous at the bounds: a fit or a sampler that leaves the range is pushed back within
  `WALL` of the width, and inside the prior changes nothing (a flat density).

Values without a prior have a flat prior on their physical scale. `log_prior` is on the
optimiser's coordinates `z` (`FreeParameters.values`): it includes the log-Jacobian of the
transforms (log, logistic), so a sampler in `z` samples the posterior of the physical values.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from twfbip_jax.ensembles.distributions import LogNormal, Normal, Uniform, Vary

WALL = 1e-3  # spread of a uniform prior's walls, relative to its width
KINDS = {Normal: 0, LogNormal: 1, Uniform: 2}


class PriorError(ValueError):
    """A prior cannot be read, names no free value, or its distribution has no spread."""


@dataclass(frozen=True)
class PriorSpec:
    """One `NAME~DIST(a,b)`: the `Vary` it parses to and the text it came from."""

    text: str
    vary: Vary

    @classmethod
    def parse(cls, text: str) -> "PriorSpec":
        try:
            vary = Vary.parse(text)
        except ValueError as e:
            raise PriorError(f"prior {e}") from None
        d = vary.distribution
        if isinstance(d, Normal) and d.sd <= 0:
            raise PriorError(f"prior {text!r}: normal(mean, sd) needs sd > 0")
        if isinstance(d, LogNormal) and d.factor <= 1:
            raise PriorError(f"prior {text!r}: lognormal(median, factor) needs factor > 1")
        return cls(text, vary)


class Priors(eqx.Module):
    """Prior terms on free elements `index` (static) of kinds `kind` (0 normal, 1 lognormal,
    2 uniform) with parameters `a, b` (runtime: other numbers do not recompile)."""

    index: tuple[int, ...] = eqx.field(static=True)
    kind: tuple[int, ...] = eqx.field(static=True)
    labels: tuple[str, ...] = eqx.field(static=True)
    a: Float[Array, " n"]
    b: Float[Array, " n"]

    @classmethod
    def build(cls, specs: Sequence[str | PriorSpec], labels: Sequence[str]) -> "Priors":
        """The priors `specs` on the free values `labels` (a fit's `FreeParameters.labels`)."""
        index, kind, names, a, b = [], [], [], [], []
        for spec in specs:
            spec = spec if isinstance(spec, PriorSpec) else PriorSpec.parse(spec)
            v = spec.vary
            hits = [k for k, label in enumerate(labels) if label == v.label or (v.index is None and label.split("[")[0] == v.name)]
            if not hits:
                raise PriorError(f"prior {spec.text!r}: {v.label} is not a free value of the fit "
                                 f"({', '.join(labels)}); a fixed value needs no prior")
            for k in hits:
                if k in index:
                    raise PriorError(f"prior {spec.text!r}: {labels[k]} has a prior already")
                d = v.distribution
                index.append(k)
                kind.append(KINDS[type(d)])
                names.append(labels[k])
                a.append(d.mean if isinstance(d, Normal) else d.median if isinstance(d, LogNormal) else d.lo)
                b.append(d.sd if isinstance(d, Normal) else d.factor if isinstance(d, LogNormal) else d.hi)
        return cls(tuple(index), tuple(kind), tuple(names), jnp.asarray(a, dtype=float), jnp.asarray(b, dtype=float))

    def __len__(self) -> int:
        return len(self.index)

    def residuals(self, values: Float[Array, " p"]) -> Float[Array, " n"]:
        """The whitened prior terms at the physical values of all free elements."""
        out = []
        for j, (k, kind) in enumerate(zip(self.index, self.kind)):
            v, a, b = values[k], self.a[j], self.b[j]
            if kind == 0:
                out.append((v - a) / b)
            elif kind == 1:
                out.append((jnp.log(jnp.maximum(v, 1e-300)) - jnp.log(a)) / jnp.log(b))
            else:
                width = WALL * (b - a)
                out.append((jnp.maximum(a - v, 0.0) + jnp.maximum(v - b, 0.0)) / width)
        return jnp.stack(out) if out else jnp.zeros((0,))

    def log_density(self, values: Float[Array, " p"]) -> Float[Array, ""]:
        """Log prior density of the physical values, up to a constant (flat where no prior)."""
        r = self.residuals(values)
        lognormal = [values[k] for k, kind in zip(self.index, self.kind) if kind == 1]
        extra = -jnp.sum(jnp.log(jnp.stack(lognormal))) if lognormal else 0.0
        return -0.5 * jnp.sum(r**2) + extra


def log_jacobian(to_values: Callable, z: Float[Array, " p"]) -> Float[Array, ""]:
    """`log |d values / d z|` of elementwise transforms: what turns a density of the values into one of `z`."""
    d = jax.jacfwd(to_values)(z)
    return jnp.sum(jnp.log(jnp.abs(jnp.diag(d))))


class WithPrior(eqx.Module):
    """`linearise` for `sysid.solvers.lm.solve` with the prior terms appended to the residuals:
    `linearise(z, args) -> (r, J, aux)` and `to_values(z, args)` the physical values."""

    linearise: Callable
    to_values: Callable
    priors: Priors

    def __call__(self, z: Float[Array, " p"], args):
        r, J, aux = self.linearise(z, args)
        value = lambda zz: self.priors.residuals(self.to_values(zz, args))
        rp, Jp = value(z), jax.jacfwd(value)(z)
        return jnp.concatenate([r, rp]), jnp.concatenate([J, Jp.reshape(len(self.priors), -1)], axis=0), aux


def problem_values(z, problem):
    """`to_values` of a `Problem`: its free elements' physical values."""
    return problem.free.values(z)


def map_levenberg_marquardt(problem, z0: Float[np.ndarray, "S p"], priors: Priors, *, max_steps: int = 100,
                            tol: float = 0.1, progress=False):
    """The MAP fit of `problem` under `priors` from each row of `z0` (`levenberg_marquardt`'s output:
    `r` and `J` carry the prior rows after the data's, so the covariance is the posterior's)."""
    from sysid.problem.residuals import residuals_and_jacobian
    from sysid.solvers.lm import Status, solve
    from sysid.solvers.multistart import keep_best

    sol = jax.tree.map(np.asarray, solve(WithPrior(residuals_and_jacobian, problem_values, priors), z0, problem,
                                         n_samples=problem.n_samples, max_steps=max_steps, tol=tol, progress=progress,
                                         desc="MAP fit (Levenberg-Marquardt)"))
    messages = [(st is Status.CONVERGED, st.message(tol=tol, max_steps=max_steps, distance=float(d)))
                for st, d in zip(sol.statuses(), sol.distance)]
    at = lambda k: (sol.r[k], sol.J[k], [x[k] for x in sol.aux])
    return keep_best("lm", sol.z, sol.cost, sol.steps, messages, at, sol.statuses())


class MAP(eqx.Module):
    """A solver for `sysid.fit`'s settings (as `LevenbergMarquardt`): the MAP fit under the priors
    `specs` (`NAME~DIST(a,b)` texts), resolved against the problem's free values when it runs.

    The result's covariance is then the posterior's Gauss-Newton one (data and prior rows), its
    cost includes the priors' terms, and a value with a prior is identifiable even where the
    data alone do not bound it.
    """

    specs: tuple[str, ...]
    max_steps: int = 100
    tol: float = 0.1

    name = "map"
    title = "Levenberg-Marquardt (MAP, with priors)"

    def __call__(self, problem, z0, progress=False):
        priors = Priors.build(self.specs, problem.free.labels)
        return map_levenberg_marquardt(problem, z0, priors, max_steps=self.max_steps, tol=self.tol, progress=progress)
