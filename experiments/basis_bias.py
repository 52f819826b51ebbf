"""The bias that the paper's uniform basis brings to identified damping and piezo gains.

A clamped-rig log is made with the near-exact model (stepped basis, `n_true` modes,
paper parameters): the tip deflections of both beams under a 1 V linear chirp over
the first two modes' band. It is then fitted by least squares (sysid's
Levenberg-Marquardt, `sysid.solvers.lm.solve`, forward-mode Jacobians through `simulate`)
with a 2-mode model:

- `uniform`, free `zeta` (2x2) and `gamma` (2): the paper's model, whose bias is the question;
- `uniform+E_b`: the same with the beam modulus free too, which lets the fit move the
  resonances onto the log's (what an identification would do in practice);
- `stepped`, free `zeta` and `gamma`: the control, the truncation error of the exact basis.

The log has no noise: the fitted changes are pure model-form bias. Starting point: the
true values. The fit stops as sysid's does, when the Gauss-Newton step is below 0.1
standard errors, the errors taken from the misfit as if it were noise: the remaining
step then changes the estimate far less than the bias it measures.

    twfbip study basis-bias --out DIR

writes `DIR/basis_bias.md` and `DIR/basis_bias.json`.
"""

from __future__ import annotations

import sys
import time

import diffrax
import equinox as eqx
import jax.numpy as jnp
import numpy as np

from sysid.solvers.lm import ForwardJacobian, solve
from twfbip_jax.structure.model import Model
from twfbip_jax.integration.options import SolverOptions
from twfbip_jax.physics.params import Params
from twfbip_jax.inputs.signals import LinearChirp
from twfbip_jax.integration.simulate import simulate

# Forward mode: the fit's Jacobian has few columns and many rows.
FORWARD = SolverOptions(adjoint=diffrax.ForwardMode())

FITS = {  # name: (basis, modulus free)
    "uniform": ("uniform", False),
    "uniform+E_b": ("uniform", True),
    "stepped": ("stepped", False),
}


def make_log(params: Params, n_true: int, t1: float, rate_hz: float, f1_hz: float):
    """`(ts, tips (K, 2), chirp)` from the stepped-basis model with `n_true` modes."""
    chirp = LinearChirp(1.0, 1.0, f1_hz, duration=t1)
    ts = jnp.linspace(0.0, t1, int(round(t1 * rate_hz)) + 1)
    sim = simulate(params.with_modes(n_true), chirp, model=Model.from_names("clamped", "stepped"),
                   options=SolverOptions(max_steps=1_000_000), t1=t1, ts=ts)
    return ts, np.asarray(sim.tip_deflection), chirp


def _model_params(z, base: Params, free_modulus: bool) -> Params:
    """`z = (log zeta (4), gamma / gamma_true (2), [log(E_b / E_b_true)])`."""
    zeta = jnp.exp(z[:4]).reshape(2, 2)
    gamma = z[4:6] * base.gamma
    E_b = base.E_b * jnp.exp(z[6]) if free_modulus else base.E_b
    return eqx.tree_at(lambda p: (p.zeta, p.gamma, p.E_b), base, (zeta, gamma, E_b))


