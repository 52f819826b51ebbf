"""The command-line toolkit shared by every `twfbip` subcommand.

One parser class that turns argparse's errors into `UsageError` (one line, exit
status 2), `NAME=VALUE` parsing, the option groups every simulating command
shares (model, solver, parameters) resolved into the core's objects (`Model`,
`SolverOptions`, `Params.from_overrides`), and the choice lists taken from the
core's registries, so a new rig, basis or solver appears everywhere at once; and the
checks every command makes before the work (output paths, memory).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from typing import Callable, Sequence

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
PLOT_FORMATS = (".png", ".pdf", ".svg")


class UsageError(Exception):
    """A bad command-line argument: one line on standard error, exit status 2."""


class Parser(argparse.ArgumentParser):
    """argparse that raises `UsageError` instead of printing the usage and exiting."""

    def error(self, message):
        raise UsageError(f"{self.prog}: {message}")


def assignments(items: Sequence[str], option: str, *, json_values: bool = True) -> dict[str, object]:
    """`NAME=VALUE` items into a dict; values parsed as JSON (or as finite floats)."""
    out: dict[str, object] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise UsageError(f"{option} {item!r}: expected NAME=VALUE")
        if name in out:
            raise UsageError(f"{option} {name}: given twice")
        if json_values:
            try:
                value = json.loads(text)
            except json.JSONDecodeError:
                raise UsageError(
                    f"{option} {name}: value {text!r} is not valid JSON (a number, or a nested list like "
                    "[[0.01,0.02],[0.01,0.02]])"
                ) from None
            if isinstance(value, bool) or value is None or isinstance(value, (str, dict)):
                raise UsageError(f"{option} {name}: expected a number or a nested list of numbers, got {text!r}")
        else:
            try:
                value = float(text)
            except ValueError:
                raise UsageError(f"{option} {name}: value must be a number, got {text!r}") from None
            if not math.isfinite(value):
                raise UsageError(f"{option} {name}: value must be finite, got {text!r}")
        out[name] = value
    return out


def modes_type(text: str) -> int:
    """argparse type of `--modes`: an integer in 1..MAX_MODES."""
    from twfbip_jax.physics.params import MAX_MODES

    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer number of modes in 1..{MAX_MODES}, got {text!r}") from None
    if not 1 <= n <= MAX_MODES:
        raise argparse.ArgumentTypeError(f"expected an integer number of modes in 1..{MAX_MODES}, got {n}")
    return n


def positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return v


def int_at_least(lo: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {lo}, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"expected an integer >= {lo}, got {v}")
        return v

    return parse


def tilt_limit_type(text: str) -> float | None:
    if text.lower() == "none":
        return None
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of radians or 'none', got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a finite angle > 0 rad or 'none', got {text!r}")
    return v


def add_model_options(p: argparse.ArgumentParser, *, rig_default: str | None = "robot", rig_required: bool = False) -> None:
    """`--rig --basis --modes --motor-reaction --self-weight`."""
    from twfbip_jax.structure.model import BASES, RIGS

    if rig_required:
        p.add_argument("--rig", required=True, choices=list(RIGS), help="the rig: " + ", ".join(RIGS))
    else:
        default = rig_default or "the sidecar's, docs/log_format.md"
        p.add_argument("--rig", default=rig_default, choices=list(RIGS), help=f"the rig (default {default})")
    p.add_argument("--basis", default="uniform", choices=list(BASES),
                   help="modal basis: the paper's uniform-beam modes (default) or the exact stepped-beam modes")
    p.add_argument("--modes", type=modes_type, default=None, metavar="N",
                   help="bending modes per beam, 1..8 (default 2, or the width of --set zeta)")
    p.add_argument("--motor-reaction", action="store_true",
                   help="the motor stator's reaction torque acts on the base (docs/model.md)")
    p.add_argument("--self-weight", action="store_true", help="geometric stiffness of the beam's own weight (docs/basis.md)")


def add_parameter_options(p: argparse.ArgumentParser, *, params_file: bool = True) -> None:
    """`--set NAME=VALUE` (repeatable) and `--params FILE.json`."""
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="fix a parameter, JSON value (--set K_t=0.03, --set 'zeta=[[0.01,0.02],[0.01,0.02]]'; "
                        "default: the paper's values, docs/model.md)")
    if params_file:
        p.add_argument("--params", default=None, metavar="FILE.json",
                       help="parameter overrides from a JSON object {name: value} (default: none; --set wins)")


def add_tolerance_options(p: argparse.ArgumentParser, *, rtol: float, atol: float) -> None:
    """`--rtol --atol` of the ODE solver with the given defaults."""
    p.add_argument("--rtol", type=positive_float, default=rtol, help=f"relative tolerance of the ODE solver (default {rtol:g})")
    p.add_argument("--atol", type=positive_float, default=atol, help=f"absolute tolerance of the ODE solver (default {atol:g})")


def add_solver_options(p: argparse.ArgumentParser, *, solver: str, rtol: float, atol: float, max_steps: int) -> None:
    """`--solver --rtol --atol --max-steps --tilt-limit` of a simulation, with the given defaults."""
    from twfbip_jax.integration.options import SOLVERS

    p.add_argument("--solver", default=solver, choices=list(SOLVERS), help=f"diffrax ODE solver (default {solver}; BENCHMARKS.md)")
    add_tolerance_options(p, rtol=rtol, atol=atol)
    p.add_argument("--max-steps", type=int_at_least(1), default=max_steps, metavar="N",
                   help=f"step limit of one ODE solve (default {max_steps})")
    p.add_argument("--tilt-limit", type=tilt_limit_type, default=math.pi / 2, metavar="RAD",
                   help="stop when |theta_j| reaches it [rad] (default pi/2); 'none' never stops")


def add_log_options(p: argparse.ArgumentParser) -> None:
    """`--allow-slow-sampling` of the commands that read logs (`sysid.data.logs.load_log`)."""
    p.add_argument("--allow-slow-sampling", action="store_true",
                   help="accept a log sampled slower than 4 Hz (refused by default as a t in milliseconds; "
                        "docs/log_format.md)")


def check_output_paths(files: dict[str, str | None], figures: Sequence[str] = ()) -> None:
    """Every `{option: path}` given can be written (tried now, before the work); the
    options in `figures` need a format matplotlib writes."""
    from twfbip_jax.files import OutputPathError, check_writable

    for option, path in files.items():
        if path is None:
            continue
        try:
            check_writable(path, option)
        except OutputPathError as e:
            raise UsageError(str(e)) from None
        if option in figures and not path.lower().endswith(PLOT_FORMATS):
            raise UsageError(f"{option} {path}: unsupported format; expected one of {', '.join(PLOT_FORMATS)}")


def available_bytes() -> int | None:
    """Physical memory available now [bytes], or None where the platform does not say."""
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(need: int, what: str, fix: str, *, share: float = 0.8) -> None:
    """`UsageError` when `need` bytes exceed `share` of the memory available, before the
    work: one line with the figure, what needs it and how to need less (`fix`)."""
    have = available_bytes()
    if have is not None and need > share * have:
        raise UsageError(f"{what} needs about {need / 2**30:.3g} GiB, more than the {have / 2**30:.1f} GiB of "
                         f"memory available; {fix}")


def say_on_stderr(msg: str) -> None:
    """One line of progress or result on standard error, at once (not buffered)."""
    print(msg, file=sys.stderr, flush=True)


def progress(quiet: bool) -> Callable[[str], None]:
    """Where a command's progress lines go: standard error, or nowhere under `--quiet`."""
    return (lambda msg: None) if quiet else say_on_stderr


