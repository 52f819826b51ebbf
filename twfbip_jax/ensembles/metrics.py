"""Scalar summaries of one run, for ensembles: what a Monte Carlo study tabulates per draw.

Pure `jnp` functions of a `Simulation` (and its `Params`), so they run inside the
compiled, vmapped ensemble and only these few numbers leave the device. Samples
after a fall (`valid` False) are left out.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

import dataclasses

from twfbip_jax.analysis.linearize import CLAMPED, natural_frequencies_hz
from twfbip_jax.physics.params import Params
from twfbip_jax.structure.model import Model
from twfbip_jax.structure.rigs import Planar

#: The output each metric follows: a rig that holds that output at zero has no such metric.
METRIC_OUTPUT = {"final_X_m": "X", "max_tilt_rad": "theta1", "final_heading_rad": "phi", "fell": "theta1",
                 "t_fall_s": "theta1"}

#: name: (unit, description)
METRICS = {
    "final_X_m": ("m", "X at the last valid sample"),
    "max_tilt_rad": ("rad", "largest |theta_j| over the run"),
    "final_heading_rad": ("rad", "heading phi at the last valid sample"),
    "fell": ("-", "1 when a tilt reached the tilt limit, else 0"),
    "t_fall_s": ("s", "time of the fall (inf when it did not fall)"),
    "first_beam_hz": ("Hz", "lowest in-phase (both beams alike) bending frequency of the run's rig about upright rest"),
    "tip_rms_m": ("m", "RMS tip deflection over both beams and the valid samples"),
}


def _last_valid(values: Float[Array, " K"], valid) -> Float[Array, ""]:
    k = jnp.maximum(jnp.sum(valid) - 1, 0)
    return values[k]


def applies(metric: str, rig) -> bool:
    """Whether `metric` means something on `rig` (the clamped rig neither travels, tilts nor falls)."""
    return METRIC_OUTPUT.get(metric) not in rig.zero_outputs


def first_beam_hz(params: Params, model: Model = CLAMPED) -> Float[Array, ""]:
    """The lowest in-phase bending frequency of `model`'s rig about upright rest [Hz].

    On the robot that is the mode with both sides alike (the planar rig's, the one a
    symmetric drive excites: 7.80 Hz at the paper's values, beside the anti-phase
    7.77 Hz); the clamped rig's beams are alike (7.01 Hz). Unstable (NaN) and rigid
    (zero) modes are skipped.
    """
    if model.rig.nonholonomic:
        model = dataclasses.replace(model, rig=Planar())
    f = natural_frequencies_hz(params, model)
    oscillating = f > 1e-4 * jnp.nanmax(f)  # False for NaN (unstable) and the round-off of rigid modes
    return jnp.min(jnp.where(oscillating, f, jnp.inf))


def run_metrics(sim, params: Params, model: Model = CLAMPED) -> dict[str, Float[Array, ""]]:
    """The `METRICS` of one run of `model` (arrays of shape `()`; vmap for a batch)."""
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
        "first_beam_hz": first_beam_hz(params, model),
        "tip_rms_m": jnp.sqrt(jnp.sum(tip**2) / (2 * n_valid)),
    }
