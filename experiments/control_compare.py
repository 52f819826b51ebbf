"""Controllers compared from one tilted start: the paper's law, the LQR (motors; motors and
patches) and a gradient-tuned gain, by settling time, peak tilt, peak voltages, tip RMS and
motor energy; and their robustness, the fraction of parameter draws that stay up.

Every controller is a policy (`twfbip_jax.policies`); the table is numbers from one
`simulate` per controller, the robustness one `simulate_ensemble` per controller with a
`reduce` that keeps only whether the draw fell.
"""

from __future__ import annotations

import numpy as np

import twfbip_jax as tj
from twfbip_jax.control import lqr_controller
from twfbip_jax.metrics import run_metrics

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


def run_summary(sim, params) -> dict[str, float]:
    """The `COLUMNS` of one run (host numpy; samples after a fall left out)."""
    valid = np.asarray(sim.valid)
    t = np.asarray(sim.t)[valid]
    tilt = np.max(np.abs(np.asarray(sim.q)[valid, 3:5]), axis=1)
    outside = np.nonzero(tilt > SETTLED_FRACTION * tilt[0])[0]
    fell = bool(sim.fell)
    power = np.sum(np.asarray(sim.motor_voltage * sim.motor_current)[valid], axis=1)
    return {
        "settling_s": np.nan if fell else (float(t[min(outside[-1] + 1, t.size - 1)]) if outside.size else 0.0),
        "peak_tilt_rad": float(np.max(tilt)),
        "peak_motor_V": float(np.max(np.abs(np.asarray(sim.motor_voltage)[valid]))),
        "peak_piezo_V": float(np.max(np.abs(np.asarray(sim.piezo_voltage)[valid]))),
        "tip_rms_m": float(run_metrics(sim, params)["tip_rms_m"]),
        "motor_energy_J": float(np.sum((power[1:] + power[:-1]) / 2 * np.diff(t))),
        "fell": float(fell),
    }


def default_controllers(params, tuned=None) -> dict:
    """The paper's law, the LQR on the motors, the LQR on motors and patches, and `tuned` if given."""
    out = {"paper law": tj.PaperLaw(), "LQR (motors)": lqr_controller(params),
           "LQR (motors + patches)": lqr_controller(params, with_piezo=True)}
    if tuned is not None:
        out["gradient-tuned"] = tuned
    return out


def compare(params, controllers: dict, *, tilt: float = 0.1, t1: float = 10.0, n_samples: int = 1001,
            options=tj.SolverOptions(rtol=1e-7, atol=1e-9)) -> dict[str, dict[str, float]]:
    """`run_summary` per controller from `theta1 = theta2 = tilt`."""
    y0 = {"theta1": tilt, "theta2": tilt}
    return {name: run_summary(tj.simulate(params, None, policy, t1=t1, n_samples=n_samples, y0=y0, options=options,
                                          check=False), params)
            for name, policy in controllers.items()}


def robustness(draws, controllers: dict, *, tilt: float = 0.1, t1: float = 10.0,
               options=tj.SolverOptions(rtol=1e-7, atol=1e-9)) -> dict[str, float]:
    """Fraction of the stacked parameter `draws` that stay up for `t1` from `tilt`, per controller."""
    y0 = {"theta1": tilt, "theta2": tilt}
    fell = lambda sim, p: sim.fell
    return {name: float(1 - np.mean(np.asarray(tj.simulate_ensemble(
        draws, None, policy, t1=t1, n_samples=2, options=options, y0=y0, reduce=fell, progress=False))))
        for name, policy in controllers.items()}


def markdown_table(rows: dict[str, dict[str, float]], robust: dict[str, float] | None = None) -> str:
    """The comparison as a Markdown table (robustness as a last column when given)."""
    cols = list(COLUMNS) + (["stays_up"] if robust else [])
    head = "| controller | " + " | ".join(f"{c} [{COLUMNS.get(c, '-')}]" for c in cols) + " |"
    lines = [head, "|" + "---|" * (len(cols) + 1)]
    for name, r in rows.items():
        values = [r[c] for c in COLUMNS] + ([robust[name]] if robust else [])
        lines.append(f"| {name} | " + " | ".join(f"{v:.3g}" for v in values) + " |")
    return "\n".join(lines)


if __name__ == "__main__":  # python -m experiments.control_compare: n = 1, from 0.1 rad, 10 s
    from twfbip_jax.distributions import LogNormal, Vary, draw_params

    p = tj.Params.paper(1)
    controllers = default_controllers(p)
    rows = compare(p, controllers)
    draws, _ = draw_params(p, [Vary("K_t", None, LogNormal(0.02, 1.2)), Vary("R_a", None, LogNormal(5.0, 1.2))], 8)
    print(markdown_table(rows, robustness(draws, controllers)))
