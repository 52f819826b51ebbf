"""Gradient tuning from the LQR and from a naive gain: both cost curves, one figure, one table.

Both starts are tuned by `twfbip_jax.control.tuning.tune` on the same training and held-out batches
(initial tilts x parameter draws), horizon, solver and cost: the LQR at the default weights,
and `tuning.naive_policy` (a PD on each motor's own tilt, zero elsewhere). Both are motor-only
gains of the same shape with the same smooth saturation, so one compiled gradient serves both.
Writes `cost_curves.png` (training solid, held-out dashed, per start), `tuning.json` (the
curves, the table, the settings), `tuning.md` (the table: start and final cost on the
training and held-out batch, steps, best iteration, wall time) and the tuned gains,
`gains_lqr.json` and `gains_naive.json` (for `twfbip simulate --policy`). Then each start and
its tuned gain run the 10 s comparison of `experiments.control_compare` (from 0.1 rad,
nominal parameters: does a gain tuned on the short horizon hold for long?), into `compare.md`.

Run: `twfbip study control-tuning --out results/tuning` (options: `--help`), or `run(out, ...)`.
"""

from __future__ import annotations

import json
import os
from typing import Sequence

import numpy as np

import twfbip_jax as tj
from twfbip_jax.control.lqr import lqr_controller
from twfbip_jax.ensembles.distributions import Vary
from twfbip_jax.control.tuning import SCALE_FLOOR, BatchCost, TuneResult, make_batch, naive_policy, tune

STARTS = ("lqr", "naive")


def start_policy(params, start: str):
    """The start gain by name (smooth saturation, as the tuner needs)."""
    if start == "lqr":
        return lqr_controller(params, smooth=True)
    if start == "naive":
        return naive_policy(params.n_modes)
    raise ValueError(f"unknown start {start!r}; expected one of {', '.join(STARTS)}")


def tune_starts(params, *, tilts=(0.05, 0.1), held_tilts=(0.07, 0.12), varies=(), seed: int = 0, t1: float = 1.0,
                n_samples: int = 11, options=tj.SolverOptions(rtol=1e-7, atol=1e-9), steps: int = 10,
                learning_rate: float = 0.05, starts=STARTS, progress=None) -> dict[str, TuneResult]:
    """`tune` from each start on the same batches; `progress(start, i, cost)` after every iteration."""
    train = make_batch(params, tilts, seed, varies)
    held = make_batch(params, held_tilts, seed + 1, varies)
    results = {}
    for start in starts:
        cost = BatchCost(start_policy(params, start), t1=t1, n_samples=n_samples, options=options,
                         scale_floor=SCALE_FLOOR[start])
        cb = None if progress is None else (lambda i, c, s=start: progress(s, i, c))
        results[start] = tune(cost, train, steps=steps, learning_rate=learning_rate, held_out=held, progress=cb)
    return results


def table_rows(results: dict[str, TuneResult]) -> dict[str, dict]:
    """Per start: training and held-out cost at the start and of the kept (best training) iterate,
    steps, best iteration, wall time in all and of the first iteration (the compiles)."""
    return {start: {"train_start": r.costs[0], "train_tuned": r.costs[r.best_iteration],
                    "held_out_start": r.held_out[0], "held_out_tuned": r.held_out[1], "steps": len(r.costs),
                    "best_iteration": r.best_iteration, "wall_s": r.wall_s[-1], "first_iteration_s": r.wall_s[0]}
            for start, r in results.items()}


def markdown(rows: dict[str, dict]) -> str:
    lines = ["| start | training cost: start -> tuned | held-out cost: start -> tuned | steps | best iteration | "
             "wall time [s] (first iteration) |", "|---|---|---|---|---|---|"]
    for start, r in rows.items():
        lines.append(f"| {start} | {r['train_start']:.4g} -> {r['train_tuned']:.4g} | "
                     f"{r['held_out_start']:.4g} -> {r['held_out_tuned']:.4g} | {r['steps']} | {r['best_iteration']} | "
                     f"{r['wall_s']:.0f} ({r['first_iteration_s']:.0f}) |")
    return "\n".join(lines)


