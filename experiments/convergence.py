"""Convergence of the assumed-modes beam in the number of modes, both bases, against FE.

For `n = 1..n_max` and the `uniform` (paper) and `stepped` (exact two-segment) bases:
the first three clamped-rig frequencies (one beam's; the rig's two beams are alike)
and the static tip gain per volt of the patch (`K q = gamma W'(L_p)`, tip `W(L) q`),
against the finite-element beam of `experiments/fe_beam.py`. Also the frequency shift
that the self-weight stiffness brings to the upright beam (model and FE).

    twfbip study convergence --out DIR

writes `DIR/convergence.md`, `DIR/convergence.json` and `DIR/convergence.png`;
`convergence_table()` gives the markdown and the data for the reproduce report.
"""

from __future__ import annotations

import functools
import math
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from twfbip_jax.physics.integrals import modal_integrals
from twfbip_jax.analysis.linearize import natural_frequencies
from twfbip_jax.structure.model import BASES, Model
from twfbip_jax.physics.params import Params

from .fe_beam import FEBeam, fe_frequencies_hz, fe_tip_per_moment
from .output import save_figure

N_FREQ = 3  # frequencies tabulated per beam


@functools.partial(jax.jit, static_argnums=(1,))
def _static_tip_per_volt(params: Params, basis: str):
    """Tip deflection per patch volt [m/V] of beam 1 at static equilibrium, clamped rig."""
    I = modal_integrals(params, BASES[basis]())
    q = jnp.linalg.solve(I.stiffness, params.gamma[0] * I.slope_at_patch)
    return I.tip @ q


def _beam_frequencies(params: Params, basis: str, self_weight: bool = False) -> np.ndarray:
    """One beam's frequencies [Hz] on the clamped rig (which has two equal beams)."""
    f = natural_frequencies(params, Model.from_names("clamped", basis, self_weight_stiffness=self_weight))["freq_hz"]
    return np.asarray(f[0::2])


def _padded(values, length: int) -> list[float]:
    v = [float(x) for x in values[:length]]
    return v + [math.nan] * (length - len(v))


