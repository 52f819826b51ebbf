"""An independent SymPy + scipy model of the robot (docs/model.md): the project's peer.

The peer is a SymPy-derived model of the same physics integrated with scipy's
`solve_ivp` DOP853, which is what a Python user would otherwise write. It shares no
dynamics code with `twfbip_jax`:

- the clamped-free modes of the uniform beam are computed here (mpmath, 30 digits:
  roots of `1 + cos z cosh z = 0`, `W_i`, `W_i'`, `W_i''`), and every modal integral
  `int mu(x) x^a prod W_i^b_i dx` and `int EI(x) W_i'' W_k'' dx` by Gauss-Legendre
  quadrature on `[0, L_p]` and `[L_p, L]` (`mu`, `EI` piecewise constant);
- the kinetic and potential energies are written with SymPy exactly as docs/model.md writes
  them (wheel and base points, the beam material point `r_j(x)`), the beam integrals
  replaced monomial by monomial by symbols for the modal integrals, so one derivation
  serves every parameter set;
- `M(q)` is the Hessian of `T` in the rates, the remaining terms of Lagrange's
  equations are `dT/dq - (d(M q_dot)/dq) q_dot - dU/dq`, and the generalised forces
  come from the virtual works of docs/model.md (DC motors on the wheel spin, piezo moment
  pairs, modal damping);
- the no-slip constraint `A(q) q_dot = 0` is kept with a Lagrange multiplier: at
  every evaluation the KKT system `[[M, -A^T], [A, 0]] [q_ddot, lambda] =
  [F, -A_dot q_dot]` is solved with numpy (10 x 10 at n = 2);
- `sympy.lambdify(..., cse=True)` turns `M`, `F`, `A`, `A_dot q_dot` into one numpy
  function, and `scipy.integrate.solve_ivp(method="DOP853")` integrates.

Only plain numbers are taken from the project: the fields of `twfbip_jax.Params`
(the paper's table and the model's assumed values, and the draws of
`twfbip_jax.sample_params`), and the project's inputs (1 V piezo steps, the paper's
motor law) are re-implemented here. The side-by-side measurement is this file's `main`:

    PYTHONPATH=. python benchmarks/sympy_peer.py [--batches 1 64 1024] [--peer-draws 5]

prints the derivation time, the agreement of final states with `twfbip_jax.integration.simulate`
at rtol 1e-10, and the per-trajectory times of the peer and of the project (batches
through `throughput.py`'s compiled `vmap`), with their ratios.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass

import mpmath
import numpy as np
import sympy as sp
from scipy.integrate import solve_ivp

RTOL, ATOL = 1e-8, 1e-10  # the peer's settings (the project's defaults)
N_QUAD = 48  # Gauss-Legendre nodes per segment: the integrands are smooth on each
SIDES = ((0, 1), (1, -1))  # (index j - 1, s_j): right side s_1 = +1, left s_2 = -1


# --- the uniform clamped-free beam, independently ---------------------------------

@functools.lru_cache(maxsize=None)
def clamped_free_roots(n: int) -> tuple:
    """The first `n` roots `beta_i L` of `1 + cos z cosh z = 0`, as 30-digit mpmath numbers."""
    with mpmath.workdps(30):
        # cos z + 1/cosh z has the same roots and stays O(1); the i-th lies near (i - 1/2) pi.
        return tuple(mpmath.findroot(lambda z: mpmath.cos(z) + 1 / mpmath.cosh(z), (i - 0.5) * mpmath.pi)
                     for i in range(1, n + 1))


def mode_shapes(n: int, L: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`W_i(x)`, `W_i'(x)`, `W_i''(x)` (shape `(n, len(x))`) of the uniform clamped-free beam.

    `W = cosh bx - cos bx - sigma (sinh bx - sin bx)`, `sigma = (cosh bL + cos bL) /
    (sinh bL + sin bL)`. Evaluated in 30 digits: the hyperbolic and trigonometric
    parts cancel to ~e^{-bL} of their size, which float64 would lose at high modes.
    """
    out = np.empty((3, n, len(x)))
    with mpmath.workdps(30):
        for i, z in enumerate(clamped_free_roots(n)):
            beta = z / mpmath.mpf(L)
            sigma = (mpmath.cosh(z) + mpmath.cos(z)) / (mpmath.sinh(z) + mpmath.sin(z))
            for k, xk in enumerate(x):
                bx = beta * mpmath.mpf(float(xk))
                ch, c, sh, s = mpmath.cosh(bx), mpmath.cos(bx), mpmath.sinh(bx), mpmath.sin(bx)
                out[0, i, k] = float(ch - c - sigma * (sh - s))
                out[1, i, k] = float(beta * (sh + s - sigma * (ch - c)))
                out[2, i, k] = float(beta**2 * (ch + c - sigma * (sh + s)))
    return out[0], out[1], out[2]


