"""Decay of every beam mode with and without the patch loop, from the closed-loop eigenvalues.

The balancing LQR on the motors alone against the joint LQR on motors and patches
(`twfbip_jax.control.lqr_controller`), both on the linearisation about upright rest
(`control.linear_model`). Each oscillatory eigenvalue pair above `MIN_HZ` is a beam mode
(the base modes are far slower); its decay rate is `-Re(lambda)` and its decay time
`1 / rate` (the time for the mode's amplitude to fall by e). The pairs are matched
between the two designs by frequency order.

Run: `python -m experiments.beam_damping` (prints the Markdown tables for n = 1 and 2).
"""

from __future__ import annotations

import numpy as np

import twfbip_jax as tj
from twfbip_jax.control import closed_loop_matrix, linear_model, lqr_controller
from twfbip_jax.policies import INPUTS, LinearFeedback

MIN_HZ = 3.0  # oscillatory eigenvalues above this are beam modes (the robot's base modes are below 1 Hz)


def beam_modes(eigenvalues) -> list[tuple[float, float]]:
    """`(frequency [Hz], decay rate [1/s])` of each oscillatory pair above `MIN_HZ`, by frequency."""
    eig = np.asarray(eigenvalues)
    upper = eig[eig.imag > 2 * np.pi * MIN_HZ]
    return sorted((float(abs(z.imag) / (2 * np.pi)), float(-z.real)) for z in upper)


def damping_table(params) -> list[dict]:
    """Per beam mode: frequency and decay rate without the patch loop (motors-only LQR) and with it."""
    A, B = linear_model(params, INPUTS)
    with_piezo = lqr_controller(params, with_piezo=True, linear=(A, B))
    motors = lqr_controller(params, linear=(A, B))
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
        print(f"\nn = {n} bending modes per beam:\n")
        print(markdown(damping_table(tj.Params.paper(n))))
