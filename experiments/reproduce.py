"""The paper's section IV on disk (the job behind `twfbip reproduce`).

Runs the frequency sweep (clamped rig and robot), the straight run and the turn,
with a progress line per stage, and writes into a folder the eight figures
`fig04_*.png` .. `fig11_*.png`, the raw series of each scenario as CSV,
`report.md` (settings, natural frequencies three ways, headline numbers, figures
linked) and `summary.json` (the same numbers, machine-readable). Every file is
written atomically. The command line is `twfbip_cli/reproduce.py`.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from twfbip_jax.files import write_json

from .settings import Settings

DEFAULT_OUT = "results"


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


def convergence_section(out: Path, settings: Settings) -> tuple[str, dict]:
    """Markdown and data of the convergence study (`experiments.convergence`), its figure written."""
    from experiments import convergence

    markdown, data = convergence.convergence_table(progress=False)
    convergence.plot(data, out / "convergence.png")
    markdown = markdown.rstrip() + "\n\n![Convergence in the number of modes](convergence.png)\n"
    return markdown, data


def reproduce(out_dir, settings: Settings, command: str = "twfbip reproduce") -> dict:
    """Run every scenario into `out_dir`; returns the summary also written to `summary.json`."""
    from . import derived, report
    from .straight import run_straight
    from .sweep import run_sweep
    from .turn import run_turn

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with_convergence = not settings.quick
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
    else:
        convergence_md = ("Skipped in quick mode (the study takes longer than the whole quick run): run "
                          "`twfbip reproduce` without `--quick`, or `twfbip study convergence --out DIR`.")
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
    write_json(out / "summary.json", summary)
    return summary


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("twfbip-jax")
    except Exception:  # not installed as a distribution: running from a checkout
        return "unknown"