def _gauss(a: float, b: float, m: int) -> tuple[np.ndarray, np.ndarray]:
    nodes, weights = np.polynomial.legendre.leggauss(m)
    half = (b - a) / 2
    return a + half * (nodes + 1), half * weights


# --- the derivation --------------------------------------------------------------

@dataclass
class Derivation:
    """The lambdified equations of motion at `n` modes and what feeds them.

    `terms(q, q_dot, params, inputs)` returns `(M, F, A, A_dot q_dot)` with
    `M q_ddot = F + A^T lambda`, `A q_ddot = -A_dot q_dot`. `params` follows
    `param_names`; the beam's modal integrals are the entries `J_a_b1_..._bn`,
    (`int mu x^a W_1^b_1 ... W_n^b_n dx` for the exponents in `beam_monomials`), `K_ik`
    (`int EI W_i'' W_k''`), `dW_i_Lp` (`W_i'(L_p)`) and the damping coefficients `c_ji`.
    `inputs` = `(V_1, V_2, V_a1, V_a2)`: piezo and motor voltages.
    """

    n: int
    param_names: list[str]
    beam_monomials: list[tuple[int, ...]]
    terms: object
    seconds_derive: float
    seconds_lambdify: float


def pythagoras(expr, angles):
    """`expr` expanded with every `sin(a)**k`, k >= 2, written as `sin(a)**(k % 2) (1 - cos(a)**2)**(k // 2)`.

    That reduces a polynomial in the sines and cosines modulo `sin^2 + cos^2 = 1`, so
    the `cos^2 phi + sin^2 phi` of the rotated velocities cancel exactly. `trigsimp` does
    the same but spends its time factoring (measured: a 26 s derivation at n = 1 and
    64 s at n = 2 against 1-6 s); unsimplified, the lambdified terms cost 150 us per
    evaluation against 60 us (n = 2, load 3-5).
    """
    sines = {sp.sin(angle) for angle in angles}

    def is_even_sine_power(e):
        return e.is_Pow and e.base in sines and e.exp.is_Integer and e.exp >= 2

    def rewrite(e):
        k = int(e.exp)
        return e.base ** (k % 2) * (1 - sp.cos(e.base.args[0]) ** 2) ** (k // 2)

    return sp.expand(sp.expand(expr).replace(is_even_sine_power, rewrite))


def derive(n: int, simplify: bool = True) -> Derivation:
    """Derive the model's equations of motion for `n` modes per beam with SymPy."""
    t_start = time.perf_counter()
    names = ["X", "Y", "phi", "theta1", "theta2"] + [f"q{j}{i}" for j in (1, 2) for i in range(1, n + 1)]
    q = sp.Matrix(sp.symbols(names, real=True))
    q_dot = sp.Matrix(sp.symbols([s + "_dot" for s in names], real=True))
    X, Y, phi = q[0], q[1], q[2]
    angles = (phi, q[3], q[4])
    g, r_w, a, m_w, m_b, I_wy, I_wz, I_by, I_bz, R_a, K_t, K_B, gamma1, gamma2 = sp.symbols(
        "g r_w a m_w m_b I_wy I_wz I_by I_bz R_a K_t K_B gamma1 gamma2", positive=True)
    gammas = (gamma1, gamma2)
    K = [[sp.Symbol(f"K_{min(i, k)}{max(i, k)}") for k in range(1, n + 1)] for i in range(1, n + 1)]
    dW_Lp = sp.symbols([f"dW_{i}_Lp" for i in range(1, n + 1)], real=True)
    c = [[sp.Symbol(f"c_{j}{i}", nonnegative=True) for i in range(1, n + 1)] for j in (1, 2)]
    V_piezo = sp.symbols("V_1 V_2", real=True)
    V_motor = sp.symbols("V_a1 V_a2", real=True)

    # Beam integrals: `x` and the mode values `W_i` at `x` are placeholders; each
    # monomial x^a prod W_i^b_i of an integrand becomes the symbol J[a, b...] for
    # int_0^L mu(x) x^a prod W_i(x)^b_i dx, computed numerically per parameter set.
    x = sp.Symbol("x", real=True)
    W = sp.symbols([f"W{i}" for i in range(1, n + 1)], real=True)
    monomial_symbols: dict[tuple[int, ...], sp.Symbol] = {}

    def beam_integral(integrand):
        poly = sp.Poly(sp.expand(integrand), x, *W)
        total = 0
        for monomial, coefficient in poly.terms():
            if monomial not in monomial_symbols:
                monomial_symbols[monomial] = sp.Symbol("J_" + "_".join(map(str, monomial)))
            total += coefficient * monomial_symbols[monomial]
        return total

    def velocity(point):  # r(q) has no explicit time dependence: v = (dr/dq) q_dot
        return point.jacobian(q) * q_dot

    e_f = sp.Matrix([sp.cos(phi), sp.sin(phi), 0])  # forward
    e_r = sp.Matrix([sp.sin(phi), -sp.cos(phi), 0])  # right
    e_Z = sp.Matrix([0, 0, 1])
    axle_centre = sp.Matrix([X, Y, r_w])

    T, U = sp.Integer(0), sp.Integer(0)
    alpha_dot = []
    for j, s in SIDES:
        theta, theta_dot = q[3 + j], q_dot[3 + j]
        beam_q = q[5 + j * n: 5 + (j + 1) * n]
        wheel = axle_centre + 2 * s * a * e_r  # eqs 3-4
        pivot = axle_centre + s * a * e_r  # eqs 5-6
        spin = (q_dot[0] * sp.cos(phi) + q_dot[1] * sp.sin(phi) + 2 * s * a * q_dot[2]) / r_w  # eqs 8-9
        alpha_dot.append(spin)
        v_wheel, v_pivot = velocity(wheel), velocity(pivot)
        T += (m_w / 2 * v_wheel.dot(v_wheel) + I_wy / 2 * spin**2 + I_wz / 2 * q_dot[2] ** 2
              + m_b / 2 * v_pivot.dot(v_pivot) + I_by / 2 * theta_dot**2 + I_bz / 2 * q_dot[2] ** 2)
        w = sum(W[i] * beam_q[i] for i in range(n))  # assumed modes, eqs 42-45
        material_point = pivot + (x * sp.sin(theta) + w * sp.cos(theta)) * e_f \
            + (x * sp.cos(theta) - w * sp.sin(theta)) * e_Z  # eqs 1-2
        v_beam = velocity(material_point)
        T += beam_integral(v_beam.dot(v_beam)) / 2  # eq 14: beam rotary inertia neglected
        U += sum(K[i][k] * beam_q[i] * beam_q[k] for i in range(n) for k in range(n)) / 2  # strain energy
        U += g * beam_integral(x * sp.cos(theta) - w * sp.sin(theta))  # beam weight (eq 16)
        # Wheels and bases move at constant height: their weight does no work.

    # Lagrange: d/dt(dT/dq_dot) - dT/dq + dU/dq = Q + A^T lambda, with p = dT/dq_dot = M q_dot.
    momentum = sp.Matrix([sp.diff(T, v) for v in q_dot])
    M = momentum.jacobian(q_dot)
    if simplify:
        # T's products of sines and cosines (cos^2 + sin^2 = 1) simplify away; that
        # makes the numeric function smaller, as a careful user would do.
        M = M.applyfunc(lambda e: pythagoras(e, angles))
        momentum = M * q_dot
    velocity_terms = momentum.jacobian(q) * q_dot  # (dM/dt) q_dot
    grad_T = sp.Matrix([sp.diff(T, v) for v in q])
    grad_U = sp.Matrix([sp.diff(U, v) for v in q])

    # Generalised forces from the virtual works (docs/model.md).
    Q = sp.zeros(len(names), 1)
    for j, s in SIDES:
        current = (V_motor[j] - K_B * alpha_dot[j]) / R_a  # DC motor, inductance neglected
        torque = K_t * current
        Q += torque * sp.Matrix([sp.diff(alpha_dot[j], v) for v in q_dot])  # dW = tau_j d alpha_j
        for i in range(n):
            k = 5 + j * n + i
            Q[k] += gammas[j] * V_piezo[j] * dW_Lp[i]  # dW = Gamma V_j d w_j'(L_p)
            Q[k] -= c[j][i] * q_dot[k]  # modal damping
    F = Q + grad_T - velocity_terms - grad_U
    if simplify:
        F = F.applyfunc(lambda e: pythagoras(e, angles))

    # No lateral slip: sin(phi) X_dot - cos(phi) Y_dot = 0; its time derivative gives
    # A q_ddot = -A_dot q_dot for the KKT solve.
    A = sp.zeros(1, len(names))
    A[0, 0], A[0, 1] = sp.sin(phi), -sp.cos(phi)
    A_dot_q_dot = ((A * q_dot).jacobian(q) * q_dot)[0, 0]
    seconds_derive = time.perf_counter() - t_start

    monomials = sorted(monomial_symbols)
    params = [g, r_w, a, m_w, m_b, I_wy, I_wz, I_by, I_bz, R_a, K_t, K_B, gamma1, gamma2]
    params += [monomial_symbols[m] for m in monomials]
    params += sorted({K[i][k] for i in range(n) for k in range(n)}, key=str)
    params += list(dW_Lp) + [c[j][i] for j in range(2) for i in range(n)]
    t_start = time.perf_counter()
    terms = sp.lambdify([list(q), list(q_dot), params, list(V_piezo) + list(V_motor)],
                        [M, F, A, A_dot_q_dot], modules="numpy", cse=True)
    seconds_lambdify = time.perf_counter() - t_start
    return Derivation(n, [str(s) for s in params], monomials, terms, seconds_derive, seconds_lambdify)


# --- numbers for one parameter set -------------------------------------------------

def numeric_params(derivation: Derivation, values: dict) -> np.ndarray:
    """The parameter vector of `derivation.terms` from plain values (the model's names).

    `values` holds the fields of `twfbip_jax.Params` as floats/arrays (`zeta` (2, n),
    `gamma` (2,)). mu and EI are the model's piecewise-constant mass per length and
    bending stiffness; the modal integrals are taken here by quadrature.
    """
    n = derivation.n
    v = {k: np.asarray(val, dtype=float) for k, val in values.items()}
    L, L_p = float(v["L"]), float(v["L_p"])
    zbar = (v["t_b"] + v["t_p"]) / 2
    mu_beam = v["rho_b"] * v["b"] * v["t_b"]
    mu_patch = v["rho_p"] * v["b_p"] * v["t_p"]
    EI_beam = v["E_b"] * v["b"] * v["t_b"] ** 3 / 12
    EI_patch = v["E_p"] * (v["b_p"] * v["t_p"] ** 3 / 12 + v["b_p"] * v["t_p"] * zbar**2)
    x_in, w_in = _gauss(0.0, L_p, N_QUAD)
    x_out, w_out = _gauss(L_p, L, N_QUAD)
    xs = np.concatenate([x_in, x_out])
    on_patch = np.concatenate([np.ones(N_QUAD), np.zeros(N_QUAD)])
    weights = np.concatenate([w_in, w_out])
    mu = mu_beam + mu_patch * on_patch
    EI = EI_beam + EI_patch * on_patch
    W, _, W2 = mode_shapes(n, L, xs)
    _, dW_at_Lp, _ = mode_shapes(n, L, np.array([L_p]))

    numbers = {name: float(v[name]) for name in ("g", "r_w", "a", "m_w", "m_b", "I_wy", "I_wz", "I_by", "I_bz",
                                                  "R_a", "K_t", "K_B")}
    numbers["gamma1"], numbers["gamma2"] = float(v["gamma"][0]), float(v["gamma"][1])
    for monomial in derivation.beam_monomials:
        integrand = mu * xs ** monomial[0] * np.prod([W[i] ** monomial[1 + i] for i in range(n)], axis=0)
        numbers["J_" + "_".join(map(str, monomial))] = float(np.sum(weights * integrand))
    stiffness = np.einsum("k,ik,jk->ij", weights * EI, W2, W2)
    modal_mass = np.einsum("k,ik,jk->ij", weights * mu, W, W)
    for i in range(n):
        numbers[f"dW_{i + 1}_Lp"] = float(dW_at_Lp[i, 0])
        for k in range(i, n):
            numbers[f"K_{i + 1}{k + 1}"] = float(stiffness[i, k])
    zeta = v["zeta"].reshape(2, n)
    for j in range(2):
        for i in range(n):  # c = 2 zeta sqrt(M_ii K_ii)
            numbers[f"c_{j + 1}{i + 1}"] = float(2 * zeta[j, i] * np.sqrt(modal_mass[i, i] * stiffness[i, i]))
    return np.array([numbers[name] for name in derivation.param_names])


def params_values(p, index: int | None = None) -> dict:
    """Plain numbers from a `twfbip_jax.Params` (draw `index` of a stacked batch)."""
    import dataclasses
    out = {}
    for f in dataclasses.fields(p):
        value = np.asarray(getattr(p, f.name))
        out[f.name] = value if index is None else value[index]
    return out


# --- the scenario and the integration ----------------------------------------------

def step_inputs(t: float, q: np.ndarray, k_theta: float, piezo: tuple[float, float]) -> np.ndarray:
    """Piezo steps `V_j = piezo_j H(t)` (on from t = 0) and the paper's motor law (eq 46).

    `piezo = (1, 1)` is the paper's straight run, `(1, 0.9)` its turn.
    """
    on = 1.0 if t >= 0.0 else 0.0
    motors = k_theta * np.maximum(q[3:5], 0.0)
    return np.array([piezo[0] * on, piezo[1] * on, motors[0], motors[1]])


def peer_solve(derivation: Derivation, values: dict, t1: float = 2.0, n_samples: int = 201,
               rtol: float = RTOL, atol: float = ATOL, piezo: tuple[float, float] = (1.0, 1.0), y0=None):
    """Integrate with `solve_ivp(DOP853)` from `y0 = (q, q_dot)` (default rest; the straight run by default).

    A given `y0` must satisfy the no-slip constraint: the KKT solve keeps `A q_dot`
    constant, it does not restore it.
    """
    N = 2 * derivation.n + 5
    p_vec = numeric_params(derivation, values)
    k_theta = float(values["k_theta"])
    kkt = np.zeros((N + 1, N + 1))
    rhs_vec = np.zeros(N + 1)
    terms = derivation.terms

    def rhs(t, y):
        q, q_dot = y[:N], y[N:]
        M, F, A, A_dot_q_dot = terms(q, q_dot, p_vec, step_inputs(t, q, k_theta, piezo))
        kkt[:N, :N] = M
        kkt[:N, N] = -A[0]
        kkt[N, :N] = A[0]
        rhs_vec[:N] = F[:, 0]
        rhs_vec[N] = -A_dot_q_dot
        q_ddot = np.linalg.solve(kkt, rhs_vec)[:N]
        return np.concatenate([q_dot, q_ddot])

    ts = np.linspace(0.0, t1, n_samples)
    y0 = np.zeros(2 * N) if y0 is None else np.asarray(y0, dtype=float)
    return solve_ivp(rhs, (0.0, t1), y0, method="DOP853", rtol=rtol, atol=atol, t_eval=ts)


# --- the side-by-side measurement ---------------------------------------------------

# Below this size [SI units] an entry is the round-off of a symmetric run (Y, phi and
# their rates are ~1e-20 in both models, with no physical meaning): reported, not compared.
ROUND_OFF = 1e-15


def agreement(peer: np.ndarray, project: np.ndarray, names: list[str]) -> tuple[float, float, list[str]]:
    """How far the peer's trajectory (samples x states) is from the project's.

    Returns the max over the final state's entries of `|peer - project| / |project|`,
    the max of `|peer - project| / max_t |project|` over all samples and entries (each
    entry against the size of its own signal: a beam rate passes through zero), and one
    line per entry. Entries below `ROUND_OFF` in both are left out of both maxima.
    """
    lines, worst_final, worst_path = [], 0.0, 0.0
    for k, name in enumerate(names):
        a, b = peer[-1, k], project[-1, k]
        size = np.max(np.abs(project[:, k]))
        if max(size, np.max(np.abs(peer[:, k]))) < ROUND_OFF:
            lines.append(f"  {name:>12s}: peer {a:+.3e}  project {b:+.3e}  (round-off of a symmetric run)")
            continue
        final = abs(a - b) / abs(b)
        path = np.max(np.abs(peer[:, k] - project[:, k])) / size
        worst_final, worst_path = max(worst_final, final), max(worst_path, path)
        lines.append(f"  {name:>12s}: peer {a:+.12e}  project {b:+.12e}  final {final:.1e}  path {path:.1e}")
    return worst_final, worst_path, lines


def compile_then_time(jitted, args, repeats: int):
    """(trace + lower + XLA compile [s], best steady wall [s], process CPU of that call [s]).

    The compile is timed on its own (`jitted.lower(args).compile()`), not as first call
    minus steady: at batch 1024 there is one steady call, and on this shared machine
    its noise exceeded the compile (a negative difference was seen). CPU time is kept
    too: the peer runs on one thread, XLA may use both cores.
    """
    import jax

    t = time.perf_counter()
    compiled = jitted.lower(args).compile()
    compile_s = time.perf_counter() - t
    best, best_cpu = np.inf, np.nan
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        jax.block_until_ready(compiled(args))
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        if wall < best:
            best, best_cpu = wall, cpu
    return compile_s, best, best_cpu


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2)
    ap.add_argument("--batches", type=int, nargs="*", default=[1, 64, 1024])
    ap.add_argument("--peer-draws", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3,
                    help="steady calls of the project's batches, best kept (1 at batch 1024 and above)")
    ap.add_argument("--no-agreement", action="store_true")
    ap.add_argument("--two-devices", type=int, nargs="*", default=[], metavar="B",
                    help="also run batches of B draws through simulate_ensemble on two forced host "
                         "devices (a subprocess: the device count is fixed when JAX starts), chunk 64")
    ap.add_argument("--ensemble-child", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--project-tol", type=float, nargs=2, default=[1e-10, 1e-13], metavar=("RTOL", "ATOL"),
                    help="the project's tolerances for the agreement check")
    ap.add_argument("--peer-tight-tol", type=float, nargs=2, default=[1e-11, 1e-14], metavar=("RTOL", "ATOL"),
                    help="the peer's tolerances for its converged run in the agreement check")
    a = ap.parse_args()

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    if a.ensemble_child:
        return ensemble_child(a.n, a.ensemble_child)
    import jax

    jax.config.update("jax_enable_x64", True)
    import twfbip_jax as tj
    from common import header
    from throughput import KW, SPREAD, batch_runner

    print(header())
    p = tj.Params.paper(a.n)
    derivation = derive(a.n)
    print(f"peer derivation (SymPy, n = {a.n}): {derivation.seconds_derive:.1f} s, "
          f"lambdify (cse): {derivation.seconds_lambdify:.1f} s")
    names = list(tj.coordinate_names(a.n))  # only to label the printout
    names += [f"{s}_dot" for s in names]

    if not a.no_agreement:
        t = time.perf_counter()
        sol = peer_solve(derivation, params_values(p))
        t_peer = time.perf_counter() - t
        tight = tj.SolverOptions(rtol=a.project_tol[0], atol=a.project_tol[1])
        sim = tj.simulate(p, tj.Step(1.0), tj.PaperLaw(), options=tight, **KW)
        sol_tight = peer_solve(derivation, params_values(p), rtol=a.peer_tight_tol[0], atol=a.peer_tight_tol[1])
        project = np.concatenate([np.asarray(sim.q), np.asarray(sim.q_dot)], axis=1)
        runs = ((f"peer at rtol {RTOL:g}, atol {ATOL:g}", sol),
                (f"peer at rtol {a.peer_tight_tol[0]:g}, atol {a.peer_tight_tol[1]:g}", sol_tight))
        for label, s in runs:
            worst_final, worst_path, lines = agreement(s.y.T, project, names)
            print(f"{label} ({s.nfev} evaluations) vs project at rtol {a.project_tol[0]:g}, atol {a.project_tol[1]:g} ({int(sim.n_steps)} steps): "
                  f"final state max rel. diff {worst_final:.2e}; over the {len(s.t)} samples, max diff / signal "
                  f"size {worst_path:.2e}")
            print("\n".join(lines))
        print(f"(first peer run, untimed warm-up: {t_peer:.2f} s)")

    # The peer over the same draws the project's batches use (throughput.py's spread),
    # once before and once after the project's batches, to see how the load moved.
    draws = tj.sample_params(p, max(a.batches + [a.peer_draws]), SPREAD, seed=0)

    def time_peer(when):
        totals, cpus, preps, nfev = [], [], [], []
        for k in range(a.peer_draws):
            values = params_values(draws, k)
            t = time.perf_counter()
            numeric_params(derivation, values)  # the modal integrals and damping of this draw
            preps.append(time.perf_counter() - t)
            t, c = time.perf_counter(), time.process_time()
            sol = peer_solve(derivation, values)  # includes that preparation again
            totals.append(time.perf_counter() - t)
            cpus.append(time.process_time() - c)
            nfev.append(sol.nfev)
            assert sol.success, sol.message
        print(f"peer per trajectory ({when}): mean {np.mean(totals) * 1e3:.1f} ms over {a.peer_draws} draws "
              f"(min {min(totals) * 1e3:.1f}, max {max(totals) * 1e3:.1f}; CPU {np.mean(cpus) * 1e3:.1f}; "
              f"of which modal integrals "
              f"{np.mean(preps) * 1e3:.1f} ms; {np.mean(nfev):.0f} right-hand-side evaluations, "
              f"{np.mean(totals) / np.mean(nfev) * 1e6:.0f} us each), load {os.getloadavg()[0]:.1f}")
        peer_cpu.extend(cpus)
        return totals

    peer_cpu = []
    peer_times = time_peer("before")
    rows = []
    for B in a.batches:
        batch = jax.tree_util.tree_map(lambda leaf: leaf[:B], draws)
        run = batch_runner(tj.Step(1.0), tj.PaperLaw())
        compile_s, best, cpu = compile_then_time(run, batch, a.repeats if B < 1024 else 1)
        rows.append((B, best / B, cpu / B, compile_s, os.getloadavg()[0]))
        print(f"project batch {B:5d}: {best / B * 1e3:8.3f} ms per trajectory (CPU {cpu / B * 1e3:.3f} ms), "
              f"compile {compile_s:.1f} s, load {os.getloadavg()[0]:.1f}")
        # The peer again after each batch: the load on this shared machine drifts.
        peer_times += time_peer(f"after batch {B}")
    for B in a.two_devices:
        env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
        out = subprocess.run([sys.executable, os.path.abspath(__file__), "--n", str(a.n), "--ensemble-child", str(B)],
                             env=env, capture_output=True, text=True, check=True)
        first, best, cpu = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append((f"{B}, two host devices (simulate_ensemble, chunk 64)", best / B, cpu / B, first - best,
                     os.getloadavg()[0]))
        print(f"project batch {B:5d} on two host devices: {best / B * 1e3:8.3f} ms per trajectory "
              f"(CPU {cpu / B * 1e3:.3f} ms), first call - steady {first - best:.1f} s, load {os.getloadavg()[0]:.1f}")
        peer_times += time_peer(f"after batch {B} on two devices")
    peer, peer_c = float(np.mean(peer_times)), float(np.mean(peer_cpu))
    print(f"peer per trajectory, all {len(peer_times)} runs: mean {peer * 1e3:.1f} ms wall, {peer_c * 1e3:.1f} ms CPU")
    print("\n| what | per trajectory, wall [ms] | CPU [ms] | compile / derivation [s] | peer / this, wall | CPU | load |")
    print("|---|---|---|---|---|---|---|")
    print(f"| peer: SymPy + scipy DOP853 (mean of {len(peer_times)} runs) | {peer * 1e3:.1f} | {peer_c * 1e3:.1f} | "
          f"derive {derivation.seconds_derive:.1f} + lambdify {derivation.seconds_lambdify:.1f} | 1 | 1 | |")
    for B, per, per_cpu, compile_s, load in rows:
        print(f"| project, batch {B} | {per * 1e3:.2f} | {per_cpu * 1e3:.2f} | {compile_s:.1f} | {peer / per:.1f}x | "
              f"{peer_c / per_cpu:.1f}x | {load:.1f} |")
    print(header(" (end)"))


def ensemble_child(n: int, B: int):
    """The two-device run of `--two-devices` (in a process started with two host devices):
    prints `[first call, best steady, its CPU]` in seconds as JSON."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import twfbip_jax as tj
    from throughput import KW, SPREAD

    assert len(jax.devices()) == 2, jax.devices()
    draws = tj.sample_params(tj.Params.paper(n), B, SPREAD, seed=0)
    run = lambda: jax.block_until_ready(tj.simulate_ensemble(
        draws, tj.Step(1.0), tj.PaperLaw(), chunk_size=64, n_devices=2, progress=False, **KW).q)
    t = time.perf_counter()
    run()
    first = time.perf_counter() - t
    best, best_cpu = np.inf, np.nan
    for _ in range(2):
        t, c = time.perf_counter(), time.process_time()
        run()
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        if wall < best:
            best, best_cpu = wall, cpu
    print(json.dumps([first, best, best_cpu]))


if __name__ == "__main__":
    main()