def write_results(writers, who: str, say) -> int:
    """Each `(path, write)` whose path was given, through `files.write_with_fallback`;
    `EXIT_FAILED` when one could not be written where asked, else `EXIT_OK`."""
    from twfbip_jax.files import write_with_fallback

    status = EXIT_OK
    for path, write in writers:
        if path and not write_with_fallback(write, path, who):
            status = EXIT_FAILED
        elif path:
            say(f"wrote {path}")
    return status


def model_from_args(a: argparse.Namespace):
    from twfbip_jax.structure.model import Model

    return Model.from_names(a.rig, a.basis, motor_reaction=a.motor_reaction, self_weight_stiffness=a.self_weight)


def options_from_args(a: argparse.Namespace):
    """`SolverOptions` from `add_solver_options`' arguments."""
    from twfbip_jax.integration.options import OptionsError, SolverOptions

    try:
        return SolverOptions.from_names(a.solver, rtol=a.rtol, atol=a.atol, max_steps=a.max_steps, tilt_limit=a.tilt_limit)
    except OptionsError as e:
        raise UsageError(str(e)) from None


def check_modes(modes: int | None, overrides: dict) -> None:
    """`--modes` and the width of `--set zeta` must agree (said in the options' own words)."""
    zeta = overrides.get("zeta")
    if modes is not None and isinstance(zeta, list) and zeta and isinstance(zeta[0], list) and len(zeta[0]) != modes:
        raise UsageError(f"--set zeta has {len(zeta[0])} modes per beam but --modes is {modes}")


def params_from_args(a: argparse.Namespace, extra: dict | None = None):
    """Paper defaults, then `--params FILE`, then `--set`, with `--modes` (`Params.from_overrides`)."""
    from twfbip_jax.files import InputPathError, check_readable
    from twfbip_jax.physics.params import ParameterError, Params, read_overrides

    try:
        if getattr(a, "params", None):
            check_readable(a.params, "--params")
        overrides = read_overrides(a.params) if getattr(a, "params", None) else {}
    except ParameterError as e:
        raise UsageError(f"--params: {e}") from None
    except InputPathError as e:
        raise UsageError(str(e)) from None
    overrides.update(assignments(a.set, "--set"))
    overrides.update(extra or {})
    check_modes(a.modes, overrides)
    try:
        return Params.from_overrides(overrides, n_modes=a.modes)
    except ParameterError as e:
        raise UsageError(str(e)) from None
