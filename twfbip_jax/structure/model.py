"""What is simulated: the rig, the modal basis and the modelling switches, as one object.

`Model` is static structure (a change recompiles); it holds objects, not names.
How the equations of motion are evaluated is not a switch: one fast path
(`eom.dynamics`), tested against the autodiff-of-L reference.
The names a command line offers are resolved once, by `Model.from_names` and the
registries `RIGS` and `BASES`.
"""

from __future__ import annotations

import equinox as eqx

from twfbip_jax.physics.basis import AbstractBasis, UniformBasis
from twfbip_jax.physics.basis.stepped import SteppedBasis
from twfbip_jax.structure.rigs import AbstractRig, Clamped, Planar, Robot

RIGS: dict[str, type[AbstractRig]] = {"robot": Robot, "clamped": Clamped, "planar": Planar}
BASES: dict[str, type[AbstractBasis]] = {"uniform": UniformBasis, "stepped": SteppedBasis}


class ModelError(ValueError):
    """An unknown rig or basis; the message lists the valid ones."""


def _lookup(registry: dict, name: str, what: str):
    try:
        return registry[name]()
    except KeyError:
        raise ModelError(f"unknown {what} {name!r}; expected one of {', '.join(registry)}") from None


class Model(eqx.Module):
    """The static structure of a simulation.

    rig: which coordinates move (`rigs.py`). basis: the beams' mode shapes
    (`basis/`). motor_reaction: the motor stator's reaction torque acts on the base
    (docs/model.md). self_weight_stiffness: the geometric stiffness of each beam's
    own weight along its axis (docs/basis.md).
    """

    rig: AbstractRig = eqx.field(static=True, default_factory=Robot)
    basis: AbstractBasis = eqx.field(static=True, default_factory=UniformBasis)
    motor_reaction: bool = eqx.field(static=True, default=False)
    self_weight_stiffness: bool = eqx.field(static=True, default=False)

    def __check_init__(self):
        if not isinstance(self.rig, AbstractRig):
            raise ModelError(f"rig must be a rig instance (Robot(), Clamped(), Planar()), got {self.rig!r}")
        if not isinstance(self.basis, AbstractBasis):
            raise ModelError(f"basis must be a basis instance (UniformBasis(), SteppedBasis()), got {self.basis!r}")

    @classmethod
    def from_names(cls, rig: str = "robot", basis: str = "uniform", **switches) -> "Model":
        """The model with the rig and basis given by name: for command lines and config files."""
        return cls(rig=_lookup(RIGS, rig, "rig"), basis=_lookup(BASES, basis, "basis"), **switches)

    @property
    def basis_name(self) -> str:
        return next((k for k, v in BASES.items() if type(self.basis) is v), type(self.basis).__name__)
