"""twfbip-jax: a differentiable, batched simulator of the two-wheeled two-flexible-beam robot.

Physics: `kinematics` (positions, energies), `forces`, `basis` (modes), `integrals`.
Numerics: `dynamics` (equations of motion by autodiff), `simulate` (diffrax),
`ensemble` (batches over devices), `linearize`, `spectrum`. Inputs: `signals`,
`policies`, `scenarios`; structure: `params`, `rigs`, `coordinates`.
"""

import jax as _jax

# Beam deflections are tens of micrometres on metres of travel: float32 loses them.
_jax.config.update("jax_enable_x64", True)

from .basis import AbstractBasis, UniformBasis, get_basis, uniform_beta_L
from .control import balancing_controller, lqr_gain
from .coordinates import coordinate_names, state_names
from .dynamics import Model, System, accelerations, lagrangian, total_energy, vector_field
from .ensemble import sample_params, simulate_ensemble
from .integrals import ModalIntegrals, modal_integrals
from .linearize import linearize, modal_pencil, natural_frequencies, natural_frequencies_hz
from .params import (
    ParameterError,
    Params,
    beam_EI,
    beam_mu,
    patch_EI,
    patch_gamma,
    patch_mu,
    read_overrides,
    stack_params,
    uniform_cantilever_hz,
)
from .policies import AbstractPolicy, GivenVoltages, LinearFeedback, NoMotor, PaperLaw
from .rigs import AbstractRig, Clamped, Planar, Robot, get_rig
from .scenarios import SCENARIOS, Scenario, get_scenario
from .signals import AbstractSignal, LinearChirp, LogChirp, Sampled, Step, SumSignal, Zero
from . import spectrum
from .simulate import SOLVERS, Simulation, SimulationError, initial_state, simulate, simulate_batch

__all__ = [name for name in dir() if not name.startswith("_")]
