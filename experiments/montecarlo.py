"""Monte Carlo and grid sweeps of a scenario: per-draw metrics, bands over time, sensitivities.

The job behind `twfbip montecarlo` and `twfbip sweep`. Draws come from
`twfbip_jax.ensembles.distributions` (or a grid), run through `simulate_ensemble` with a
`reduce` that keeps only the scalar metrics (`twfbip_jax.ensembles.metrics`) and the
outputs whose bands are drawn, so memory grows with the draws, not with draws x
samples. The analysis (bands, rank correlations, shares of variance) is numpy on
the host; the files are written atomically.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import jax.numpy as jnp
import numpy as np

import twfbip_jax as tj
from twfbip_jax.ensembles.metrics import METRICS, applies, run_metrics
from twfbip_jax.structure.outputs import output_columns, output_table

from .output import save_figure, write_csv, write_json

BAND_PERCENTILES = (5.0, 50.0, 95.0)


@dataclass(frozen=True)
class Study:
    """What an ensemble runs: the scenario, model, options and horizon."""

    scenario: str
    model: tj.Model
    options: tj.SolverOptions
    t1: float
    n_samples: int
    band_outputs: tuple[str, ...] = ("theta1", "w1_tip", "X")


def _reducer(model: tj.Model, band_outputs: tuple[str, ...]):
    def reduce(sim, params):
        out = run_metrics(sim, params, model)
        out["bands"] = output_columns(sim, band_outputs)
        return out

    return reduce


def ensemble_bytes(study: Study, base: tj.Params, n_draws: int, chunk_size: int, n_devices: int,
                   n_drawn: int = 0) -> int:
    """Memory [bytes] an ensemble of `n_draws` of `base` holds at once, estimated before
    any draw is made.

    The runs in flight: `chunk_size` per device on `n_devices` devices (no more than
    the draws), each holding its whole `Simulation` before `reduce` keeps the metrics
    and bands (`outputs.output_bytes`, the estimate `twfbip simulate` refuses by).
    What is kept over all draws, three times over (the pieces per chunk, their stack,
    the gathered result): the metrics, the band outputs `(K, m)`, the success flag.
    The draws themselves: every parameter value twice (host and device) and the
    `n_drawn` varied values per draw that the metrics table lists, in float64.
    """
    from twfbip_jax.structure.outputs import output_bytes

    values = sum(int(np.size(getattr(base, k))) for k in tj.Params.names())
    per_call = min(chunk_size, -(-n_draws // n_devices)) * n_devices
    running = per_call * output_bytes(base.n_modes, study.n_samples)
    kept = 3 * 8 * n_draws * (len(METRICS) + study.n_samples * len(study.band_outputs) + 1)
    draws = 8 * n_draws * (2 * values + n_drawn)
    return running + kept + draws


def run_ensemble(study: Study, draws: tj.Params, *, chunk_size: int = 64, progress: bool = True) -> dict:
    """Metrics `(n,)` per name and band outputs `(n, K, m)` of every draw."""
    sc = tj.get_scenario(study.scenario)
    result = tj.simulate_ensemble(
        draws, sc.piezo(study.t1), sc.motor(), model=study.model, options=study.options, t1=study.t1,
        n_samples=study.n_samples, chunk_size=chunk_size, progress=progress, reduce=_reducer(study.model, study.band_outputs),
    )
    return {k: np.asarray(v) for k, v in result.items()}


def ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 0..n-1 of a 1-D array (ties by order: draws are continuous)."""
    r = np.empty(x.shape[0])
    r[np.argsort(x, kind="stable")] = np.arange(x.shape[0])
    return r


def sensitivity(drawn: dict[str, np.ndarray], metrics: dict[str, np.ndarray]) -> dict:
    """Spearman rank correlation of each metric with each varied parameter, and each
    parameter's share of the metric's variance (squared standardised rank-regression
    coefficients: they sum to the rank regression's R^2, the share the parameters
    explain together when the metric is monotone in them)."""
    names = list(drawn)
    if not names:
        return {}
    R = np.stack([ranks(drawn[n]) for n in names], axis=1)
    R = (R - R.mean(0)) / np.where(R.std(0) > 0, R.std(0), 1.0)
    out = {}
    for metric, values in metrics.items():
        ok = np.isfinite(values)
        if ok.sum() < 3 or np.ptp(values[ok]) == 0:
            out[metric] = {"rank_correlation": {n: None for n in names}, "variance_share": {n: None for n in names},
                           "r_squared": None}
            continue
        y = ranks(values[ok])
        y = (y - y.mean()) / y.std()
        X = R[ok]
        rho = (X * y[:, None]).mean(0)
        beta, *_ = np.linalg.lstsq(X, y, rcond=None)
        fitted = X @ beta
        r2 = float(1 - np.sum((y - fitted) ** 2) / np.sum(y**2))
        out[metric] = {"rank_correlation": dict(zip(names, rho.tolist())),
                       "variance_share": dict(zip(names, (beta**2).tolist())), "r_squared": r2}
    return out


