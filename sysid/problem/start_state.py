"""Does the fit's initial state agree with the log's first samples?

Single shooting starts every log from a fixed initial state: rest, unless its `y0` says
otherwise or the state is a free value (`y0.theta1`). A balancing log starts wherever the
controller held the robot; fitted from rest, the simulation answers another experiment
and the fit lands on a meaningless minimum (seen: a closed-loop balancing log fitted from
rest gave `K_B` 0.67 against 0.02, "inadequate", instead of failing). The check compares each
logged state output (coordinates and rates, `theta1`, `phi_dot`, ...) whose initial value was
left at its default with a local quadratic fit of the log's first samples, and reports the
ones that differ by more than `TOLERANCE_SIGMAS` noise sigmas (the differenced-MAD estimate
of `sysid.problem.noise`, floored at what the solver resolves).

A state the user gave (the experiment's `y0`) or freed is not checked: it was stated, or is estimated.
The log is read through its sensor chain (`sysid.problem.measurement`): the expected first
sample is `gain * y0 + offset` with the experiment's fixed terms (a delay holds the initial
state, a drift is zero at the first sample), and a column whose offset is free, or whose gain
is free while its initial value is not zero, is not checked: its first sample says nothing
about the state until the fit has estimated that term (an inclinometer's mounting offset
would otherwise read as a tilted start).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Collection

import numpy as np
from jaxtyping import Float

from twfbip_jax.structure.coordinates import state_names

from sysid.problem.experiment import Experiment
from sysid.problem.noise import first_guess
from sysid.data.smoothing import local_quadratic

TOLERANCE_SIGMAS = 5.0
#: Half-width [s] of the one-sided local quadratic fit at the log's start (at least
#: `MIN_SAMPLES` samples): long enough to average the noise, short against the tilt's
#: time constant (0.3 s).
WINDOW_S = 0.01
MIN_SAMPLES = 5


@dataclass(frozen=True)
class StartMismatch:
    """A logged state output whose first samples disagree with the fit's initial value."""

    path: str
    name: str
    logged: float  # local quadratic fit at the first sample [SI]
    initial: float  # the fit's initial value [SI]
    sigma: float  # the output's noise sigma [SI]
    gain: float = 1.0  # the column's fixed sensor gain
    offset: float = 0.0  # the column's fixed sensor offset [SI]

    @property
    def logged_state(self) -> float:
        """The initial value the first samples indicate, through the fixed sensor terms."""
        return (self.logged - self.offset) / self.gain

    def message(self) -> str:
        chain = ("" if (self.gain, self.offset) == (1.0, 0.0) else
                 f", which its fixed sensor terms (gain {self.gain:g}, offset {self.offset:g}) log as "
                 f"{self.gain * self.initial + self.offset:.6g}")
        return (f"{self.path}: the log starts at {self.name} = {self.logged:.6g} (quadratic fit of its first samples; "
                f"noise sigma {self.sigma:.2g}) but the fit's initial state has {self.name} = {self.initial:.6g}{chain}")


def logged_start(t: Float[np.ndarray, " K"], y: Float[np.ndarray, " K"]) -> float:
    """The value at `t[0]` of a least-squares quadratic over the first `WINDOW_S` (finite samples);
    NaN when fewer than 3 are finite."""
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    m = max(MIN_SAMPLES, int(round(WINDOW_S / dt)) + 1)
    return local_quadratic(t, y, 0, m - 1)[0]  # one-sided: the first m samples


def start_mismatches(experiment: Experiment, freed: Float[np.ndarray, " S"] | None = None,
                     free_terms: Collection[str] = ()) -> list[StartMismatch]:
    """The defaulted initial states that the log contradicts (empty when it agrees).

    `freed`: a boolean mask over the full state of the entries the fit estimates;
    `free_terms`: the measurement terms the fit estimates for this log (`"offset.theta1"`).
    """
    names = state_names(experiment.params.n_modes)
    y0 = experiment.initial_state()
    freed = np.zeros(y0.shape, bool) if freed is None else np.asarray(freed, bool)
    sigmas = first_guess(experiment)
    out = []
    for name, y in experiment.log.outputs.items():
        if name not in names or name in experiment.y0:
            continue
        k = names.index(name)
        if freed[k] or f"offset.{name}" in free_terms or (f"gain.{name}" in free_terms and y0[k] != 0.0):
            continue
        gain = float(experiment.measurement.get(f"gain.{name}", 1.0))
        offset = float(experiment.measurement.get(f"offset.{name}", 0.0))
        logged = logged_start(experiment.times, np.asarray(y, float))
        if np.isfinite(logged) and abs(logged - (gain * y0[k] + offset)) > TOLERANCE_SIGMAS * sigmas[name]:
            out.append(StartMismatch(experiment.log.path, name, logged, float(y0[k]), sigmas[name], gain, offset))
    return out
