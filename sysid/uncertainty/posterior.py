"""The posterior of a fit's free values, sampled with NUTS; convergence diagnostics.

Why blackjax (optional extra `[bayes]`): it is a library of kernels on plain JAX functions,
so the log-density is the fit's own residual vector (`Problem.residuals`) with the prior's
terms (`sysid.uncertainty.priors`), and the chains are a `jax.vmap` of one `lax.scan`: one
compile for all chains, on any device. numpyro would wrap the same function in a model
with its own handlers and sample chains in parallel through `pmap` or a Python loop
(`chain_method`), which adds nothing here.

The sampler runs in the optimiser's coordinates `z` (log for positive values, logistic
for bounded ones, `FreeParameters`), where the Gauss-Newton covariance of the fit is closest
to the posterior's; that covariance is the inverse mass matrix (the metric), so in the
metric's units the posterior is nearly a unit normal and a short warm-up tunes the step
size alone (dual averaging to an acceptance of `target`). Chains start at the fit,
spread by one draw of that covariance each. The gradient comes from forward mode
(`jax.jacfwd`, one tangent per free value, as the Levenberg-Marquardt Jacobian): for a
handful of values it is cheaper than reverse mode through the ODE solver and needs no
checkpointing.

Diagnostics are the split R-hat and the effective sample size (blackjax's, after Gelman et
al., Bayesian Data Analysis, 3rd ed.), and the count of divergent transitions.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from sysid.uncertainty.priors import Priors, log_jacobian

RHAT_OK = 1.01  # split R-hat below which chains are taken to agree (Vehtari et al. 2021)


class PosteriorError(ValueError):
    """The sampler cannot run: blackjax is missing, or the start is not finite."""


def _blackjax():
    try:
        import blackjax
    except ImportError:
        raise PosteriorError("sampling the posterior needs blackjax: pip install 'twfbip-jax[bayes]' "
                             "(or pip install blackjax)") from None
    return blackjax


def forward_gradient(value: Callable[[Float[Array, " p"]], Float[Array, ""]]) -> Callable:
    """`value` with its reverse-mode derivative computed by forward mode (`jax.jacfwd`).

    The ODE solver's forward-mode adjoint has no reverse mode; a sampler asks for
    `jax.value_and_grad`, which this answers with `p` tangents.
    """

    @jax.custom_vjp
    def f(z):
        return value(z)

    def both(z):
        v = value(z)
        return v, v  # the value again as aux: one solve gives both

    def fwd(z):
        g, v = jax.jacfwd(both, has_aux=True)(z)
        return v, g

    def bwd(g, ct):
        return (ct * g,)

    f.defvjp(fwd, bwd)
    return f


def log_posterior(problem, priors: Priors | None = None, sigma2: float = 1.0) -> Callable:
    """The log-posterior density of a fit's `Problem` in `z`, up to a constant: the Gaussian
    log-likelihood of the weighted residuals (scaled by `sigma2`), the priors on the physical
    values and the log-Jacobian of the transforms (flat on the physical scale where no prior)."""

    def value(z):
        r = problem.residuals(z, diffrax.ForwardMode())
        values = problem.free.values(z)
        prior = 0.0 if priors is None or not len(priors) else priors.log_density(values)
        return -0.5 * jnp.sum(r**2) / sigma2 + prior + log_jacobian(problem.free.values, z)

    return forward_gradient(value)


@dataclass(frozen=True)
class Chains:
    """NUTS draws: `z` `(C, N, p)` in the optimiser's coordinates, `values` the physical ones;
    per draw `divergent`, `acceptance`, `steps` (leapfrog steps); per chain `step_size`; the
    diagnostics per value `rhat`, `ess`; `seconds` of sampling (compile included) and of the
    draws alone."""

    labels: list[str]
    z: np.ndarray
    values: np.ndarray
    divergent: np.ndarray
    acceptance: np.ndarray
    steps: np.ndarray
    step_size: np.ndarray
    rhat: np.ndarray
    ess: np.ndarray
    warmup: int
    seconds: float
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def n_chains(self) -> int:
        return self.z.shape[0]

    @property
    def n_draws(self) -> int:
        return self.z.shape[1]

    def flat(self) -> np.ndarray:
        """All chains' physical draws, `(C N, p)`."""
        return self.values.reshape(-1, self.values.shape[-1])

    def summary_json(self) -> dict[str, Any]:
        v = self.flat()
        q = np.quantile(v, [0.025, 0.5, 0.975], axis=0)
        return {
            "labels": self.labels, "chains": self.n_chains, "draws": self.n_draws, "warmup": self.warmup,
            "mean": dict(zip(self.labels, v.mean(axis=0).tolist())),
            "sd": dict(zip(self.labels, v.std(axis=0, ddof=1).tolist())),
            "median": dict(zip(self.labels, q[1].tolist())),
            "ci95": {k: [float(lo), float(hi)] for k, lo, hi in zip(self.labels, q[0], q[2])},
            "rhat": dict(zip(self.labels, self.rhat.tolist())),
            "ess": dict(zip(self.labels, self.ess.tolist())),
            "converged": bool(np.all(self.rhat < RHAT_OK)),
            "divergences": int(self.divergent.sum()),
            "acceptance": float(self.acceptance.mean()),
            "leapfrog_steps_per_draw": float(self.steps.mean()),
            "step_size": self.step_size.tolist(),
            "seconds": self.seconds,
            "draws_per_second": self.n_chains * self.n_draws / self.seconds if self.seconds > 0 else None,
            **self.extra,
        }


