"""Controllers compared from one tilted start: the paper's law, the LQR (motors; motors and
patches) and a gradient-tuned gain, by settling time, peak tilt, peak voltages, tip RMS and
motor energy; and their robustness over parameter draws: the fraction that stay up, and the
worst draw (the first that fell, else the one with the largest peak tilt, the latest settling
among equal peaks).

Every controller is a policy (`twfbip_jax.inputs.policies`). `run_metrics` is one set of `jnp`
formulas, used on a single `simulate` (`run_summary`) and as the `reduce` inside
`simulate_ensemble` (`ensemble_summary`): the nominal parameters are draw 0 of the
ensemble, so one compiled call per controller gives its row and its robustness.
A motor-only `LinearFeedback` is run as the four-input law with zero patch rows
(`four_inputs`, the same voltages), so that every LQR shares one compiled solve.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

import twfbip_jax as tj
from twfbip_jax.control.lqr import DEFAULT_LIMITS_V, lqr_controller
from twfbip_jax.ensembles.distributions import Uniform, Vary, draw_params
from twfbip_jax.inputs.policies import INPUTS, LinearFeedback

COLUMNS = {
    "settling_s": "s",
    "peak_tilt_rad": "rad",
    "peak_motor_V": "V",
    "peak_piezo_V": "V",
    "tip_rms_m": "m",
    "motor_energy_J": "J",
    "fell": "-",
}
SETTLED_FRACTION = 0.05  # settled: every later |theta_j| below 5 % of the start's largest tilt
# The robustness study's spread: uniform within +-20 % of the motor constants, +-30 % of every
# damping ratio, +-10 % of the wheel and base masses, about the nominal values.
RELATIVE_SPREAD = {"K_t": 0.2, "R_a": 0.2, "zeta": 0.3, "m_w": 0.1, "m_b": 0.1}
OPTIONS = tj.SolverOptions(rtol=1e-7, atol=1e-9)


def run_metrics(sim, params) -> dict:
    """The `COLUMNS` of one run as `jnp` scalars (samples after a fall left out); vmaps."""
    valid = sim.valid
    t = sim.t
    tilt = jnp.where(valid, jnp.max(jnp.abs(sim.q[:, 3:5]), axis=1), 0.0)
    outside = valid & (tilt > SETTLED_FRACTION * tilt[0])
    k = jnp.arange(t.shape[0])
    last_outside = jnp.max(jnp.where(outside, k, -1))
    fell = sim.fell
    settling = jnp.where(last_outside < 0, 0.0, t[jnp.minimum(last_outside + 1, t.shape[0] - 1)])
    power = jnp.where(valid, jnp.sum(sim.motor_voltage * sim.motor_current, axis=1), 0.0)
    both = valid[1:] & valid[:-1]
    peak = lambda x: jnp.max(jnp.where(valid[:, None], jnp.abs(x), 0.0))
    tip = jnp.where(valid[:, None], sim.tip_deflection, 0.0)
    return {
        "settling_s": jnp.where(fell, jnp.nan, settling),
        "peak_tilt_rad": jnp.max(tilt),
        "peak_motor_V": peak(sim.motor_voltage),
        "peak_piezo_V": peak(sim.piezo_voltage),
        "tip_rms_m": jnp.sqrt(jnp.sum(tip**2) / (2 * jnp.maximum(jnp.sum(valid), 1))),  # as metrics.run_metrics
        "motor_energy_J": jnp.sum(jnp.where(both, (power[1:] + power[:-1]) / 2 * jnp.diff(t), 0.0)),
        "fell": fell.astype(float),
    }


def run_summary(sim, params) -> dict[str, float]:
    """The `COLUMNS` of one run, as floats."""
    return {name: float(v) for name, v in run_metrics(sim, params).items()}


def four_inputs(policy):
    """A motor-only `LinearFeedback` as the same law on all four inputs (patch rows zero);
    any other policy unchanged."""
    if not isinstance(policy, LinearFeedback) or len(policy.inputs) == 4:
        return policy
    M = policy.gain.shape[-1]
    gain = jnp.concatenate([jnp.zeros((2, M)), policy.gain])
    limits = jnp.concatenate([jnp.array([DEFAULT_LIMITS_V["V1"], DEFAULT_LIMITS_V["V2"]]), policy.limits])
    return LinearFeedback(gain, policy.reference, jnp.concatenate([jnp.zeros(2), policy.offset]), inputs=INPUTS,
                          limits=limits, smooth=policy.smooth)


def default_controllers(params, tuned=None) -> dict:
    """The paper's law, the LQR on the motors, the LQR on motors and patches, and `tuned` if given."""
    out = {"paper law": tj.PaperLaw(), "LQR (motors)": lqr_controller(params),
           "LQR (motors + patches)": lqr_controller(params, with_piezo=True)}
    if tuned is not None:
        out["gradient-tuned"] = tuned
    return out


def relative_varies(params, spread: dict[str, float] = RELATIVE_SPREAD) -> list[Vary]:
    """`Uniform` within `+-spread` of each element's nominal value, one `Vary` per element."""
    varies = []
    for name, s in spread.items():
        value = np.asarray(getattr(params, name), dtype=float)
        for idx in np.ndindex(*value.shape):
            v = float(value[idx])
            varies.append(Vary(name, idx if value.shape else None, Uniform(v * (1 - s), v * (1 + s))))
    return varies


