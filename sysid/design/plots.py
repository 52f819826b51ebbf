"""The design's figure: the input, its spectrum against the baseline's, the predicted standard errors.

Top: each designed channel's samples (held). Middle: their amplitude spectra,
design and baseline chirp, with the modal frequencies marked. Bottom: the
relative standard error of every free value the fit will report, design against
the baseline chirp and the chirp over the modal band (log scale). matplotlib's Agg backend, written atomically.
"""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from twfbip_jax.files import atomic_path  # noqa: E402

from sysid.design.optimise import DesignResult  # noqa: E402


def plot_design(result: DesignResult, path: str | os.PathLike) -> None:
    s = result.setup
    t = s.t
    fig, (ax_u, ax_f, ax_s) = plt.subplots(3, 1, figsize=(9, 10), constrained_layout=True)
    for c, name in enumerate(s.channels):
        ax_u.step(t, result.u[c], where="post", lw=0.6, label=f"{name} design")
    ax_u.set(xlabel="t [s]", ylabel="V", title=f"designed input (criterion {result.criterion}, zoh at "
                                                f"{1 / (t[1] - t[0]):g} Hz)")
    ax_u.legend(loc="upper right", fontsize=8)
    f = np.fft.rfftfreq(t.size, t[1] - t[0])
    for c, name in enumerate(s.channels):
        ax_f.semilogy(f, np.abs(np.fft.rfft(result.u[c])) * 2 / t.size, lw=0.8, label=f"{name} design")
        ax_f.semilogy(f, np.abs(np.fft.rfft(result.baseline[c])) * 2 / t.size, lw=0.6, alpha=0.6,
                      label=f"{name} baseline chirp")
    for m in s.band.modes:
        ax_f.axvline(m, color="k", lw=0.5, ls=":")
    ax_f.set(xlim=(0, 1.2 * s.band.hi), xlabel="frequency [Hz] (dotted: linearised modal frequencies)",
             ylabel="amplitude [V]", title="spectrum")
    ax_f.legend(loc="upper right", fontsize=8)
    x = np.arange(len(s.labels))
    b, m = s.baseline_band, s.band
    ax_s.bar(x - 0.27, 100 * result.design.relative, 0.27, label="design")
    ax_s.bar(x, 100 * result.chirp.relative, 0.27, label=f"baseline chirp {b.lo:.3g}-{b.hi:.3g} Hz")
    ax_s.bar(x + 0.27, 100 * result.modal_chirp.relative, 0.27, label=f"chirp over the modal band {m.lo:.3g}-{m.hi:.3g} Hz")
    ax_s.set_yscale("log")
    ax_s.set_xticks(x, s.labels, rotation=30, fontsize=8)
    ax_s.set(ylabel="predicted standard error [% of value]", title="what the fit will report")
    ax_s.legend(fontsize=8)
    with atomic_path(path) as tmp:
        fig.savefig(tmp)
    plt.close(fig)
