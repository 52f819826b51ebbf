"""`twfbip reproduce [--out DIR] [--modes N] [--quick]`: the paper's section IV on disk.

Runs the frequency sweep (clamped rig and robot), the straight run and the turn,
with a progress line per stage, and writes into DIR (default `results/`) the eight
figures `fig04_*.png` .. `fig11_*.png`, the raw series of each scenario as CSV,
`report.md` (settings, natural frequencies three ways, headline numbers, figures
linked) and `summary.json` (the same numbers, machine-readable). Every file is
written atomically.

    python -m experiments.reproduce --out results [--modes N] [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import inspect
import math
import os
import shlex
import sys
import time
from pathlib import Path

from .settings import Settings

DEFAULT_OUT = "results"


class UsageError(Exception):
    """A bad command-line argument: one line on stderr, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise UsageError(f"{self.prog}: {message}")


def _modes(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer number of modes in 1..8, got {text!r}") from None
    if not 1 <= n <= 8:
        raise argparse.ArgumentTypeError(f"expected an integer number of modes in 1..8, got {n}")
    return n


def parse_common(prog: str, description: str, argv: list[str] | None):
    """`--out DIR --modes N --quick`: the parsed namespace, or an exit status (help: 0, bad: 2)."""
    parser = _Parser(prog=prog, description=description)
    parser.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT}/)")
    parser.add_argument("--modes", type=_modes, default=2, help="assumed modes per beam, 1..8 (default 2, as the paper)")
    parser.add_argument("--basis", choices=["uniform", "stepped"], default="uniform",
                        help="modal basis: the paper's uniform-beam modes (default) or the exact stepped-beam modes")
    parser.add_argument("--quick", action="store_true", help="short clamped-rig sweep: the whole run in under two minutes")
    try:
        args = parser.parse_args(sys.argv[1:] if argv is None else list(argv))
    except UsageError as e:
        print(str(e), file=sys.stderr)
        return 2
    except SystemExit as e:  # --help
        return int(e.code or 0)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        print(f"{prog}: --out {args.out!r} exists and is not a folder", file=sys.stderr)
        return 2
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        print(f"{prog}: cannot create the output folder {args.out!r}: {e.strerror}", file=sys.stderr)
        return 2
    if not os.access(out, os.W_OK):
        print(f"{prog}: the output folder {args.out!r} is not writable", file=sys.stderr)
        return 2
    return args


def params_for(settings: Settings):
    import twfbip_jax as tj

    return tj.Params.paper(settings.n_modes)


def print_run(summary: dict) -> None:
    """The headline numbers of a step run, one line each."""
    fall = f"falls at t = {summary['t_fall_s']:.3f} s" if summary["fell"] else f"no fall up to {summary['t1_s']:g} s"
    print(f"{summary['scenario']}: {fall}; final X = {summary['final_X_m'] * 1e3:.4g} mm, "
          f"max |theta| = {max(summary['max_abs_tilt_rad']):.5f} rad, "
          f"heading after the run = {summary['final_heading_rad'] * 1e3:.4g} mrad")


class Progress:
    """`[i/n] stage (elapsed)` lines on stdout."""

    def __init__(self, total: int):
        self.total, self.count, self.start = total, 0, time.perf_counter()

    def __call__(self, message: str) -> None:
        self.count += 1
        print(f"reproduce [{self.count}/{self.total}] {message} (elapsed {time.perf_counter() - self.start:.1f} s)",
              flush=True)

    def elapsed(self) -> float:
        return time.perf_counter() - self.start


def scenario_main(prog: str, description: str, run, argv: list[str] | None, report=None) -> int:
    """The `main` of one scenario script: parse `--out --modes --quick --basis`, run, print.

    `run(params, out_dir, settings, progress)` returns the scenario's summary; `report`
    prints it (default `print_run`).
    """
    args = parse_common(prog, description, argv)
    if isinstance(args, int):
        return args
    settings = Settings.make(args.modes, args.quick, args.basis)
    summary = run(params_for(settings), args.out, settings, progress=lambda m: print(m, flush=True))
    (report or print_run)(summary)
    return 0


def convergence_available() -> bool:
    """Whether the optional convergence study (issue 5) is installed beside this module."""
    return importlib.util.find_spec("experiments.convergence") is not None