def compute(params: Params | None = None, n_max: int = 8, n_elements: int = 300,
            self_weight_n: int = 4, progress: bool = True) -> dict:
    """All the numbers of the study, as plain JSON-able Python."""
    base = Params.paper(2) if params is None else params
    beam = FEBeam.from_params(base)
    gamma = float(base.gamma[0])
    fe_f = fe_frequencies_hz(beam, N_FREQ, n_elements)
    fe_f_coarse = fe_frequencies_hz(beam, N_FREQ, n_elements // 2)
    fe_tip = gamma * fe_tip_per_moment(beam)
    g = float(base.g)
    fe_f_weight = fe_frequencies_hz(beam, N_FREQ, n_elements, g_axial=g)
    data = {
        "n": list(range(1, n_max + 1)),
        "gamma_N_m_per_V": gamma,
        "fe": {
            "n_elements": n_elements,
            "freq_hz": fe_f.tolist(),
            # Hermite cubics converge as h^4: the error of the fine mesh is ~1/15 of the step.
            "freq_rel_error_estimate": (np.abs(fe_f_coarse / fe_f - 1) / 15).tolist(),
            "tip_gain_m_per_V": fe_tip,
        },
    }
    jobs = [(basis, n) for basis in BASES for n in data["n"]]
    rows = {basis: {"freq_hz": [], "tip_gain_m_per_V": []} for basis in BASES}
    for basis, n in tqdm(jobs, desc="modal models", disable=not progress, file=sys.stderr):
        p = base.with_modes(n)
        rows[basis]["freq_hz"].append(_padded(_beam_frequencies(p, basis), N_FREQ))
        rows[basis]["tip_gain_m_per_V"].append(float(_static_tip_per_volt(p, basis)))
    for basis in BASES:
        f = np.asarray(rows[basis]["freq_hz"])
        tip = np.asarray(rows[basis]["tip_gain_m_per_V"])
        rows[basis]["freq_rel_error"] = (f / fe_f - 1).tolist()
        rows[basis]["tip_rel_error"] = (tip / fe_tip - 1).tolist()
    data.update(rows)

    weight = {"n": self_weight_n, "g_m_per_s2": g,
              "fe": {"freq_hz_off": fe_f.tolist(), "freq_hz_on": fe_f_weight.tolist(),
                     "shift_rel": (fe_f_weight / fe_f - 1).tolist()}}
    p = base.with_modes(self_weight_n)
    for basis in tqdm(BASES, desc="self-weight", disable=not progress, file=sys.stderr):
        off = _padded(_beam_frequencies(p, basis), N_FREQ)
        on = _padded(_beam_frequencies(p, basis, self_weight=True), N_FREQ)
        weight[basis] = {"freq_hz_off": off, "freq_hz_on": on,
                         "shift_hz": (np.subtract(on, off)).tolist(),
                         "shift_rel": (np.divide(on, off) - 1).tolist()}
    data["self_weight"] = weight
    return data


def _pct(x: float) -> str:
    """A relative error in percent, readable from 1e-10 % to 100 %."""
    if not np.isfinite(x):
        return "-"
    v = 100 * x
    return f"{v:+.2f} %" if abs(v) >= 0.01 else f"{v:+.1e} %"


def _hz(x: float) -> str:
    return "-" if not np.isfinite(x) else f"{x:.4f}"


def markdown(data: dict) -> str:
    """The study as markdown tables."""
    fe = data["fe"]
    head = "| basis | n | " + " | ".join(f"f{k + 1} [Hz] | err f{k + 1}" for k in range(N_FREQ)) + \
        " | tip gain [um/V] | err gain |"
    rule = "|" + "---|" * (3 + 2 * N_FREQ + 1)
    lines = [
        "### Convergence in the number of modes (clamped rig, one beam)",
        "",
        f"Reference: Euler-Bernoulli finite elements, {fe['n_elements']} Hermite cubic elements with a node at "
        f"`L_p` (relative error of the FE frequencies below {max(fe['freq_rel_error_estimate']):.0e}; its static "
        "tip deflection under the patch moment is exact). Tip gain: static tip deflection per patch volt, "
        f"`gamma = {data['gamma_N_m_per_V']:.4g} N m/V`. Errors are relative to the FE values.",
        "",
        head,
        rule,
        "| FE | - | " + " | ".join(f"{_hz(f)} | " for f in fe["freq_hz"]) + f" | {1e6 * fe['tip_gain_m_per_V']:.4f} | |",
    ]
    for basis in BASES:
        b = data[basis]
        for i, n in enumerate(data["n"]):
            cells = []
            for k in range(N_FREQ):
                cells += [_hz(b["freq_hz"][i][k]), _pct(b["freq_rel_error"][i][k])]
            lines.append(f"| {basis} | {n} | " + " | ".join(cells)
                         + f" | {1e6 * b['tip_gain_m_per_V'][i]:.4f} | {_pct(b['tip_rel_error'][i])} |")
    lines += ["", *convergence_notes(data)]
    w = data["self_weight"]
    lines += [
        "",
        f"### Frequency shift from the self-weight stiffness (upright beam, g = {w['g_m_per_s2']:g} m/s^2, n = {w['n']})",
        "",
        "| mode | FE off [Hz] | FE on [Hz] | FE shift | uniform shift | stepped shift | stepped on [Hz] |",
        "|---|---|---|---|---|---|---|",
    ]
    for k in range(N_FREQ):
        lines.append(
            f"| {k + 1} | {_hz(w['fe']['freq_hz_off'][k])} | {_hz(w['fe']['freq_hz_on'][k])} | "
            f"{_pct(w['fe']['shift_rel'][k])} | {_pct(w['uniform']['shift_rel'][k])} | "
            f"{_pct(w['stepped']['shift_rel'][k])} | {_hz(w['stepped']['freq_hz_on'][k])} |"
        )
    return "\n".join(lines) + "\n"


def convergence_notes(data: dict) -> list[str]:
    """What the table's uneven rows are, from its own numbers (both are how the series
    converge, not errors: the stepped basis's stiffness is diagonal to round-off).

    - A uniform-basis frequency that a mode leaves nearly unchanged while the next one
      moves it: smooth uniform modes cannot form the stepped beam's curvature jump at
      `L_p`, and how much mode `k` helps depends on how its curvature meets that step,
      so the convergence is slow and uneven.
    - A tip-gain error that changes sign: the static tip gain is the truncated modal
      series `sum_i W_i(L) gamma W_i'(L_p) / k_i`, whose terms' signs follow where the
      patch end lies on each mode; the partial sums cross the FE value instead of
      approaching it from one side, so a tiny error at one `n` is a crossing.
    """
    notes = []
    n = data["n"]
    f1 = np.asarray(data["uniform"]["freq_hz"])[:, 0]
    steps = np.abs(np.diff(f1) / f1[:-1])
    for i in range(len(steps) - 1):
        if steps[i] < 0.05 * steps[i + 1]:
            notes.append(
                f"- *uniform f1 at n = {n[i]} and {n[i + 1]}*: mode {n[i + 1]} lowers f1 by only {steps[i]:.1e} "
                f"(relative), mode {n[i + 2]} by {steps[i + 1]:.1e}. The uniform modes are smooth and cannot form the "
                "curvature jump of the stepped beam at `L_p`; what each adds depends on how its curvature meets "
                "that step, so the convergence is slow and uneven, not an error.")
            break
    gain = np.asarray(data["stepped"]["tip_rel_error"])
    crossings = [i for i in range(len(gain) - 1) if np.sign(gain[i]) != np.sign(gain[i + 1])]
    if crossings:
        k = int(np.argmin(np.abs(gain)))
        f = np.asarray(data["stepped"]["freq_hz"], dtype=float)
        full = f[N_FREQ - 1:]  # the rows with all tabulated frequencies
        drift = float(np.nanmax(np.abs(full / full[-1] - 1))) if full.size else math.nan
        steady = (f"(its f1-f{N_FREQ} change by at most {drift:.0e} from n = {n[N_FREQ - 1]} on)"
                  if len(n) > N_FREQ else "")
        notes.append(
            f"- *stepped tip gain*: the error changes sign between n = "
            f"{', '.join(f'{n[i]} and {n[i + 1]}' for i in crossings)}. The stepped modes are the beam's own"
            f"{' ' + steady if steady else ''}, so the only error is the "
            "truncation of the static response's modal series `sum_i W_i(L) gamma W_i'(L_p) / k_i`. Its terms' "
            "signs follow where the patch end lies on each mode, so the partial sums cross the FE value: the "
            f"{_pct(gain[k])} at n = {n[k]} is such a crossing"
            + (f", which the next term ({_pct(gain[k + 1] - gain[k])} of the gain) takes away again."
               if k + 1 < len(gain) else "."))
    return notes


def convergence_table(params: Params | None = None, n_max: int = 8, n_elements: int = 300,
                      self_weight_n: int = 4, progress: bool = True) -> tuple[str, dict]:
    """`(markdown, data)` of the convergence study (see the module docstring)."""
    data = compute(params, n_max=n_max, n_elements=n_elements, self_weight_n=self_weight_n, progress=progress)
    return markdown(data), data


def plot(data: dict, path: str | os.PathLike) -> None:
    """Frequency errors (log) and tip gain versus n, both bases, FE for reference."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = np.asarray(data["n"])
    fig, (ax_f, ax_g) = plt.subplots(1, 2, figsize=(11, 4.3), constrained_layout=True)
    colors = ("tab:blue", "tab:orange", "tab:green")
    for k in range(N_FREQ):
        for basis, style, marker in (("uniform", "-", "o"), ("stepped", "--", "s")):
            err = np.abs(np.asarray(data[basis]["freq_rel_error"])[:, k])
            ax_f.semilogy(n, err, style, marker=marker, color=colors[k], ms=4,
                          label=f"mode {k + 1}, {basis}")
    # The band is the FE reference's own error estimate (the largest over the tabulated
    # modes), the number the table's caption gives: a modal error inside it cannot be told
    # from the reference's.
    floor = max(max(data["fe"]["freq_rel_error_estimate"]), 1e-13)
    ax_f.axhspan(1e-16, floor, color="0.88", zorder=0)
    ax_f.text(n[0], 2e-14, f"grey: below the FE reference's own error (estimated {floor:.0e}):\n"
              "the stepped basis is exact to this level", ha="left", va="bottom", fontsize=8, color="0.3")
    ax_f.set_ylim(1e-14, 1.0)
    ax_f.set_xlabel("number of modes n [-]")
    ax_f.set_ylabel("|relative error| of frequency vs FE [-]")
    ax_f.set_title("First three clamped-rig frequencies")
    ax_f.legend(fontsize=7, ncol=2, loc="center right")
    ax_f.grid(True, which="major", alpha=0.3)

    fe_gain = 1e6 * data["fe"]["tip_gain_m_per_V"]
    ax_g.axhline(fe_gain, color="k", lw=1, label=f"FE: {fe_gain:.3f} \u00b5m/V")
    for basis, style, marker in (("uniform", "-", "o"), ("stepped", "--", "s")):
        ax_g.plot(n, 1e6 * np.asarray(data[basis]["tip_gain_m_per_V"]), style, marker=marker, label=basis)
    ax_g.set_xlabel("number of modes n [-]")
    ax_g.set_ylabel("static tip deflection per volt [\u00b5m/V]")
    ax_g.set_title("Static tip gain of the patch")
    ax_g.legend(fontsize=8)
    ax_g.grid(True, alpha=0.3)
    for ax in (ax_f, ax_g):
        ax.set_xticks(n)
    # The plotted numbers beside the figure, as for every figure of `reproduce`.
    columns = {"n_modes": n, "fe_tip_gain_um_per_V": [fe_gain]}
    for basis in ("uniform", "stepped"):
        for k in range(N_FREQ):
            columns[f"{basis}_mode{k + 1}_abs_rel_error"] = np.abs(np.asarray(data[basis]["freq_rel_error"])[:, k])
        columns[f"{basis}_tip_gain_um_per_V"] = 1e6 * np.asarray(data[basis]["tip_gain_m_per_V"])
    save_figure(fig, path, columns, dpi=130)
