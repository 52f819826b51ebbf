"""System identification from test logs: measured logs in, parameters with uncertainty out.

    log = load_log("sweep.csv")
    exp = Experiment(log, model=Model(rig=Clamped()))
    free = build_free("zeta,gamma", [exp])
    problem = Problem.build([exp], free)
    result = summarize(problem, [exp], levenberg_marquardt(problem, start_points(len(free))))
    result.write_json("result.json")

The command line is `twfbip fit` (`twfbip_cli.fit`); the log format is in
docs/log_format.md.
"""

from .experiment import FIT_OPTIONS, Experiment, ExperimentError, simulated_outputs
from .fitted import FittedModel, FittedModelError
from .free import FreeElement, FreeParameterError, FreeParameters, build_free, parse_free
from .inputs import LogInput
from .logs import INPUT_COLUMNS, OUTPUT_COLUMNS, Log, LogError, load_log, write_log
from .residuals import Problem, residual_jacobian, residual_vector
from .residual_analysis import ResidualAnalysis, analyse_logs
from .result import FitResult, Identifiability, analyse, fit_percent, summarize
from .solvers import SOLVERS, SolverOutput, adam, levenberg_marquardt, run_solver, start_points
from .validation import Comparison, compare

__all__ = [
    "FIT_OPTIONS", "Experiment", "ExperimentError", "simulated_outputs",
    "FreeElement", "FreeParameterError", "FreeParameters", "build_free", "parse_free",
    "LogInput", "INPUT_COLUMNS", "OUTPUT_COLUMNS", "Log", "LogError", "load_log", "write_log",
    "Problem", "residual_jacobian", "residual_vector",
    "FitResult", "Identifiability", "analyse", "fit_percent", "summarize",
    "SOLVERS", "SolverOutput", "adam", "levenberg_marquardt", "run_solver", "start_points",
    "FittedModel", "FittedModelError", "ResidualAnalysis", "analyse_logs", "Comparison", "compare",
]
