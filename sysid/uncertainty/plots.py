"""Figures of the uncertainty tools: profiles with their intervals (matplotlib, Agg backend)."""

from __future__ import annotations

import math
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from twfbip_jax.physics.params import Params  # noqa: E402

from sysid.results.plots import save_figure  # noqa: E402
from sysid.uncertainty.profile import Profile  # noqa: E402


def _unit(label: str) -> str:
    name = label.split("[")[0]
    return Params.unit(name) if name in Params.names() else "SI unit"


def profile_figure(profile: Profile):
    """One panel per value: the profile `q`, the threshold, the profile interval (shaded) and the
    Wald interval with its quadratic (dashed)."""
    n = len(profile.profiles)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.3 * rows + 0.6), squeeze=False, layout="constrained")
    for ax, p in zip(axes.ravel(), profile.profiles):
        ax.plot(p.values, p.q, "o-", ms=3, color="C0", label="profile")
        ax.axhline(profile.threshold, color="0.3", lw=0.8, ls=":", label=f"threshold {profile.threshold:.2f}")
        lo, hi = p.interval
        left = lo if lo is not None else np.min(p.values)
        right = hi if hi is not None else np.max(p.values)
        ax.axvspan(left, right, color="C0", alpha=0.12, label="profile interval")
        if np.all(np.isfinite(p.wald)):
            se = (p.wald[1] - p.wald[0]) / (2 * np.sqrt(profile.threshold))
            v = np.linspace(min(p.values.min(), p.wald[0]), max(p.values.max(), p.wald[1]), 200)
            ax.plot(v, ((v - p.estimate) / se) ** 2, "--", lw=1.0, color="C3", label="Wald (quadratic)")
            for w in p.wald:
                ax.axvline(w, color="C3", lw=0.8, ls="--")
        ax.set_ylim(-0.2, max(1.6 * profile.threshold, float(np.nanmin([np.nanmax(p.q), 4 * profile.threshold]))))
        ax.set_xlabel(f"{p.label} [{_unit(p.label)}]")
        ax.set_ylabel("2 (cost - cost at estimate) [-]")
        ax.set_title(f"{p.label}: {p.verdict.split(':')[0]}", fontsize=9)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="outside lower center", ncol=2, fontsize=8)
    fig.suptitle(f"profile likelihood, {profile.level:.0%} intervals", fontsize=10)
    return fig


def plot_profile(profile: Profile, path: str | os.PathLike) -> None:
    """Write `profile_figure` to `path` (format from the extension), atomically."""
    save_figure(profile_figure(profile), path)


def corner_figure(labels, samples, estimate=None, stderr=None, max_points: int = 2000):
    """Pairwise scatter of posterior draws under per-value histograms; the fit's estimate and its
    Wald normal density where given."""
    samples = np.asarray(samples, dtype=float)
    p = samples.shape[1]
    step = max(1, len(samples) // max_points)
    fig, axes = plt.subplots(p, p, figsize=(2.3 * p + 0.8, 2.3 * p + 0.6), squeeze=False, layout="constrained")
    for i in range(p):
        for j in range(p):
            ax = axes[i, j]
            if j > i:
                ax.set_visible(False)
                continue
            if i == j:
                ax.hist(samples[:, i], bins=40, density=True, color="C0", alpha=0.6, label="posterior draws")
                if estimate is not None and stderr is not None and np.isfinite(stderr[i]) and stderr[i] > 0:
                    v = np.linspace(samples[:, i].min(), samples[:, i].max(), 200)
                    ax.plot(v, np.exp(-0.5 * ((v - estimate[i]) / stderr[i]) ** 2) / (np.sqrt(2 * np.pi) * stderr[i]),
                            color="C3", lw=1.0, label="fit (Wald)")
                ax.set_ylabel(f"density [1/{_unit(labels[i])}]", fontsize=7)
            else:
                ax.plot(samples[::step, j], samples[::step, i], ".", ms=1.5, color="C0", alpha=0.4)
                if estimate is not None:
                    ax.plot(estimate[j], estimate[i], "x", color="C3", ms=6)
                ax.set_ylabel(f"{labels[i]} [{_unit(labels[i])}]", fontsize=7)
            ax.set_xlabel(f"{labels[j]} [{_unit(labels[j])}]", fontsize=7)
            ax.tick_params(labelsize=6)
    fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="outside lower center", ncol=2, fontsize=8)
    fig.suptitle("posterior draws (NUTS)", fontsize=10)
    return fig


def plot_corner(labels, samples, path, estimate=None, stderr=None) -> None:
    """Write `corner_figure` to `path`, atomically."""
    save_figure(corner_figure(labels, samples, estimate, stderr), path)