def bands(t: np.ndarray, values: np.ndarray, names: Sequence[str]) -> dict[str, np.ndarray]:
    """`BAND_PERCENTILES` over the draws of each band output `(n, K, m)`, NaN-aware (falls)."""
    cols = {"t_s": t}
    with np.errstate(all="ignore"):
        for j, name in enumerate(names):
            q = np.nanpercentile(values[:, :, j], BAND_PERCENTILES, axis=0) if np.isfinite(values[:, :, j]).any() \
                else np.full((len(BAND_PERCENTILES), t.size), np.nan)
            for p, row in zip(BAND_PERCENTILES, q):
                cols[f"{name}_p{p:g}"] = row
    return cols


def applicable_metrics(rig, names: Sequence[str] = tuple(METRICS)) -> tuple[str, ...]:
    """The metrics among `names` that mean something on `rig` (the clamped rig: no travel, tilt,
    heading or fall)."""
    return tuple(k for k in names if applies(k, rig))


def figure_title(study: Study, n: int, runs: str, varied: Sequence[str]) -> str:
    """What an ensemble figure shows: scenario, rig, number of runs and what varied."""
    shown = ", ".join(varied[:6]) + (f" and {len(varied) - 6} more" if len(varied) > 6 else "")
    return (f"{study.scenario} on the {study.model.rig.name} rig, {study.model.basis_name} basis: "
            f"{n} {runs}, varied {shown or 'nothing'}")