def plot_cost_curves(path: str, results: dict[str, TuneResult]) -> None:
    """Training (solid) and held-out (dashed) cost per iteration of each `TuneResult` in `results`
    (keyed by its start), in one figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # Constrained layout, as every figure of the project (`plotting.py`'s style).
    fig, ax = plt.subplots(figsize=(5.5, 3.8), constrained_layout=True)
    for k, (start, result) in enumerate(results.items()):
        color = f"C{k}"
        ax.semilogy(result.costs, marker="o", color=color, label=f"{start} start, training")
        if result.held_out_costs:
            ax.semilogy(result.held_out_costs, marker="s", ls="--", color=color, label=f"{start} start, held out")
    ax.set_xlabel("iteration [-]")
    ax.set_ylabel("cost [-]")
    ax.set_title("gradient tuning of the feedback gain")
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write(out: str, results: dict[str, TuneResult], settings: dict) -> dict[str, dict]:
    """`cost_curves.png`, `tuning.json`, `tuning.md` and `gains_START.json` into the folder `out`;
    returns the table rows."""
    from twfbip_jax.files import write_text
    from twfbip_jax.control.gains import save_policy

    os.makedirs(out, exist_ok=True)
    rows = table_rows(results)
    plot_cost_curves(os.path.join(out, "cost_curves.png"), results)
    curves = {s: {"train": r.costs, "held_out": r.held_out_costs, "wall_s": r.wall_s} for s, r in results.items()}
    write_text(os.path.join(out, "tuning.json"),
               json.dumps({"settings": settings, "rows": rows, "curves": curves}, indent=2) + "\n")
    write_text(os.path.join(out, "tuning.md"), markdown(rows) + "\n")
    for start, r in results.items():
        save_policy(os.path.join(out, f"gains_{start}.json"), r.policy, settings["n_modes"],
                    design={"method": "gradient_tuned", "start": start, **rows[start]})
    return rows


def compare_tuned(params, results: dict[str, TuneResult], **kw) -> str:
    """`control_compare.compare` of every start and its tuned gain (10 s from 0.1 rad by default), as Markdown."""
    from .control_compare import compare, markdown_table

    controllers = {}
    for start, r in results.items():
        controllers[f"{start} start"] = start_policy(params, start)
        controllers[f"tuned from {start}"] = r.policy
    return markdown_table(compare(params, controllers, **kw))


def run(out: str, *, modes: int = 1, steps: int = 10, t1: float = 1.0, samples: int = 11,
        tilts: Sequence[float] = (0.05, 0.1), held_out: Sequence[float] = (0.07, 0.12),
        vary: Sequence[str] = ("K_t~lognormal(0.02,1.1)",), learning_rate: float = 0.05) -> str:
    """Both starts tuned on the same batches, their files written to `out`, then the 10 s
    comparison (`compare.md`); returns the two tables. `twfbip study control-tuning` calls it."""
    from twfbip_jax.files import write_text

    options = tj.SolverOptions(rtol=1e-7, atol=1e-9)
    settings = {"n_modes": modes, "steps": steps, "t1_s": t1, "n_samples": samples, "tilts": list(tilts),
                "held_out_tilts": list(held_out), "vary": list(vary), "learning_rate": learning_rate,
                "solver": options.describe()}
    params = tj.Params.paper(modes)
    results = tune_starts(params, tilts=settings["tilts"], held_tilts=settings["held_out_tilts"],
                          varies=[Vary.parse(v) for v in vary], t1=t1, n_samples=samples, options=options,
                          steps=steps, learning_rate=learning_rate,
                          progress=lambda s, i, c: print(f"{s} {i} {c:.5g}", flush=True))
    tuning = markdown(write(out, results, settings))
    table = compare_tuned(params, results)
    write_text(os.path.join(out, "compare.md"), table + "\n")
    return tuning + "\n\n" + table


if __name__ == "__main__":
    print(run("results/tuning"))