def nuts(
    logdensity: Callable, z0: Float[np.ndarray, "C p"], inverse_mass_matrix: Float[np.ndarray, "p p"], *,
    draws: int = 1000, warmup: int = 500, seed: int = 0, target: float = 0.8, step_size: float = 0.5,
    labels: Sequence[str] | None = None, to_values: Callable | None = None,
) -> Chains:
    """NUTS from each row of `z0` (one chain each, the chains a `vmap`), with the metric
    `inverse_mass_matrix`: `warmup` draws tune the step size by dual averaging, then `draws` are kept."""
    blackjax = _blackjax()
    from blackjax.adaptation.step_size import dual_averaging_adaptation

    z0 = np.atleast_2d(np.asarray(z0, dtype=float))
    C, p = z0.shape
    imm = jnp.asarray(inverse_mass_matrix, dtype=float)
    kernel = blackjax.nuts.build_kernel()
    da_init, da_update, da_final = dual_averaging_adaptation(target)

    def chain(key, start):
        state = blackjax.nuts.init(start, logdensity)
        warm_keys, draw_keys = jnp.split(jax.random.split(key, warmup + draws), [warmup])

        def warm(carry, k):
            st, da = carry
            st, info = kernel(k, st, logdensity, jnp.exp(da.log_step_size), imm)
            return (st, da_update(da, info.acceptance_rate)), None

        (state, da), _ = jax.lax.scan(warm, (state, da_init(step_size)), warm_keys)
        eps = da_final(da)

        def draw(st, k):
            st, info = kernel(k, st, logdensity, eps, imm)
            return st, (st.position, info.is_divergent, info.acceptance_rate, info.num_integration_steps)

        _, out = jax.lax.scan(draw, state, draw_keys)
        return out, eps

    run = jax.jit(jax.vmap(chain))
    keys = jax.random.split(jax.random.PRNGKey(seed), C)
    started = time.perf_counter()
    (z, divergent, acceptance, steps), eps = jax.block_until_ready(run(keys, jnp.asarray(z0)))
    seconds = time.perf_counter() - started
    z = np.asarray(z)
    values = z if to_values is None else np.asarray(jax.vmap(jax.vmap(to_values))(jnp.asarray(z)))
    rhat, ess = diagnostics(values)
    labels = list(labels) if labels is not None else [f"z[{i}]" for i in range(p)]
    return Chains(labels, z, values, np.asarray(divergent), np.asarray(acceptance), np.asarray(steps), np.asarray(eps),
                  rhat, ess, warmup, seconds)


def diagnostics(draws: Float[np.ndarray, "C N p"]) -> tuple[np.ndarray, np.ndarray]:
    """Split R-hat and effective sample size of each value over the chains (blackjax's estimators;
    one chain: R-hat of its two halves)."""
    from blackjax.diagnostics import effective_sample_size, potential_scale_reduction

    x = np.asarray(draws, dtype=float)
    C, N, _ = x.shape
    half = N // 2
    split = np.concatenate([x[:, :half], x[:, half:2 * half]], axis=0)  # split chains: within-chain trends show
    rhat = np.asarray(potential_scale_reduction(jnp.asarray(split), chain_axis=0, sample_axis=1))
    ess = np.asarray(effective_sample_size(jnp.asarray(x), chain_axis=0, sample_axis=1))
    return rhat, ess


