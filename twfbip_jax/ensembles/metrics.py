"""Scalar summaries of one run, for ensembles: what a Monte Carlo study tabulates per draw.

Pure `jnp` functions of a `Simulation` (and its `Params`), so they run inside the
compiled, vmapped ensemble and only these few numbers leave the device. Samples
after a fall (`valid` False) are left out.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from twfbip_jax.analysis.linearize import CLAMPED, natural_frequencies_hz
from twfbip_jax.physics.params import Params

#: name: (unit, description)
METRICS = {
    "final_X_m": ("m", "X at the last valid sample"),
    "max_tilt_rad": ("rad", "largest |theta_j| over the run"),
    "final_heading_rad": ("rad", "heading phi at the last valid sample"),
    "fell": ("-", "1 when a tilt reached the tilt limit, else 0"),
    "t_fall_s": ("s", "time of the fall (inf when it did not fall)"),
    "first_beam_hz": ("Hz", "first clamped-beam natural frequency of the draw"),
    "tip_rms_m": ("m", "RMS tip deflection over both beams and the valid samples"),
}


def _last_valid(values: Float[Array, " K"], valid) -> Float[Array, ""]:
    k = jnp.maximum(jnp.sum(valid) - 1, 0)
    return values[k]


def run_metrics(sim, params: Params) -> dict[str, Float[Array, ""]]:
    """The `METRICS` of one run (arrays of shape `()`; vmap for a batch)."""
    valid = sim.valid
    tilt = jnp.where(valid[:, None], jnp.abs(sim.q[:, 3:5]), 0.0)
    tip = jnp.where(valid[:, None], sim.tip_deflection, 0.0)
    n_valid = jnp.maximum(jnp.sum(valid), 1)
    return {
        "final_X_m": _last_valid(sim.q[:, 0], valid),
        "max_tilt_rad": jnp.max(tilt),
        "final_heading_rad": _last_valid(sim.q[:, 2], valid),
        "fell": sim.fell.astype(float),
        "t_fall_s": sim.t_fall,
        "first_beam_hz": natural_frequencies_hz(params, CLAMPED)[0],
        "tip_rms_m": jnp.sqrt(jnp.sum(tip**2) / (2 * n_valid)),
    }
