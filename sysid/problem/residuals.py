"""Residuals of a fit: simulated minus measured outputs, weighted, masked and stacked.

Each output column of each log is divided by its noise standard deviation
(`sysid.problem.noise`: given, or estimated from the residuals), so that the cost is the
negative log-likelihood of independent Gaussian noise, up to constants, and
metres, radians and amperes weigh by how well they are measured, not by how much
they move. Missing samples (NaN in the log) contribute exactly zero, with zero
derivative. Several experiments stack into one vector. A simulated sample that
is not finite (the solver failed, or the simulated robot fell where the real one
did not) gives the residual `FAILED_RESIDUAL` spreads of its output (in units of
the noise), so the optimiser sees a bad point and steps back.

The simulated outputs pass through the log's measurement model
(`sysid.problem.measurement`: gain, offset, delay, drift, fixed or free) before they
are compared, so "simulated" below means what the sensor would have logged. A
robust loss (`sysid.problem.robust`) multiplies each residual by the square root of
its weight, recomputed between solves (iteratively reweighted least squares).

`Problem` is a pytree: the data, inputs and parameter values are runtime arrays,
while the rig, options, output names and free-element names are static, so one
compiled residual/Jacobian serves every log of the same shape and new noise.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from twfbip_jax.structure.model import Model
from twfbip_jax.integration.options import SolverOptions
from twfbip_jax.structure.outputs import fields_for, output_columns
from twfbip_jax.physics.params import Params
from twfbip_jax.integration.simulate import simulate

from twfbip_jax.inputs.signals import Sampled

from sysid.problem.experiment import Experiment, ExperimentError
from sysid.problem.free import FreeParameters
from sysid.problem.grid import FORWARD, fit_options
from sysid.problem.measurement import Measurement, split_name
from sysid.problem.noise import first_guess

FAILED_RESIDUAL = 1e3  # in units of the output's spread


def output_spreads(experiments: Sequence[Experiment]) -> dict[str, float]:
    """Standard deviation of each output over all logs' measured samples (1 if flat)."""
    pooled: dict[str, list[np.ndarray]] = {}
    for exp in experiments:
        for name, v in exp.log.outputs.items():
            pooled.setdefault(name, []).append(v[np.isfinite(v)])
    spreads = {}
    for name, parts in pooled.items():
        v = np.concatenate(parts)
        s = float(np.std(v))
        # A constant measured output (e.g. a current that stays at 0 A) cannot set a
        # scale of its own: fall back to its size, then to 1 in its SI unit.
        spreads[name] = s if s > 0 else (float(np.max(np.abs(v))) or 1.0)
    return spreads


class ExperimentData(eqx.Module):
    """One experiment in runtime arrays: what its residual needs."""

    model: Model = eqx.field(static=True)
    outputs: tuple[str, ...] = eqx.field(static=True)
    options: SolverOptions  # its fixed step times are runtime arrays
    params: Params
    piezo: Sampled
    motor: eqx.Module
    ts: Float[Array, " K"]
    y0: Float[Array, " S"]
    state_matrix: Float[Array, "p S"]
    measured: Float[Array, "K m"]
    mask: Bool[Array, "K m"]
    scale: Float[Array, " m"]
    failed: Float[Array, " m"]
    measurement: Measurement
    #: Free measurement terms acting on this log: (index in z, term, output column index).
    measurement_terms: tuple[tuple[int, str, int], ...] = eqx.field(static=True)
    #: Whether the measurement model acts at all (an ideal sensor on every column skips it).
    observed: bool = eqx.field(static=True)
    #: Square roots of the robust loss's weights (ones: least squares).
    root_weight: Float[Array, "K m"]

    @classmethod
    def build(
        cls, experiment: Experiment, free: FreeParameters, k: int, spreads: dict[str, float], sigmas: dict[str, float],
    ) -> "ExperimentData":
        log = experiment.log
        names = log.output_names
        measured = np.stack([log.outputs[n] for n in names], axis=1)
        mask = np.isfinite(measured)
        scale = np.array([sigmas[n] for n in names])
        terms = tuple(
            (i, split_name(e.name)[0], names.index(split_name(e.name)[1]))
            for i, e in enumerate(free.elements)
            if e.is_measurement and e.applies_to(k) and split_name(e.name)[1] in names
        )
        return cls(
            model=experiment.model, outputs=names, options=fit_options(experiment),
            params=experiment.params, piezo=experiment.piezo(), motor=experiment.motor_policy(),
            ts=jnp.asarray(experiment.times), y0=jnp.asarray(experiment.initial_state()),
            state_matrix=jnp.asarray(free.state_matrix(experiment, k)),
            # Missing samples hold 0 so that no NaN enters the arithmetic at all.
            measured=jnp.asarray(np.where(mask, measured, 0.0)), mask=jnp.asarray(mask),
            scale=jnp.asarray(scale), failed=jnp.asarray(FAILED_RESIDUAL * np.array([spreads[n] for n in names]) / scale),
            measurement=Measurement.build(names, experiment.measurement), measurement_terms=terms,
            observed=bool(terms or experiment.measurement), root_weight=jnp.ones(measured.shape),
        )

    def sensors(self, values) -> Measurement:
        """The measurement model at the free values `values`."""
        m = self.measurement
        for i, term, j in self.measurement_terms:
            m = m.set(term, j, values[i])
        return m

    def simulate_outputs(
        self, free: FreeParameters, values, adjoint: diffrax.AbstractAdjoint = FORWARD,
    ) -> Float[Array, "K m"]:
        params = free.params(self.params, values)
        state_values = jnp.where(jnp.any(self.state_matrix != 0, axis=1), values, 0.0)
        y0 = self.y0 + self.state_matrix.T @ state_values
        options = dataclasses.replace(self.options, adjoint=adjoint)
        # A digital controller (a gains file's) closes the loop in the same solve.
        sim = simulate(params, self.piezo, self.motor, model=self.model, options=options, ts=self.ts, y0=y0,
                       check=False, fields=fields_for(self.outputs))
        y = output_columns(sim, self.outputs)
        return self.sensors(values)(self.ts, y) if self.observed else y

    def residuals(self, simulated: Float[Array, "K m"]) -> Float[Array, "K m"]:
        r = self.root_weight * (simulated - self.measured) / self.scale
        r = jnp.where(jnp.isfinite(simulated), r, self.failed)
        return jnp.where(self.mask, r, 0.0)


