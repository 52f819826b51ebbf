"""The design: the multisine that maximises a criterion of the information, from several starts.

Criteria of the relative information `F` (`d theta / theta` coordinates, so that a
damping ratio of 0.006 and a piezo gain of 6e-5 N m/V weigh alike):

- `D`: `log det F`, the volume of the confidence ellipsoid (the default);
- `A`: `-log trace F^-1`, the sum of the relative variances;
- `E`: `log lambda_min(F)`, the worst-determined direction.

With a focus (`--focus zeta`), the criterion is of the focused values' own
information `((F^-1)_ff)^-1` (the Schur complement: the others are still
estimated, and their confounding with the focused ones counts), the classical
D_s-optimality for `D`.

With a prior (`DesignSetup.draws`), the criterion is the mean over the draws (a
robust design for the parameters as they may turn out), all draws in one batch.
Output limits (`--max-output w1_tip=0.005`) enter as a penalty on the predicted
peaks over every draw, and are checked on the final design by the fit's own
simulation (`information.response`): a design whose simulated peak still exceeds a
limit is scaled down to it.
Adam (optax) runs every start in one `vmap`; the best start is kept.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float

from sysid.design.family import Multisine, held, samples
from sysid.design.information import (
    DesignError,
    DesignSetup,
    Prediction,
    convolve,
    exact_information,
    fft_size,
    information_from_jacobian,
    pulse_responses,
    response,
    spectra,
)

CRITERIA = {"D": "log det of the relative information", "A": "-log of the sum of relative variances",
            "E": "log of the smallest eigenvalue of the relative information"}
PENALTY = 100.0  # weight of an output limit's squared relative excess (criteria change by ~1 per factor e)


def focused(F: Float[Array, "... p p"], focus: tuple[int, ...] | None) -> Float[Array, "... f f"]:
    """The information of the `focus` values alone, the others being estimated too:
    `((F^-1)_ff)^-1`, the Schur complement (`F` itself for no focus)."""
    if focus is None:
        return F
    idx = jnp.asarray(focus)
    C = jnp.linalg.inv(F)[..., idx[:, None], idx[None, :]]
    return jnp.linalg.inv(C)


def criterion(F: Float[Array, "... p p"], kind: str) -> Float[Array, "..."]:
    """The criterion (to maximise) of relative information matrices."""
    if kind == "D":
        return jnp.linalg.slogdet(F)[1]
    if kind == "A":
        return -jnp.log(jnp.trace(jnp.linalg.inv(F), axis1=-2, axis2=-1))
    if kind == "E":
        return jnp.log(jnp.linalg.eigvalsh(F)[..., 0])
    raise DesignError(f"--criterion {kind!r}: expected one of {', '.join(CRITERIA)}")


def relative_stderr(F: Float[np.ndarray, "... p p"]) -> Float[np.ndarray, "... p"]:
    """`sqrt(diag(F^-1))`: the relative standard errors of relative information `F`."""
    return np.sqrt(np.diagonal(np.linalg.inv(F), axis1=-2, axis2=-1))


@dataclass(frozen=True, eq=False)
class DesignResult:
    """A design and what it predicts against the baseline chirp.

    `u` `(C, K)`: the samples to play (zoh); `baseline` the baseline chirp's (over
    `DesignSetup.baseline_band`); `design`/`chirp`/`modal_chirp`: the fit's standard errors
    at the nominal values (`exact_information`) under the design, the baseline and the
    chirp over the modal band; `prior_relative`:
    the relative standard errors averaged over the prior draws `{design, baseline}` (None
    without a prior); `surrogate_error`: the largest relative difference of a standard error
    between the optimiser's pulse-response information and the exact one; `output_peaks`:
    the peak of each output `{design, baseline}` at the nominal values (the design's simulated
    when an output is limited, else both from the pulse responses); `scaled`: the factor an output
    limit scaled the design by (1 if none); `objectives`: each start's final objective."""

    setup: DesignSetup
    criterion: str
    u: Float[np.ndarray, "C K"]
    baseline: Float[np.ndarray, "C K"]
    design: Prediction
    chirp: Prediction
    modal_chirp: Prediction
    surrogate_error: float
    output_peaks: dict[str, dict[str, float]]
    max_output: dict[str, float]
    scaled: float
    objectives: list[float]
    iterations: int
    wall_s: float
    prior_relative: dict[str, list[float]] | None = None
    focus: tuple[str, ...] = ()
    history: list[float] = field(default_factory=list)

    def improvement(self) -> Float[np.ndarray, " p"]:
        """Baseline standard error over the design's, per free value."""
        return self.chirp.stderr / self.design.stderr

    def improvement_over_modal_chirp(self) -> Float[np.ndarray, " p"]:
        """The modal-band chirp's standard error over the design's, per free value."""
        return self.modal_chirp.stderr / self.design.stderr

    def to_json(self) -> dict:
        s = self.setup
        labels = s.labels
        out = {
            "written_by": "twfbip design",  # not a sidecar of design.csv (sysid.data.sidecar.DESIGN_MARK)
            "criterion": self.criterion, "criterion_means": CRITERIA[self.criterion],
            "focus": list(self.focus) or labels,
            "rig": s.experiment.rig, "modes": s.experiment.params.n_modes,
            "free": labels, "nominal": dict(zip(labels, self.design.values.tolist())),
            "duration_s": float(s.t[-1]), "rate_hz": float(1.0 / (s.t[1] - s.t[0])), "samples": int(s.t.size),
            "intersample": {c: "zoh" for c in s.channels},
            "limits": dict(zip(s.channels, s.limits.tolist())),
            "max_output": self.max_output, "output_peaks": self.output_peaks, "scaled_by_output_limit": self.scaled,
            "noise": {o: float(x) for o, x in zip(s.outputs, np.asarray(s.problem.experiments[0].scale))},
            "prior": [{"parameter": v.label, "distribution": repr(v.distribution)} for v in s.prior],
            "prior_draws": 0 if s.draws is None else int(jax.tree.leaves(s.draws)[0].shape[0]),
            "band_hz": [s.band.lo, s.band.hi], "modal_frequencies_hz": list(s.band.modes),
            "tones_hz": s.frequencies.tolist(),
            "stderr": {"design": dict(zip(labels, self.design.stderr.tolist())),
                       "baseline": dict(zip(labels, self.chirp.stderr.tolist())),
                       "modal_band_chirp": dict(zip(labels, self.modal_chirp.stderr.tolist()))},
            "relative_stderr": {"design": dict(zip(labels, self.design.relative.tolist())),
                                "baseline": dict(zip(labels, self.chirp.relative.tolist())),
                                "modal_band_chirp": dict(zip(labels, self.modal_chirp.relative.tolist()))},
            "improvement": dict(zip(labels, self.improvement().tolist())),
            "improvement_over_modal_band_chirp": dict(zip(labels, self.improvement_over_modal_chirp().tolist())),
            "baseline": _chirp_json(s.baseline_band, s, ("the sweep scenario's band" if s.drive == "piezo" else
                                                         "the balance scenario's dither band") + " unless --baseline-band"),
            "drive": s.drive,
            "modal_band_chirp": _chirp_json(s.band, s, "the tones' band: 0.5 x the lowest to 1.5 x the highest "
                                                       "modal frequency"),
            "surrogate_error": self.surrogate_error,
            "starts": len(self.objectives), "objectives": self.objectives, "iterations": self.iterations,
            "wall_s": self.wall_s,
        }
        if self.prior_relative is not None:
            out["prior_relative_stderr"] = {k: dict(zip(labels, v)) for k, v in self.prior_relative.items()}
        return out


