"""`twfbip compare`: a fitted model against logs the fit did not use (MATLAB's `compare` and `resid`).

    twfbip compare RESULT.json LOG.csv [LOG2.csv ...] [--out FILE.json] [--plot FILE.png]
        [--resid FILE.png] [--y0 NAME=VALUE]... [--outputs NAMES]

Simulates each log with the model the result file records (rig, basis, modes,
switches, solver settings, input intersample per channel, motor policy, and its
`estimates` over every fixed parameter; a non-finite or inadmissible estimate is bad
input), from rest unless `--y0` says otherwise, and prints the fit
percent per log and output and the residual analysis' verdict in one line.
Exit status: 0 compared (also when the residual analysis fails: a warning line says
so), 1 a simulation failed (nothing written), 2 bad input (one line on stderr naming
the file and what is wrong: a missing file, a malformed result, a log of another rig).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from twfbip_jax.files import write_json
from twfbip_jax.integration.simulate import SimulationError

from sysid.problem.experiment import ZeroOutputError
from sysid.problem.fitted import FittedModel
from sysid.data.logs import UnknownColumnError, load_log
from sysid.results.plots import response_figure, save_figure
from sysid.results.residual_plots import plot_residuals
from sysid.results.validation import Comparison, compare

from .aliases import deprecated_alias
from .args import (
    EXIT_FAILED, Parser, UsageError, add_log_options, assignments, check_output_paths, progress, say_on_stderr,
    write_results,
)
from .fit_result import RESULT_ERRORS, add_result_arguments
from .fit import output_names


def build_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="twfbip compare",
        description="Simulate a fitted model (a result file of `twfbip fit`) on other logs and report the fit "
        "percent per output and the residual analysis (whiteness, independence of the inputs).",
    )
    add_result_arguments(p, "logs to compare with (docs/log_format.md)")
    p.add_argument("--out", metavar="FILE.json",
                   help="write fit percent and residual analysis (JSON, atomically; default: not written)")
    deprecated_alias(p, "--json", "--out")
    p.add_argument("--plot", metavar="FILE.png",
                   help="plot measured vs simulated and residuals (.png, .pdf, .svg; default: none)")
    p.add_argument("--resid", metavar="FILE.png", help="plot the residual analysis (.png, .pdf, .svg; default: none)")
    p.add_argument("--y0", action="append", default=[], metavar="NAME=VALUE",
                   help="initial state of every log, e.g. theta1=0.05 (default rest)")
    p.add_argument("--outputs", metavar="NAMES", default=None,
                   help="comma list of the output columns to compare (default: every output column of the log), "
                        "as `twfbip fit --outputs`")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    add_log_options(p)
    return p


def comparison_figure(c: Comparison):
    rows = [
        (log.name, name, log.t, log.outputs[name], sim[:, j], np.isfinite(log.outputs[name]),
         c.fit_percent_per_log[k][name])
        for k, (log, sim) in enumerate(zip(c.logs, c.simulated))
        for j, name in enumerate(log.output_names)
    ]
    return response_figure(rows, f"{c.fitted.path} on logs it was not fitted to")


def _print_table(c: Comparison, file=None) -> None:
    file = sys.stdout if file is None else file
    print(f"{'log':<24} {'output':<12} {'fit %':>8}", file=file)
    for log, row in zip(c.logs, c.fit_percent_per_log):
        for name, pct in row.items():
            print(f"{log.name:<24} {name:<12} {pct:8.2f}", file=file)
    if len(c.logs) > 1:
        for name, pct in c.fit_percent.items():
            print(f"{'(all logs)':<24} {name:<12} {pct:8.2f}", file=file)
    print(c.residuals.summary, file=file)


def main(argv: list[str]) -> int:
    """Entry point of `twfbip compare`; `argv` excludes the subcommand name."""
    args = build_parser().parse_args(argv)
    say = progress(args.quiet)
    check_output_paths({"--out": args.out, "--plot": args.plot, "--resid": args.resid}, figures=("--plot", "--resid"))
    y0 = assignments(args.y0, "--y0", json_values=False)
    outputs = output_names(args.outputs)
    try:
        fitted = FittedModel.load(args.result)
        logs = [load_log(path, outputs, allow_slow_sampling=args.allow_slow_sampling) for path in args.logs]
        # Built once here so that a log the rig cannot take is bad input, before any simulation.
        for log in logs:
            fitted.experiment(log, y0)
    except ZeroOutputError as e:  # a `twfbip simulate` CSV carries them: as `twfbip fit`, name the option
        kept = [n for n in log.output_names if n not in e.zero]
        raise UsageError(f"{e}; compare the other columns with --outputs {','.join(kept)}" if kept else str(e)) from None
    except UnknownColumnError as e:
        raise UsageError(f"{e} (--outputs NAMES)") from None
    except RESULT_ERRORS as e:
        raise UsageError(str(e)) from None
    say(f"simulating {len(logs)} log(s) with the model of {args.result} ({fitted.model.rig.name} rig, "
        f"{fitted.model.basis_name} basis, {fitted.params.n_modes} modes); the first run compiles")
    try:
        result = compare(fitted, logs, y0)
    except SimulationError as e:
        print(f"twfbip compare: {e}; nothing written", file=sys.stderr)
        return EXIT_FAILED
    _print_table(result)
    if not result.residuals.adequate:
        # One short line; each test's statistics are in the --out JSON.
        print(f"twfbip compare: warning: the residuals say the model misses something: {result.residuals.summary}",
              file=sys.stderr)
    writers = (
        (args.out, lambda p: write_json(p, result.to_json())),
        (args.plot, lambda p: save_figure(comparison_figure(result), p)),
        (args.resid, lambda p: plot_residuals(result.residuals, p)),
    )
    # What was written is a result, not progress: said under --quiet too.
    return write_results(writers, "twfbip compare", say_on_stderr)