def convergence_section(out: Path, settings: Settings) -> tuple[str, dict | None]:
    """Markdown (and data) from `experiments.convergence.convergence_table(...)`.

    Hook for the convergence study (issue 5), called only when that module exists
    and not in quick mode (the study alone takes longer than the quick budget). It is
    called with those of `quick`, `out_dir` and `progress` (False: `reproduce` prints
    its own stage line) that its signature names, and may return markdown or
    `(markdown, data)`; with data and a `plot(data, path)` in the module, its figure is
    written as `convergence.png` and linked. Errors inside it are not hidden.
    """
    from experiments import convergence

    fn = convergence.convergence_table
    offered = {"quick": settings.quick, "out_dir": out, "progress": False}
    names = inspect.signature(fn).parameters
    result = fn(**{k: v for k, v in offered.items() if k in names})
    markdown, data = result if isinstance(result, tuple) else (result, None)
    markdown = markdown.to_markdown() if hasattr(markdown, "to_markdown") else str(markdown)
    if data is not None and hasattr(convergence, "plot"):
        convergence.plot(data, out / "convergence.png")
        markdown = markdown.rstrip() + "\n\n![Convergence in the number of modes](convergence.png)\n"
    return markdown, data


def reproduce(out_dir, settings: Settings, command: str = "twfbip reproduce") -> dict:
    """Run every scenario into `out_dir`; returns the summary also written to `summary.json`."""
    import twfbip_jax as tj

    from . import derived, output, report
    from .straight import run_straight
    from .sweep import run_sweep
    from .turn import run_turn

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with_convergence = convergence_available() and not settings.quick
    progress = Progress(total=6 + int(with_convergence))
    params = params_for(settings)
    timing = {}
    t0 = progress.elapsed()
    sweep = run_sweep(params, out, settings, progress=progress)
    timing["sweep_s"] = progress.elapsed() - t0
    t0 = progress.elapsed()
    straight = run_straight(params, out, settings, progress=progress)
    timing["straight_s"] = progress.elapsed() - t0
    t0 = progress.elapsed()
    turn = run_turn(params, out, settings, progress=progress)
    timing["turn_s"] = progress.elapsed() - t0
    convergence_md, convergence_data = None, None
    if with_convergence:
        t0 = progress.elapsed()
        progress("convergence in the number of modes (experiments.convergence)")
        convergence_md, convergence_data = convergence_section(out, settings)
        timing["convergence_s"] = progress.elapsed() - t0
    elif convergence_available():
        convergence_md = ("Skipped in quick mode (the study takes longer than the whole quick run): run "
                          "`twfbip reproduce` without `--quick`, or `python -m experiments.convergence --out DIR`.")
    progress("report.md and summary.json")
    summary = {
        "command": command,
        "version": _version(),
        "settings": dataclasses.asdict(settings),
        "params": params.to_dict(),
        "sweep": sweep,
        "straight": straight,
        "turn": turn,
        "timing_s": timing,
        "convergence": convergence_data,
    }
    summary["derived"] = derived.derive(summary)
    summary["timing_s"]["total_s"] = progress.elapsed()
    report.write_report(out / "report.md", summary, convergence_md)
    output.write_json(out / "summary.json", _json_safe(summary))
    return summary


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("twfbip-jax")
    except Exception:  # not installed as a distribution: running from a checkout
        return "unknown"


def _json_safe(value):
    """NaN/inf as null, so that summary.json is strict JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def main(argv: list[str] | None = None) -> int:
    """Entry point of `twfbip reproduce` (argv excludes the subcommand) and `python -m experiments.reproduce`."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_common(
        "twfbip reproduce",
        "Reproduce the paper's section IV: the sweep, the straight run and the turn, as Figs 4-11, "
        "their CSV series, report.md and summary.json in the output folder.",
        argv,
    )
    if isinstance(args, int):
        return args
    settings = Settings.make(args.modes, args.quick, args.basis)
    command = "twfbip reproduce" + ("" if not argv else " " + shlex.join(argv))
    import twfbip_jax as tj

    try:
        summary = reproduce(args.out, settings, command)
    except tj.SimulationError as e:
        print(f"twfbip reproduce: {e}", file=sys.stderr)
        return 1
    from .report import frequency_tables, headline_lines

    print(frequency_tables(summary))
    for line in headline_lines(summary):
        print(line)
    print(f"wrote {Path(args.out) / 'report.md'} and the figures in {args.out}/ "
          f"in {summary['timing_s']['total_s']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