def _chirp_json(band, s: DesignSetup, note: str) -> dict:
    return {"kind": "linear chirp", "f0_hz": band.lo, "f1_hz": band.hi, "band": note,
            "amplitude": dict(zip(s.channels, s.limits.tolist()))}


def _objective(design: Multisine, H, Hy, T, prior: bool, kind: str, focus, frequencies, t, limits, max_out, gains: bool,
               n: int):
    K = t.shape[0]
    u = samples(design, frequencies, t, limits, gains)
    D, p = T.shape
    J = convolve(u, H, n, K)  # (D, K, m p)
    F = information_from_jacobian(J.reshape(D, K, -1, p), T)
    value = jnp.mean(criterion(focused(F[1:] if prior else F[:1], focus), kind))
    excess = 0.0
    if max_out is not None:
        y = convolve(u, Hy, n, K)  # (D, K, m)
        peak = jnp.max(jnp.abs(y), axis=(0, 1))
        excess = jnp.sum(jnp.where(jnp.isfinite(max_out), jax.nn.relu(peak / max_out - 1.0), 0.0) ** 2)
    return -value + PENALTY * excess


@eqx.filter_jit
def _run(starts: Multisine, H, Hy, T, prior, kind, focus, frequencies, t, limits, max_out, gains, n, learning_rate,
         iterations):
    opt = optax.adam(learning_rate)

    def one(design):
        f = lambda d: _objective(d, H, Hy, T, prior, kind, focus, frequencies, t, limits, max_out, gains, n)
        grad = jax.value_and_grad(f)

        def step(carry, _):
            d, state = carry
            value, g = grad(d)
            updates, state = opt.update(g, state, d)
            return (optax.apply_updates(d, updates), state), value

        (d, _), values = jax.lax.scan(step, (design, opt.init(design)), None, length=iterations)
        return d, f(d), values

    return jax.vmap(one)(starts)


