"""The paper's section IV on disk (the job behind `twfbip reproduce`).

Runs the frequency sweep (clamped rig and robot), the straight run and the turn
(open loop, as the paper; and again under the tracking controller, driving while it
balances), and the controller comparison, with a progress line per stage, and writes
into a folder the figures `fig04_*.png` .. `fig14_*.png`, the raw series of each scenario as CSV,
`report.md` (settings, natural frequencies three ways, headline numbers, figures
linked) and `summary.json` (the same numbers, machine-readable). Every file is
written atomically. The command line is `twfbip_cli/reproduce.py`.
"""

from __future__ import annotations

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


def control_section(settings: Settings, tuned=None, gains_file: str | None = None, progress=None) -> dict:
    """The controllers compared (`experiments.control_compare`) at `settings.compare_*`: the
    nominal row, the fraction of parameter draws that stay up and the worst draw per controller.

    `tuned`: a `LinearFeedback` read from a gains file (`gains_file` its name), compared too.
    """
    import twfbip_jax as tj

    from . import control_compare

    params = tj.Params.paper(settings.compare_n_modes)
    controllers = control_compare.default_controllers(params, tuned)
    n = settings.compare_draws
    if progress:
        progress(f"controllers compared: {len(controllers)} controllers x ({n} parameter draws + nominal), "
                 f"n = {settings.compare_n_modes}, {settings.compare_t1:g} s from {settings.compare_tilt:g} rad")
    names = list(controllers)

    def each(name):
        if not settings.quick:
            print(f"  control comparison: {name} ({names.index(name) + 1}/{len(names)}), {n + 1} runs", flush=True)

    result = control_compare.study(params, controllers, n, tilt=settings.compare_tilt, t1=settings.compare_t1,
                                   n_samples=settings.compare_samples, progress=each)
    result["settings"]["gains_file"] = gains_file
    result["markdown_table"] = control_compare.markdown_table(result["rows"], result["stays_up"])
    return result


def reproduce(out_dir, settings: Settings, command: str = "twfbip reproduce", tuned=None,
              gains_file: str | None = None) -> dict:
    """Run every scenario into `out_dir`; returns the summary also written to `summary.json`.

    `tuned` (a `LinearFeedback` of `settings.compare_n_modes` modes, from `gains_file`) joins the
    controller comparison.
    """
    from . import derived, report
    from .straight import run_straight, run_straight_closed_loop
    from .sweep import run_sweep
    from .turn import plot_closed_loop_paths, run_turn, run_turn_closed_loop

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with_convergence = not settings.quick
    progress = Progress(total=9 + int(with_convergence))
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
    t0 = progress.elapsed()
    straight_cl, run_s, ref_s = run_straight_closed_loop(params, out, settings, progress=progress)
    turn_cl, run_t, ref_t = run_turn_closed_loop(params, out, settings, progress=progress)
    paths = plot_closed_loop_paths({"straight": (run_s, ref_s), "turn": (run_t, ref_t)},
                                   out / "fig14_closed_loop_path_xy.png")
    timing["closed_loop_s"] = progress.elapsed() - t0
    t0 = progress.elapsed()
    control = control_section(settings, tuned, gains_file, progress=progress)
    timing["control_compare_s"] = progress.elapsed() - t0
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
        "settings": settings.to_json(),
        "params": params.to_dict(),
        "sweep": sweep,
        "straight": straight,
        "turn": turn,
        "closed_loop": {"straight": straight_cl, "turn": turn_cl, "files": [paths.name],
                        "controller": "`TrackingController`, the drive scenario's balancing LQR with "
                                      "`TRACKING_WEIGHTS`, on the motors"},
        "control_compare": control,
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


