"""twfbip-jax: a differentiable, batched simulator of the two-wheeled two-flexible-beam robot.

Subpackages, one concept each: `physics` (positions, energies, forces, mode shapes, modal
integrals, sensors, parameters), `structure` (coordinates, rigs, `Model`, states, outputs),
`inputs` (signals, motor policies, scenarios), `eom` (equations of motion by autodiff),
`integration` (`SolverOptions`, `simulate` with diffrax), `analysis` (linearisation,
spectra), `ensembles` (batches over devices), `control` (LQR, tracking, tuning, gains,
digital control, docs/control.md); `files` (atomic writes). The public names are
re-exported here; docs/architecture.md maps the layers.
"""

import jax as _jax

# Beam deflections are tens of micrometres on metres of travel: float32 loses them.
_jax.config.update("jax_enable_x64", True)

from twfbip_jax.analysis import spectrum as spectrum
from twfbip_jax.physics.basis import (
    AbstractBasis as AbstractBasis,
    SteppedBasis as SteppedBasis,
    UniformBasis as UniformBasis,
    uniform_beta_L as uniform_beta_L,
)
from twfbip_jax.control.lqr import (
    LQRWeights as LQRWeights,
    balancing_controller as balancing_controller,
    lqr_controller as lqr_controller,
    lqr_gain as lqr_gain,
)
from twfbip_jax.structure.coordinates import coordinate_names as coordinate_names, state_names as state_names
from twfbip_jax.eom.dynamics import (
    System as System,
    accelerations as accelerations,
    lagrangian as lagrangian,
    total_energy as total_energy,
    vector_field as vector_field,
)
from twfbip_jax.ensembles.ensemble import sample_params as sample_params, simulate_ensemble as simulate_ensemble
from twfbip_jax.physics.integrals import ModalIntegrals as ModalIntegrals, modal_integrals as modal_integrals
from twfbip_jax.analysis.linearize import (
    linearize as linearize,
    modal_pencil as modal_pencil,
    natural_frequencies as natural_frequencies,
    natural_frequencies_hz as natural_frequencies_hz,
)
from twfbip_jax.structure.model import BASES as BASES, RIGS as RIGS, Model as Model, ModelError as ModelError
from twfbip_jax.integration.options import (
    ADJOINTS as ADJOINTS,
    DEFAULT_SOLVER as DEFAULT_SOLVER,
    SOLVERS as SOLVERS,
    OptionsError as OptionsError,
    SolverOptions as SolverOptions,
)
from twfbip_jax.integration.solver_choice import Automatic as Automatic
from twfbip_jax.structure.outputs import (
    INPUT_CHANNELS as INPUT_CHANNELS,
    MEASURED_OUTPUTS as MEASURED_OUTPUTS,
    Output as Output,
    fields_for as fields_for,
    output_columns as output_columns,
    output_table as output_table,
)
from twfbip_jax.physics.params import (
    MAX_MODES as MAX_MODES,
    ParameterError as ParameterError,
    Params as Params,
    beam_EI as beam_EI,
    beam_mu as beam_mu,
    patch_EI as patch_EI,
    patch_mu as patch_mu,
    read_overrides as read_overrides,
    stack_params as stack_params,
    uniform_cantilever_hz as uniform_cantilever_hz,
)
from twfbip_jax.inputs.policies import (
    AbstractPolicy as AbstractPolicy,
    GivenVoltages as GivenVoltages,
    LinearFeedback as LinearFeedback,
    NoMotor as NoMotor,
    PaperLaw as PaperLaw,
)
from twfbip_jax.structure.rigs import AbstractRig as AbstractRig, Clamped as Clamped, Planar as Planar, Robot as Robot
from twfbip_jax.inputs.scenarios import SCENARIOS as SCENARIOS, Scenario as Scenario, get_scenario as get_scenario
from twfbip_jax.inputs.signals import (
    AbstractSignal as AbstractSignal,
    LinearChirp as LinearChirp,
    Ramp as Ramp,
    Sampled as Sampled,
    Step as Step,
    SumSignal as SumSignal,
    Zero as Zero,
)
from twfbip_jax.integration.simulate import (
    OPTIONAL_FIELDS as OPTIONAL_FIELDS,
    Simulation as Simulation,
    SimulationError as SimulationError,
    SolveStatus as SolveStatus,
    initial_state as initial_state,
    simulate as simulate,
    simulate_batch as simulate_batch,
)
from twfbip_jax.integration.xla_flags import use_fast_compile as use_fast_compile
from twfbip_jax.structure.state import StateError as StateError, full_state as full_state, reduce_state as reduce_state
