"""Rigs: which coordinates move. One model, with coordinates locked or tied.

A rig embeds its free coordinates `q_r` into the full `2n + 5` vector as
`q = E q_r` (a constant matrix). Locking sets a coordinate to zero (its column is
absent); tying moves two coordinates together (one column with two ones). The
Lagrangian of the rig is the full one restricted to that subspace, and its
generalised forces are `E^T Q`, so all rigs share the same physics code.
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from twfbip_jax.structure.coordinates import coordinate_names, modal_slice, n_coordinates


class AbstractRig(eqx.Module):
    """A choice of free coordinates."""

    name: eqx.AbstractClassVar[str]
    #: True when the no-slip constraint of the wheels is active.
    nonholonomic: eqx.AbstractClassVar[bool]
    #: True when the bases can tilt, so that the run can stop at a fall.
    can_fall: eqx.AbstractClassVar[bool]
    #: Outputs (`outputs.OUTPUTS` names) that are identically zero on this rig: a log
    #: column of them carries no information and is a mistake (wrong rig or column).
    zero_outputs: eqx.AbstractClassVar[tuple[str, ...]]
    #: True when the equations of motion are linear in the state, with constant
    #: coefficients, for every parameter set: the bases do not move, and only the
    #: beams' modal equations remain (`integration.exact` solves them exactly).
    linear: ClassVar[bool] = False

    @abc.abstractmethod
    def embedding(self, n: int) -> np.ndarray:
        """`E`, shape `(2n + 5, n_free)`: full coordinates from the free ones."""

    def free_names(self, n: int) -> list[str]:
        """Names of the free coordinates, in the order of `E`'s columns."""
        names = coordinate_names(n)
        E = self.embedding(n)
        return [names[int(np.argmax(E[:, k]))] for k in range(E.shape[1])]

    def tie_inputs(self, v):
        """Inputs as the rig applies them (the planar rig drives both sides with side 1's)."""
        return v


class Robot(AbstractRig):
    """The full robot: all `2n + 5` coordinates, wheels rolling without side slip."""

    name: ClassVar[str] = "robot"
    nonholonomic: ClassVar[bool] = True
    can_fall: ClassVar[bool] = True
    zero_outputs: ClassVar[tuple[str, ...]] = ()

    def embedding(self, n):
        return np.eye(n_coordinates(n))


class Clamped(AbstractRig):
    """Bases locked (`X = Y = phi = theta_j = 0`): the two beams on a shaker rig."""

    name: ClassVar[str] = "clamped"
    nonholonomic: ClassVar[bool] = False
    can_fall: ClassVar[bool] = False
    linear: ClassVar[bool] = True
    zero_outputs: ClassVar[tuple[str, ...]] = (
        "X", "Y", "phi", "theta1", "theta2", "Fs", "phi_dot", "theta1_dot", "theta2_dot", "enc1", "enc2",
    )

    def embedding(self, n):
        return np.eye(n_coordinates(n))[:, 5:]


class Planar(AbstractRig):
    """One beam, `phi = Y = 0`: the robot's symmetric motion (both sides tied).

    Free coordinates `(X, theta, q_1..q_n)`; side 2 moves as side 1 and takes side 1's
    inputs, so this is the paper's single-beam model carrying the whole robot's
    inertia: it equals the robot run with equal inputs on both sides.
    """

    name: ClassVar[str] = "planar"
    nonholonomic: ClassVar[bool] = False
    can_fall: ClassVar[bool] = True
    zero_outputs: ClassVar[tuple[str, ...]] = ("Y", "phi", "Fs", "phi_dot")

    def embedding(self, n):
        N = n_coordinates(n)
        E = np.zeros((N, n + 2))
        E[0, 0] = 1.0
        E[3, 1] = E[4, 1] = 1.0
        for j in range(2):
            E[modal_slice(j, n), 2:] = np.eye(n)
        return E

    def free_names(self, n):
        return ["X", "theta"] + [f"q_{i}" for i in range(1, n + 1)]

    def tie_inputs(self, v):
        return jnp.stack([v[0], v[0]])