def starts(z_hat: Float[np.ndarray, " p"], cov: Float[np.ndarray, "p p"], chains: int, seed: int = 0) -> np.ndarray:
    """Chain starts: the fit, then draws of its Gauss-Newton covariance around it."""
    rng = np.random.default_rng(seed)
    L = np.linalg.cholesky(cov + 1e-12 * np.diag(np.diag(cov)))
    z = z_hat + rng.standard_normal((chains, len(z_hat))) @ L.T
    z[0] = z_hat
    return z


def sample_problem(problem, z_hat, cov_z, *, priors: Priors | None = None, sigma2: float = 1.0, chains: int = 4,
                   draws: int = 1000, warmup: int = 500, seed: int = 0) -> Chains:
    """NUTS on a fit's `Problem` from its estimate `z_hat` with the metric `cov_z` (the Gauss-Newton
    covariance in `z`, `sysid.uncertainty.profile.covariance_z`)."""
    cov_z = np.asarray(cov_z, dtype=float)
    if not np.all(np.isfinite(cov_z)):
        raise PosteriorError("the fit has values without a standard error (not identifiable): the metric is "
                             "undefined; give them a prior and refit, or fix them")
    return nuts(log_posterior(problem, priors, sigma2), starts(np.asarray(z_hat), cov_z, chains, seed), cov_z,
                draws=draws, warmup=warmup, seed=seed, labels=problem.free.labels, to_values=problem.free.values)


def write_npz(path, chains: Chains) -> None:
    """The draws as `.npz`, atomically: `labels`, `values` `(C, N, p)` and `z`, `samples` `(C N, p)`
    (what `twfbip montecarlo --from-posterior` reads), `divergent`, `step_size`."""
    from twfbip_jax.files import atomic_path

    with atomic_path(path, ".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, labels=np.array(chains.labels), values=chains.values, z=chains.z, samples=chains.flat(),
                     divergent=chains.divergent, step_size=chains.step_size)


def read_samples(path) -> tuple[list[str], np.ndarray]:
    """`(labels, samples (n, p))` of a posterior file written by `write_npz`; `PosteriorError` names the file."""
    try:
        with np.load(path, allow_pickle=False) as data:
            labels, samples = [str(s) for s in data["labels"]], np.asarray(data["samples"], dtype=float)
    except FileNotFoundError:
        raise PosteriorError(f"{path}: no such file") from None
    except (OSError, ValueError, KeyError) as e:
        raise PosteriorError(f"{path}: not a posterior file of `twfbip posterior` ({type(e).__name__}: {e})") from None
    if samples.ndim != 2 or samples.shape[1] != len(labels) or not len(samples):
        raise PosteriorError(f"{path}: 'samples' must be (draws, {len(labels)}), got {samples.shape}")
    return labels, samples


def posterior_params(base, labels: Sequence[str], samples: Float[np.ndarray, "n p"], n: int, seed: int = 0):
    """`n` parameter sets from posterior `samples` over `base` (stacked `Params`, and the drawn values per label):
    an even thinning of the draws when there are at least `n`, else draws with replacement."""
    import re

    from twfbip_jax.physics.params import Params

    rng = np.random.default_rng(seed)
    pick = np.sort(rng.choice(len(samples), n, replace=False)) if n <= len(samples) else rng.choice(len(samples), n)
    fields = {k: np.broadcast_to(np.asarray(getattr(base, k), dtype=float), (n,) + np.shape(getattr(base, k))).copy()
              for k in Params.names()}
    drawn = {}
    for j, label in enumerate(labels):
        m = re.fullmatch(r"([A-Za-z_]\w*)(?:\[(\d+(?:,\d+)*)\])?", label)
        if not m or m.group(1) not in fields:
            raise PosteriorError(f"posterior label {label!r} is not a parameter element (initial states cannot be drawn)")
        idx = () if m.group(2) is None else tuple(int(i) for i in m.group(2).split(","))
        if len(idx) != fields[m.group(1)].ndim - 1:
            raise PosteriorError(f"posterior label {label!r}: index does not fit {m.group(1)!r} of shape "
                                 f"{fields[m.group(1)].shape[1:]}")
        try:
            fields[m.group(1)][(slice(None),) + idx] = samples[pick, j]
        except IndexError:
            raise PosteriorError(f"posterior label {label!r} is out of range for {m.group(1)!r} of shape "
                                 f"{fields[m.group(1)].shape[1:]} (another number of modes: --modes)") from None
        drawn[label] = samples[pick, j]
    return Params(**{k: jnp.asarray(a) for k, a in fields.items()}), drawn
