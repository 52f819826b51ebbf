"""System identification from test logs: measured logs in, parameters with uncertainty out.

    result = fit(["sweep.csv"], "zeta,gamma", FitSettings(model=Model(rig=Clamped())))
    result.write_json("result.json")  # what `twfbip fit --out` writes

    log = Log.from_arrays(t=t, inputs={"V1": v1}, outputs={"w1_tip": w1})  # or Log.from_dataframe(df)
    result = fit([log], ["zeta", "gamma[0]"], FitSettings(model=Model(rig=Clamped()), solver=LevenbergMarquardt(max_steps=50)))

The steps inside (`sysid.fitting`): experiments (`Experiment`), free parameters
(`build_free`), the noise-model rounds (`fit_noise`) around a solver
(`levenberg_marquardt`, `adam`), `summarize`.

The command line is `twfbip fit` (`twfbip_cli.fit`); the log format is in
docs/log_format.md.
"""

from sysid.fitting import (
    Adam, FitError, FitSettings, LevenbergMarquardt, ShootingSettings, StartStateError, fit, select_outputs,
)
from sysid.problem.experiment import FIT_OPTIONS, Conditions, Experiment, ExperimentError
from sysid.problem.fitted import FittedModel, FittedModelError
from sysid.problem.free import FreeElement, FreeParameterError, FreeParameters, build_free, parse_free
from sysid.results.adequacy import adequacy
from sysid.problem.grid import GridCheck, check_grid
from sysid.data.inputs import channel_kinds, step_warnings
from sysid.data.logs import INPUT_COLUMNS, OUTPUT_COLUMNS, Log, LogError, load_log, write_log
from sysid.problem.noise import NoiseModel, first_guess, fit_noise
from sysid.problem.measurement import Measurement, MeasurementError
from sysid.problem.robust import Loss, LossError
from sysid.results.diagnosis import Diagnosis, diagnose_logs
from sysid.problem.residuals import Problem, residual_jacobian, residual_vector
from sysid.solvers.adam import adam
from sysid.results.identifiability import Combination, Identifiability, analyse
from twfbip_jax.files import json_safe
from sysid.solvers.lm import ForwardJacobian, gauss_newton_distance, levenberg_marquardt
from sysid.solvers.status import Status
from sysid.solvers.multistart import start_points
from sysid.solvers.progress import Progress
from sysid.results.result import FitResult, fit_percent, summarize
from sysid.solvers.solution import SolverOutput
from sysid.solvers.registry import SOLVERS, run_solver
from sysid.results.residual_analysis import ResidualAnalysis, analyse_logs
from sysid.results.validation import Comparison, compare
from sysid.data.sidecar import Sidecar, SidecarError, load_sidecar
from sysid.problem.start_state import StartMismatch, start_mismatches

__all__ = [
    "fit", "FitSettings", "FitError", "StartStateError", "LevenbergMarquardt", "Adam", "ShootingSettings",
    "select_outputs",
    "FIT_OPTIONS", "Conditions", "Experiment", "ExperimentError",
    "FreeElement", "FreeParameterError", "FreeParameters", "build_free", "parse_free",
    "adequacy", "GridCheck", "check_grid", "channel_kinds", "step_warnings",
    "NoiseModel", "first_guess", "fit_noise", "Measurement", "MeasurementError", "Loss", "LossError",
    "Diagnosis", "diagnose_logs", "Sidecar", "SidecarError", "load_sidecar",
    "INPUT_COLUMNS", "OUTPUT_COLUMNS", "Log", "LogError", "load_log", "write_log",
    "Problem", "residual_jacobian", "residual_vector",
    "Combination", "Identifiability", "analyse", "json_safe",
    "FitResult", "fit_percent", "summarize",
    "SOLVERS", "SolverOutput", "run_solver", "start_points", "Progress",
    "ForwardJacobian", "Status", "gauss_newton_distance", "levenberg_marquardt", "adam",
    "StartMismatch", "start_mismatches",
    "FittedModel", "FittedModelError", "ResidualAnalysis", "analyse_logs", "Comparison", "compare",
]
