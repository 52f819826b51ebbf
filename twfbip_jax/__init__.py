"""twfbip-jax: a differentiable, batched simulator of the two-wheeled two-flexible-beam robot."""

import jax as _jax

# Beam deflections are tens of micrometres on metres of travel: float32 loses them.
_jax.config.update("jax_enable_x64", True)

from .basis import AbstractBasis, UniformBasis, get_basis, uniform_beta_L
from .coordinates import coordinate_names, state_names
from .dynamics import Model, System, accelerations, lagrangian, total_energy, vector_field
from .integrals import ModalIntegrals, modal_integrals
from .params import ParameterError, Params, stack_params, beam_EI, beam_mu, patch_EI, patch_gamma, patch_mu, uniform_cantilever_hz
from .policies import AbstractPolicy, GivenVoltages, LinearFeedback, NoMotor, PaperLaw
from .rigs import AbstractRig, Clamped, Planar, Robot, get_rig
from .signals import AbstractSignal, LinearChirp, LogChirp, Sampled, Step, SumSignal, Zero
from .simulate import SOLVERS, Simulation, SimulationError, initial_state, simulate, simulate_batch

from .scenarios import SCENARIOS, Scenario, get_scenario

__all__ = [name for name in dir() if not name.startswith("_")]
from .linearize import linearize, modal_pencil, natural_frequencies, natural_frequencies_hz

__all__ = [name for name in dir() if not name.startswith("_")]