class Problem(eqx.Module):
    """A fit: the free parameters and the experiments they are shared by."""

    free: FreeParameters
    experiments: tuple[ExperimentData, ...]

    @classmethod
    def build(
        cls, experiments: Sequence[Experiment], free: FreeParameters, sigmas: Sequence[dict[str, float]] | None = None,
    ) -> "Problem":
        """The fit of `experiments`; `sigmas`: each log's output noise `{name: sigma}`
        (default `noise.first_guess`: the given ones, else robust guesses)."""
        informative = [
            name for exp in experiments for name, v in exp.log.outputs.items() if np.ptp(v[np.isfinite(v)]) > 0
        ]
        if not informative:
            names = sorted({name for exp in experiments for name in exp.log.outputs})
            raise ExperimentError(
                f"every output column ({', '.join(names)}) is constant over all logs: the data hold no "
                "information to fit; check the logs"
            )
        spreads = output_spreads(experiments)
        sigmas = [first_guess(e) for e in experiments] if sigmas is None else sigmas
        data = tuple(ExperimentData.build(e, free, k, spreads, s) for k, (e, s) in enumerate(zip(experiments, sigmas)))
        return cls(free=free, experiments=data)

    def with_sigmas(self, sigmas: Sequence[Float[np.ndarray, " m"]]) -> "Problem":
        """The same fit with other noise standard deviations (same compiled solver)."""
        # On the host: eagerly on the device each product is a program to compile on a first run.
        spreads = [np.asarray(d.failed) * np.asarray(d.scale) for d in self.experiments]
        new = [np.asarray(s, dtype=float) for s in sigmas]
        return eqx.tree_at(
            lambda p: [x for d in p.experiments for x in (d.scale, d.failed)], self,
            [jnp.asarray(x) for s, f in zip(new, spreads) for x in (s, f / s)],
        )

    def with_weights(self, weights: Sequence[Float[np.ndarray, "K m"]]) -> "Problem":
        """The same fit with other robust-loss weights per sample (same compiled solver)."""
        return eqx.tree_at(lambda p: [d.root_weight for d in p.experiments], self,
                           [jnp.sqrt(jnp.asarray(w, dtype=float)) for w in weights])

    def failed(self, simulated: Sequence[Float[np.ndarray, "K m"]]) -> bool:
        """Whether a measured sample was not simulated (the solver failed or the robot fell)."""
        return any(not np.all(np.isfinite(np.asarray(s)[np.asarray(d.mask)])) for d, s in zip(self.experiments, simulated))

    @property
    def n_samples(self) -> int:
        """Measured (unmasked) samples over all outputs and logs."""
        return int(sum(np.sum(np.asarray(d.mask)) for d in self.experiments))

    def simulate_outputs(
        self, z: Float[Array, " p"], adjoint: diffrax.AbstractAdjoint = FORWARD,
    ) -> list[Float[Array, "K m"]]:
        values = self.free.values(z)
        return [d.simulate_outputs(self.free, values, adjoint) for d in self.experiments]

    def residuals(self, z: Float[Array, " p"], adjoint: diffrax.AbstractAdjoint = FORWARD) -> Float[Array, " M"]:
        """The stacked residual vector; `adjoint`: the ODE solver's differentiation, forward mode
        (`diffrax.ForwardMode()`) for Jacobians, reverse (`diffrax.RecursiveCheckpointAdjoint()`)
        for gradients."""
        sims = self.simulate_outputs(z, adjoint)
        return jnp.concatenate([d.residuals(s).reshape(-1) for d, s in zip(self.experiments, sims)])


def residuals_and_jacobian(
    z: Float[Array, " p"], problem: Problem
) -> tuple[Float[Array, " M"], Float[Array, "M p"], list[Float[Array, "K m"]]]:
    """Residuals, their Jacobian in `z` (forward mode through the ODE solver) and the
    simulated outputs, from one forward-mode pass."""

    def f(zz):
        sims = problem.simulate_outputs(zz, FORWARD)
        r = jnp.concatenate([d.residuals(s).reshape(-1) for d, s in zip(problem.experiments, sims)])
        return r, (r, sims)

    J, (r, sims) = jax.jacfwd(f, has_aux=True)(z)
    return r, J, sims


residual_jacobian = eqx.filter_jit(residuals_and_jacobian)


@eqx.filter_jit
def residual_vector(z: Float[Array, " p"], problem: Problem) -> Float[Array, " M"]:
    return problem.residuals(z, FORWARD)