def compare(params, controllers: dict, *, tilt: float = 0.1, t1: float = 10.0, n_samples: int = 1001,
            options=OPTIONS) -> dict[str, dict[str, float]]:
    """`run_summary` per controller from `theta1 = theta2 = tilt` (one `simulate` each)."""
    y0 = {"theta1": tilt, "theta2": tilt}
    return {name: run_summary(tj.simulate(params, None, four_inputs(policy), t1=t1, n_samples=n_samples, y0=y0,
                                          options=options, check=False), params)
            for name, policy in controllers.items()}


def ensemble_summary(params, draws, drawn: dict, controllers: dict, *, tilt: float = 0.1, t1: float = 10.0,
                     n_samples: int = 1001, options=OPTIONS, progress=None) -> dict:
    """The table's row (the nominal `params`), the fraction of `draws` that stay up for `t1`,
    and the worst draw, per controller: one `simulate_ensemble` each.

    `drawn`: the drawn values per label (`draw_params`' second result), for the worst case.
    `progress(name)` is called before each controller.
    """
    import jax

    n = int(np.shape(draws.L)[0])
    runs = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([jnp.asarray(a)[None], b]), params, draws)
    n_dev = len(jax.local_devices())
    chunk = max(1, min(64, -(-(n + 1) // n_dev)))
    y0 = {"theta1": tilt, "theta2": tilt}
    rows, robust, worst = {}, {}, {}
    for name, policy in controllers.items():
        if progress:
            progress(name)
        m = tj.simulate_ensemble(runs, None, four_inputs(policy), t1=t1, n_samples=n_samples, options=options,
                                 y0=y0, reduce=run_metrics, chunk_size=chunk, progress=False)
        m = {k: np.asarray(v) for k, v in m.items()}
        rows[name] = {k: float(v[0]) for k, v in m.items()}
        fell, peak = m["fell"][1:] > 0, m["peak_tilt_rad"][1:]
        robust[name] = float(1 - np.mean(fell))
        k = int(np.argmax(fell)) if fell.any() else worst_draw(peak, m["settling_s"][1:])
        worst[name] = {"draw": k, "fell": bool(fell[k]), "peak_tilt_rad": float(peak[k]),
                       "settling_s": _finite(m["settling_s"][k + 1]),
                       "params": {label: float(values[k]) for label, values in drawn.items()}}
    return {"rows": rows, "stays_up": robust, "worst": worst}


def worst_draw(peak_tilt: np.ndarray, settling_s: np.ndarray, rel: float = 1e-6) -> int:
    """The draw with the largest peak tilt; among draws within `rel` of it (a law that never
    leans past the initial tilt peaks at it in every draw), the one that settles last."""
    peak_tilt, settling_s = np.asarray(peak_tilt), np.asarray(settling_s)
    near = peak_tilt >= np.max(peak_tilt) * (1 - rel)
    return int(np.argmax(np.where(near, np.nan_to_num(settling_s, nan=np.inf), -np.inf)))


def _finite(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def markdown_table(rows: dict[str, dict[str, float]], robust: dict[str, float] | None = None) -> str:
    """The comparison as a Markdown table (robustness as a last column when given)."""
    cols = list(COLUMNS) + (["stays_up"] if robust else [])
    head = "| controller | " + " | ".join(f"{c} [{COLUMNS.get(c, '-')}]" for c in cols) + " |"
    lines = [head, "|" + "---|" * (len(cols) + 1)]
    for name, r in rows.items():
        values = [r[c] for c in COLUMNS] + ([robust[name]] if robust else [])
        lines.append(f"| {name} | " + " | ".join(f"{v:.3g}" for v in values) + " |")
    return "\n".join(lines)


def study(params, controllers: dict, n_draws: int, *, seed: int = 0, spread=RELATIVE_SPREAD, tilt: float = 0.1,
          t1: float = 10.0, n_samples: int = 1001, options=OPTIONS, progress=None) -> dict:
    """`ensemble_summary` over `n_draws` of `relative_varies(params, spread)`, with the settings it ran."""
    draws, drawn = draw_params(params, relative_varies(params, spread), n_draws, seed=seed)
    result = ensemble_summary(params, draws, drawn, controllers, tilt=tilt, t1=t1, n_samples=n_samples,
                              options=options, progress=progress)
    result["settings"] = {"n_modes": params.n_modes, "n_draws": n_draws, "seed": seed, "tilt_rad": tilt, "t1_s": t1,
                          "n_samples": n_samples, "spread_percent": {k: 100 * v for k, v in spread.items()},
                          "solver": options.describe()}
    return result


if __name__ == "__main__":  # python -m experiments.control_compare: n = 1, from 0.1 rad, 10 s, 64 draws
    p = tj.Params.paper(1)
    res = study(p, default_controllers(p), 64, progress=lambda name: print(name, flush=True))
    print(markdown_table(res["rows"], res["stays_up"]))
    for name, w in res["worst"].items():
        print(name, w)