def plot_bands(path, cols: dict[str, np.ndarray], names: Sequence[str], title: str):
    """Per output, the median with its 5-95 % band (left) and the band about the median
    (right: `p5 - p50` and `p95 - p50`), where a spread small beside the signal shows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    units = output_table(8)
    fig, axes = plt.subplots(len(names), 2, figsize=(11.0, 2.5 * len(names) + 0.6), squeeze=False,
                             constrained_layout=True)
    t = cols["t_s"]
    for (ax, spread), name in zip(axes, names):
        lo, mid, hi = (cols[f"{name}_p{p:g}"] for p in BAND_PERCENTILES)
        unit = units[name].unit
        ax.fill_between(t, lo, hi, color="tab:blue", alpha=0.25, label="5-95 % of the runs")
        ax.plot(t, mid, color="tab:blue", label="median")
        ax.set_ylabel(f"{name} [{unit}]")
        spread.fill_between(t, lo - mid, hi - mid, color="tab:blue", alpha=0.25, label="5-95 % band")
        spread.plot(t, lo - mid, color="tab:blue", linewidth=0.8, linestyle="--", label="5 % - median")
        spread.plot(t, hi - mid, color="tab:blue", linewidth=0.8, label="95 % - median")
        spread.axhline(0.0, color="0.4", linewidth=0.6)
        spread.set_ylabel(f"{name} - median [{unit}]")
        for a in (ax, spread):
            a.set_xlabel("time t [s]")
            a.grid(alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=8)
    axes[0, 1].legend(loc="best", fontsize=8)
    axes[0, 0].set_title("median and 5-95 % band", fontsize=9)
    axes[0, 1].set_title("the band about the median", fontsize=9)
    fig.suptitle(title, fontsize=10)
    save_figure(fig, path, cols)


def write_results(out: Path, study: Study, drawn: dict[str, np.ndarray], result: dict, summary_extra: dict,
                  *, runs: str = "draws") -> dict:
    """`metrics.csv`, `bands.csv`/`bands.png`, `summary.json` into `out`; returns the summary.

    Only the metrics that apply to the study's rig are kept (`applicable_metrics`); `runs`
    names the runs in the figure and the summary (`draws`, or `grid points` of a sweep).
    """
    out = Path(out)
    metrics = {k: result[k] for k in applicable_metrics(study.model.rig)}
    n = next(iter(metrics.values())).shape[0]
    cols = {"draw" if runs == "draws" else "point": np.arange(n)}
    cols.update({f"param_{k}": v for k, v in drawn.items()})
    cols.update(metrics)
    write_csv(out / "metrics.csv", cols)
    t = np.linspace(0.0, study.t1, study.n_samples)
    band_cols = bands(t, result["bands"], study.band_outputs)
    plot_bands(out / "bands.png", band_cols, study.band_outputs, figure_title(study, n, runs, list(drawn)))
    stats = {}
    for k, v in metrics.items():
        finite = v[np.isfinite(v)]
        stats[k] = {"unit": METRICS[k][0], "description": METRICS[k][1], "n_finite": int(finite.size),
                    **({"mean": float(finite.mean()), "std": float(finite.std()),
                        **{f"p{p:g}": float(np.percentile(finite, p)) for p in BAND_PERCENTILES}} if finite.size else {})}
    summary = {
        "scenario": study.scenario, "rig": study.model.rig.name, "basis": study.model.basis_name,
        "solver": study.options.describe(), "t1_s": study.t1, "n_samples": study.n_samples, "n_draws": n,
        "runs": runs, "varied": list(drawn), "metrics": stats,
        **({"fraction_fell": float(np.mean(metrics["fell"]))} if "fell" in metrics else {}),
        "sensitivity": sensitivity(drawn, metrics), "band_outputs": list(study.band_outputs),
        "files": ["summary.json", "metrics.csv", "bands.png", "bands.csv"], **summary_extra,
    }
    write_json(out / "summary.json", summary)
    return summary


# --- grid sweeps ---------------------------------------------------------------------------

@dataclass(frozen=True)
class GridAxis:
    """`NAME=lo:hi:count` (NAME may be an element, `zeta[0,1]`): `count` evenly spaced values."""

    name: str
    index: tuple[int, ...] | None
    values: np.ndarray

    @property
    def label(self) -> str:
        return self.name if self.index is None else f"{self.name}[{','.join(map(str, self.index))}]"


def grid_draws(base: tj.Params, axes: Sequence[GridAxis]) -> tuple[tj.Params, dict[str, np.ndarray]]:
    """Every combination of the axes' values (the first axis slowest), stacked like draws."""
    combos = np.asarray(list(itertools.product(*[a.values for a in axes])))
    n = combos.shape[0]
    fields = {k: np.broadcast_to(np.asarray(getattr(base, k), dtype=float), (n,) + np.shape(getattr(base, k))).copy()
              for k in tj.Params.names()}
    drawn = {}
    for j, a in enumerate(axes):
        if a.name not in fields:
            raise tj.ParameterError(f"unknown parameter {a.name!r}; valid names: {', '.join(tj.Params.names())}")
        target = (slice(None),) + (a.index or ())
        try:
            fields[a.name][target] = combos[:, j].reshape((n,) + (1,) * (fields[a.name][target].ndim - 1))
        except (IndexError, ValueError):
            raise tj.ParameterError(f"{a.label}: index out of range for {a.name!r} of shape {np.shape(getattr(base, a.name))}") from None
        drawn[a.label] = combos[:, j]
    return tj.Params(**{k: jnp.asarray(v) for k, v in fields.items()}), drawn


def plot_grid(path, axes: Sequence[GridAxis], metrics: dict[str, np.ndarray], shown: Sequence[str], *,
              title: str | None = None):
    """One line plot per metric (one axis) or one heat map per metric (two axes), under `title`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    units = {k: unit for k, (unit, _) in METRICS.items()}
    fig, panels = plt.subplots(1, len(shown), figsize=(4.2 * len(shown), 3.6), constrained_layout=True)
    panels = np.atleast_1d(panels)
    cols = {}
    if len(axes) == 1:
        x = axes[0].values
        cols[f"{axes[0].label}"] = x
        for ax, m in zip(panels, shown):
            ax.plot(x, metrics[m], marker="o")
            ax.set_xlabel(f"{axes[0].label} [{tj.Params.unit(axes[0].name)}]")
            ax.set_ylabel(f"{m} [{units[m]}]")
            ax.grid(alpha=0.3)
            cols[m] = metrics[m]
    else:
        a, b = axes
        for ax, m in zip(panels, shown):
            grid = metrics[m].reshape(a.values.size, b.values.size)
            im = ax.pcolormesh(b.values, a.values, grid, shading="nearest")
            ax.set_xlabel(f"{b.label} [{tj.Params.unit(b.name)}]")
            ax.set_ylabel(f"{a.label} [{tj.Params.unit(a.name)}]")
            ax.set_title(m, fontsize=9)
            fig.colorbar(im, ax=ax, label=f"{m} [{units[m]}]")
        combos = np.asarray(list(itertools.product(a.values, b.values)))
        cols = {a.label: combos[:, 0], b.label: combos[:, 1], **{m: metrics[m] for m in shown}}
    if title:
        fig.suptitle(title, fontsize=10)
    save_figure(fig, path, cols)
