"""Decay of every beam mode with and without the patch loop, from the closed-loop eigenvalues.

The balancing LQR on the motors alone against the joint LQR on motors and patches
(`twfbip_jax.control.lqr.lqr_controller`), both on the linearisation about upright rest
(`control.linear_model`). Each oscillatory eigenvalue pair above `MIN_HZ` is a beam mode
(the base modes are far slower); its decay rate is `-Re(lambda)` and its decay time
`1 / rate` (the time for the mode's amplitude to fall by e). The pairs are matched
between the two designs by frequency order. Both designs use the same `LQRWeights`: only
the patches differ. The patch effort of a design is the peak patch voltage of its linear
closed loop from a 1 mm tip deflection of beam 1 in one bending order (`peak_patch_voltage`):
a design whose damping asks more than the 100 V limit would lose it to saturation.

Run: `python -m experiments.beam_damping` (prints the Markdown tables for n = 1 and 2 at the
default weights, and for n = 2 at `control.BEAM_DAMPING_WEIGHTS`, the second modes too).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

import twfbip_jax as tj
from twfbip_jax.control.lqr import BEAM_DAMPING_WEIGHTS, LQRWeights, closed_loop_matrix, linear_model, lqr_controller
from twfbip_jax.structure.coordinates import coordinate_names
from twfbip_jax.inputs.policies import INPUTS, LinearFeedback

MIN_HZ = 3.0  # oscillatory eigenvalues above this are beam modes (the robot's base modes are below 1 Hz)
TIP_M = 1e-3  # m: the tip deflection of the patch-effort check
TIP_PER_MODAL = 2.0  # |W_i(L)| = 2: a modal coordinate q moves the tip by 2 q (docs/model.md)


def beam_modes(eigenvalues) -> list[tuple[float, float]]:
    """`(frequency [Hz], decay rate [1/s])` of each oscillatory pair above `MIN_HZ`, by frequency."""
    eig = np.asarray(eigenvalues)
    upper = eig[eig.imag > 2 * np.pi * MIN_HZ]
    return sorted((float(abs(z.imag) / (2 * np.pi)), float(-z.real)) for z in upper)


def peak_patch_voltage(A, B, policy: LinearFeedback, state: int, amplitude: float, *, t1: float = 1.0,
                       dt: float = 2e-4) -> float:
    """Peak `|V_j|` [V] of the linear closed loop `A - B K` over `[0, t1]` from `state` = `amplitude`
    (no saturation; exact steps of `expm((A - B K) dt)`, `dt` well below the 43 Hz period)."""
    step = scipy.linalg.expm(closed_loop_matrix(A, B, policy) * dt)
    K_piezo = np.asarray(policy.gain)[:2]
    x = np.zeros(step.shape[0])
    x[state] = amplitude
    peak = 0.0
    for _ in range(int(round(t1 / dt)) + 1):
        peak = max(peak, float(np.max(np.abs(K_piezo @ x))))
        x = step @ x
    return peak


def patch_effort(params, weights: LQRWeights = LQRWeights(), linear=None) -> list[float]:
    """Per bending order `i`: `peak_patch_voltage` of the joint LQR from `q1_i` = a 1 mm tip of beam 1."""
    A, B = linear_model(params, INPUTS) if linear is None else linear
    policy = lqr_controller(params, weights, with_piezo=True, linear=(A, B))
    names = coordinate_names(params.n_modes)
    return [peak_patch_voltage(A, B, policy, names.index(f"q1_{i + 1}"), TIP_M / TIP_PER_MODAL)
            for i in range(params.n_modes)]


def damping_table(params, weights: LQRWeights = LQRWeights(), linear=None) -> list[dict]:
    """Per beam mode: frequency and decay rate without the patch loop (motors-only LQR) and with it
    (the joint LQR), both at `weights`; `linear` a precomputed `linear_model(params, INPUTS)`."""
    A, B = linear_model(params, INPUTS) if linear is None else linear
    with_piezo = lqr_controller(params, weights, with_piezo=True, linear=(A, B))
    motors = lqr_controller(params, weights, linear=(A, B))
    without = LinearFeedback(np.vstack([np.zeros((2, motors.gain.shape[1])), motors.gain]), inputs=INPUTS,
                             limits=with_piezo.limits)
    off = beam_modes(np.linalg.eigvals(closed_loop_matrix(A, B, without)))
    on = beam_modes(np.linalg.eigvals(closed_loop_matrix(A, B, with_piezo)))
    return [{"mode": k + 1, "freq_off_hz": f0, "rate_off": r0, "freq_on_hz": f1, "rate_on": r1, "ratio": r1 / r0}
            for k, ((f0, r0), (f1, r1)) in enumerate(zip(off, on))]


def markdown(rows: list[dict]) -> str:
    lines = ["| mode | f without [Hz] | decay rate without [1/s] | decay time without [s] | "
             "f with [Hz] | decay rate with [1/s] | decay time with [s] | faster by |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['mode']} | {r['freq_off_hz']:.2f} | {r['rate_off']:.3g} | {1 / r['rate_off']:.3g} | "
                     f"{r['freq_on_hz']:.2f} | {r['rate_on']:.3g} | {1 / r['rate_on']:.3g} | {r['ratio']:.2f}x |")
    return "\n".join(lines)


if __name__ == "__main__":
    for n in (1, 2):
        params = tj.Params.paper(n)
        linear = linear_model(params, INPUTS)
        designs = [("default weights", LQRWeights())] + ([("BEAM_DAMPING_WEIGHTS", BEAM_DAMPING_WEIGHTS)] if n == 2 else [])
        for label, weights in designs:
            print(f"\nn = {n} bending modes per beam, {label} {weights}:\n")
            print(markdown(damping_table(params, weights, linear)))
            volts = ", ".join(f"order {i + 1}: {v:.3g} V" for i, v in enumerate(patch_effort(params, weights, linear)))
            print(f"\npeak patch voltage from a 1 mm tip deflection of beam 1 (linear closed loop): {volts}")