def fit(ts, tips, chirp, truth: Params, basis: str, free_modulus: bool, t1: float, max_steps: int = 200) -> dict:
    """Least-squares fit of a 2-mode model to the log's tip deflections."""
    base = truth.with_modes(2)
    scale = float(np.sqrt(np.mean(tips**2)))
    target = jnp.asarray(tips)

    def residuals(z, _):
        sim = simulate(_model_params(z, base, free_modulus), chirp, model=Model.from_names("clamped", basis),
                       options=FORWARD, t1=t1, ts=ts, check=False)
        return ((sim.tip_deflection - target) / scale).ravel()

    z0 = jnp.concatenate([jnp.log(base.zeta.ravel()), jnp.ones(2)] + ([jnp.zeros(1)] if free_modulus else []))
    start = time.perf_counter()
    sol = solve(ForwardJacobian(residuals), z0, n_samples=target.size, max_steps=max_steps)
    z, r = sol.z[0], sol.r[0]
    r0 = residuals(z0, None)
    fitted = _model_params(z, base, free_modulus)
    out = {
        "basis": basis,
        "free": ["zeta", "gamma"] + (["E_b"] if free_modulus else []),
        "zeta": np.asarray(fitted.zeta).tolist(),
        "gamma_N_m_per_V": np.asarray(fitted.gamma).tolist(),
        "zeta_change_rel": (np.asarray(fitted.zeta) / np.asarray(base.zeta) - 1).tolist(),
        "gamma_change_rel": (np.asarray(fitted.gamma) / np.asarray(base.gamma) - 1).tolist(),
        "E_b_change_rel": float(fitted.E_b / base.E_b - 1),
        # Normalised RMS misfit (0 = exact), at the truth and at the optimum.
        "nrmse_at_truth": float(jnp.sqrt(jnp.mean(r0**2))),
        "nrmse_fitted": float(jnp.sqrt(jnp.mean(r**2))),
        "steps": int(sol.steps[0]),
        "converged": bool(sol.converged()[0]),
        "seconds": time.perf_counter() - start,
    }
    return out


def _pct(x: float) -> str:
    return f"{100 * x:+.1f} %"


def markdown(data: dict) -> str:
    truth = data["truth"]
    lines = [
        "### Bias of the 2-mode fits (clamped rig, log from the stepped basis)",
        "",
        f"Log: stepped basis, n = {data['n_true']}, paper parameters (zeta = {truth['zeta'][0]}, "
        f"gamma = {truth['gamma_N_m_per_V'][0]:.4g} N m/V), 1 V linear chirp 1-{data['f1_hz']:g} Hz over "
        f"{data['t1_s']:g} s, tip deflections of both beams at {data['rate_hz']:g} Hz, no noise. "
        "Changes are relative to the true values; NRMSE is the RMS misfit over the log's RMS.",
        "",
        "| fit | free | zeta_11 | zeta_12 | zeta_21 | zeta_22 | gamma_1 | gamma_2 | E_b | NRMSE truth -> fit | steps |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in data["fits"].items():
        z = np.asarray(r["zeta_change_rel"]).ravel()
        g = r["gamma_change_rel"]
        E = _pct(r["E_b_change_rel"]) if "E_b" in r["free"] else "fixed"
        conv = "" if r["converged"] else " (not converged)"
        lines.append(
            f"| {name} | {', '.join(r['free'])} | " + " | ".join(_pct(v) for v in z)
            + f" | {_pct(g[0])} | {_pct(g[1])} | {E} | {r['nrmse_at_truth']:.3f} -> {r['nrmse_fitted']:.3f} | "
            f"{r['steps']}{conv} |"
        )
    return "\n".join(lines) + "\n"


def run(n_true: int = 6, t1: float = 6.0, rate_hz: float = 400.0, f1_hz: float = 50.0,
        fits=tuple(FITS), max_steps: int = 200, progress: bool = True) -> tuple[str, dict]:
    truth = Params.paper(n_true)
    ts, tips, chirp = make_log(truth, n_true, t1, rate_hz, f1_hz)
    data = {
        "n_true": n_true, "t1_s": t1, "rate_hz": rate_hz, "f1_hz": f1_hz,
        "truth": {"zeta": np.asarray(truth.zeta[:, :2]).tolist(), "gamma_N_m_per_V": np.asarray(truth.gamma).tolist()},
        "fits": {},
    }
    for name in fits:
        basis, free_modulus = FITS[name]
        if progress:
            print(f"fitting {name} ...", file=sys.stderr, flush=True)
        data["fits"][name] = fit(ts, tips, chirp, truth, basis, free_modulus, t1, max_steps)
        if progress:
            r = data["fits"][name]
            print(f"  {name}: {r['steps']} steps, {r['seconds']:.0f} s, NRMSE {r['nrmse_fitted']:.4f}",
                  file=sys.stderr, flush=True)
    return markdown(data), data
