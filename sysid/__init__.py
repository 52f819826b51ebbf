"""System identification from test logs: measured logs in, parameters with uncertainty out.

    log = load_log("sweep.csv")
    exp = Experiment(log, model=Model(rig=Clamped()))
    free = build_free("zeta,gamma", [exp])
    problem, out, noise = fit_noise(Problem.build([exp], free), [exp], start_points(len(free)), levenberg_marquardt)
    result = summarize(problem, [exp], out, noise_model=True)  # stderr from the noise model's sigmas
    result.write_json("result.json")

The command line is `twfbip fit` (`twfbip_cli.fit`); the log format is in
docs/log_format.md.
"""

from .experiment import FIT_OPTIONS, Experiment, ExperimentError
from .fitted import FittedModel, FittedModelError
from .free import FreeElement, FreeParameterError, FreeParameters, build_free, parse_free
from .adequacy import adequacy
from .grid import GridCheck, check_grid
from .inputs import channel_kinds, step_warnings
from .logs import INPUT_COLUMNS, OUTPUT_COLUMNS, Log, LogError, load_log, write_log
from .noise import NoiseModel, first_guess, fit_noise
from .residuals import Problem, residual_jacobian, residual_vector
from .adam import adam
from .identifiability import Combination, Identifiability, analyse
from twfbip_jax.files import json_safe
from .lm import ForwardJacobian, Status, gauss_newton_distance, levenberg_marquardt
from .multistart import start_points
from .progress import Progress
from .result import FitResult, fit_percent, summarize
from .solution import SolverOutput
from .solvers import SOLVERS, run_solver
from .residual_analysis import ResidualAnalysis, analyse_logs
from .validation import Comparison, compare
from .sidecar import Sidecar, SidecarError, load_sidecar
from .start_state import StartMismatch, start_mismatches

__all__ = [
    "FIT_OPTIONS", "Experiment", "ExperimentError",
    "FreeElement", "FreeParameterError", "FreeParameters", "build_free", "parse_free",
    "adequacy", "GridCheck", "check_grid", "channel_kinds", "step_warnings",
    "NoiseModel", "first_guess", "fit_noise", "Sidecar", "SidecarError", "load_sidecar",
    "INPUT_COLUMNS", "OUTPUT_COLUMNS", "Log", "LogError", "load_log", "write_log",
    "Problem", "residual_jacobian", "residual_vector",
    "Combination", "Identifiability", "analyse", "json_safe",
    "FitResult", "fit_percent", "summarize",
    "SOLVERS", "SolverOutput", "run_solver", "start_points", "Progress",
    "ForwardJacobian", "Status", "gauss_newton_distance", "levenberg_marquardt", "adam",
    "StartMismatch", "start_mismatches",
    "FittedModel", "FittedModelError", "ResidualAnalysis", "analyse_logs", "Comparison", "compare",
]
