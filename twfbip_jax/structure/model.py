"""What is simulated: the rig, the modal basis and the modelling switches, as one object.

`Model` is static structure (a change recompiles); it holds objects, not names.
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
# How `dynamics.accelerations` gets `M` (and the velocity terms) and solves with it.
MASS_MATRICES = ("body_frame", "blocks", "autodiff")
LINEAR_SOLVES = ("elimination", "lapack", "unrolled", "loop")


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
    own weight along its axis (docs/basis.md). mass_matrix: "body_frame" (default)
    writes `M` entry by entry in the heading frame, "blocks" builds it from the kinetic
    energy's blocks, "autodiff" by `jacfwd(grad L)` (the reference). linear_solve:
    "elimination" (default) solves the robot's KKT system by block elimination in the
    heading frame (`constrained_solve`; on other rigs or terms it falls back on "loop");
    "lapack" (`jax.scipy.linalg.cho_factor`), "unrolled" or "loop" factor `M` (`small_linalg`,
    pure XLA: what `simulate_ensemble` uses on several devices in place of "lapack", whose
    batched call deadlocks there).
    """

    rig: AbstractRig = eqx.field(static=True, default_factory=Robot)
    basis: AbstractBasis = eqx.field(static=True, default_factory=UniformBasis)
    motor_reaction: bool = eqx.field(static=True, default=False)
    self_weight_stiffness: bool = eqx.field(static=True, default=False)
    mass_matrix: str = eqx.field(static=True, default="body_frame")
    linear_solve: str = eqx.field(static=True, default="elimination")

    def __check_init__(self):
        if self.mass_matrix not in MASS_MATRICES:
            raise ModelError(f"mass_matrix must be one of {', '.join(MASS_MATRICES)}, got {self.mass_matrix!r}")
        if self.linear_solve not in LINEAR_SOLVES:
            raise ModelError(f"linear_solve must be one of {', '.join(LINEAR_SOLVES)}, got {self.linear_solve!r}")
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