def focus_indices(labels: Sequence[str], focus: Sequence[str]) -> tuple[int, ...] | None:
    """Indices of the free values named in `focus` (a name takes all its elements); None for all."""
    if not focus:
        return None
    out = []
    for name in focus:
        hit = [i for i, label in enumerate(labels) if label == name or label.startswith(name + "[")]
        if not hit:
            raise DesignError(f"--focus {name}: not among the free values ({', '.join(labels)})")
        out += hit
    out = tuple(sorted(set(out)))
    return None if len(out) == len(labels) else out


def _output_peaks(s: DesignSetup, u) -> dict[str, float]:
    _, y = response(s, u)
    return {o: float(np.max(np.abs(y[:, j]))) for j, o in enumerate(s.outputs)}


def design(
    s: DesignSetup, criterion_name: str = "D", *, starts: int = 4, iterations: int = 300,
    learning_rate: float = 0.05, max_output: Mapping[str, float] | None = None, seed: int = 0,
    focus: Sequence[str] = (),
) -> DesignResult:
    """Maximise the criterion over the multisine family from `starts` random starts; `focus`:
    the free values (names or elements, `zeta`, `gamma[0]`) the criterion is of, the others
    estimated alongside (default all)."""
    if criterion_name not in CRITERIA:
        raise DesignError(f"--criterion {criterion_name!r}: expected one of {', '.join(CRITERIA)}")
    focus_index = focus_indices(s.labels, focus)
    max_output = dict(max_output or {})
    for name, v in max_output.items():
        if name not in s.outputs:
            raise DesignError(f"--max-output {name}: not one of the --outputs ({', '.join(s.outputs)})")
        if not (np.isfinite(v) and v > 0):
            raise DesignError(f"--max-output {name}: expected a peak > 0, got {v!r}")
    started = time.perf_counter()
    R = pulse_responses(s)
    K = s.t.size
    n = fft_size(K)
    moving = s.limits > 0
    reach = np.sqrt(np.sum(R.J[0][moving] ** 2, axis=(0, 1, 2))) * np.abs(R.T[0])
    dead = [label for label, x in zip(s.labels, reach) if not x > 1e-12 * np.max(reach)]
    if dead:
        held_at_zero = [c for c, lim in zip(s.channels, s.limits) if lim == 0]
        raise DesignError(f"--free {dead[0]}: no designed channel moves it, so no input can make it precise"
                          + (f" ({', '.join(held_at_zero)} limited to 0 V)" if held_at_zero else "")
                          + "; drop it from --free or raise a --limit")
    D, C = R.J.shape[:2]
    p = R.J.shape[-1]
    H = spectra(jnp.asarray(R.J.reshape(D, C, K, -1)), n)
    Hy = spectra(jnp.asarray(R.y), n) if max_output else None
    limit_out = jnp.asarray([max_output.get(o, np.inf) for o in s.outputs]) if max_output else None
    frequencies, t, limits = jnp.asarray(s.frequencies), jnp.asarray(s.t), jnp.asarray(s.limits)
    keys = jax.random.split(jax.random.PRNGKey(seed), starts)
    initial = jax.vmap(lambda k: Multisine.random(k, C, frequencies.shape[0]))(keys)
    prior = R.n_prior > 0
    final, objectives, history = _run(initial, H, Hy, jnp.asarray(R.T), prior, criterion_name, focus_index, frequencies,
                                      t, limits, limit_out, bool(max_output), n, learning_rate, iterations)
    objectives = np.asarray(objectives)
    best = int(np.nanargmin(objectives))
    chosen = jax.tree.map(lambda x: x[best], final)
    u = held(np.asarray(samples(chosen, frequencies, t, limits, bool(max_output))), s.limits)
    scaled = 1.0
    if max_output:
        # The penalty acts on the predicted peaks; the simulation has the last word.
        peaks = _output_peaks(s, u)
        ratio = max(peaks[o] / v for o, v in max_output.items())
        if ratio > 1:
            scaled = 1.0 / ratio
            u = u * scaled
            peaks = _output_peaks(s, u)
            over = [o for o, v in max_output.items() if peaks[o] > v * (1 + 1e-9)]
            if over:
                raise DesignError(f"--max-output {over[0]}: the design still reaches {peaks[over[0]]:.4g} after scaling "
                                  "down; the response is not linear in the input here")
    baseline = s.baseline()
    exact = exact_information(s, u)
    chirp = exact_information(s, baseline)
    modal_chirp = exact_information(s, s.modal_chirp())
    # The optimiser's information against the fit's own, at the nominal values.
    Jn = convolve(jnp.asarray(u), H[:1], n, K).reshape(1, K, -1, p)
    surrogate = np.asarray(information_from_jacobian(Jn, jnp.asarray(R.T[:1])))[0]
    surrogate_error = float(np.max(np.abs(relative_stderr(surrogate) / relative_stderr(exact.F) - 1)))
    Hy0 = spectra(jnp.asarray(R.y[:1]), n)

    def predicted_peaks(v):
        y = np.asarray(convolve(jnp.asarray(v), Hy0, n, K))[0]
        return {o: float(np.max(np.abs(y[:, j]))) for j, o in enumerate(s.outputs)}

    prior_relative = None
    if prior:
        def per_draw(v):
            J = convolve(jnp.asarray(v), H[1:], n, K).reshape(D - 1, K, -1, p)
            return np.mean(relative_stderr(np.asarray(information_from_jacobian(J, jnp.asarray(R.T[1:])))), axis=0)
        prior_relative = {"design": per_draw(u).tolist(), "baseline": per_draw(baseline).tolist()}
    return DesignResult(
        setup=s, criterion=criterion_name, u=u, baseline=baseline, design=exact, chirp=chirp, modal_chirp=modal_chirp,
        surrogate_error=surrogate_error,
        output_peaks={"design": peaks if max_output else predicted_peaks(u), "baseline": predicted_peaks(baseline)},
        max_output=max_output,
        scaled=scaled, objectives=objectives.tolist(), iterations=iterations, wall_s=time.perf_counter() - started,
        prior_relative=prior_relative, focus=tuple(s.labels[i] for i in focus_index or ()),
        history=np.asarray(history)[best].tolist(),
    )
