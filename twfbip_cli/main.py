"""`twfbip`: simulate, modes, fit, reproduce.

`simulate` and `modes` are implemented here on top of `twfbip_jax`; `fit` and
`reproduce` are delegated to `sysid.cli` and `experiments.reproduce`. Bad
arguments exit with status 2 and one line on standard error.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import sys
import tempfile

USAGE = """usage: twfbip {simulate,modes,fit,reproduce} ...

  simulate   run a scenario and write its CSV
  modes      natural frequencies of the linearised system about upright rest
  fit        identify parameters from CSV logs (sysid)
  reproduce  the paper's section IV: figures and report
"""


class UsageError(Exception):
    """A bad command-line argument; reported in one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, no usage dump
        raise UsageError(f"{self.prog}: {message}")


def _key_value(text: str, what: str) -> tuple[str, str]:
    if "=" not in text:
        raise UsageError(f"{what} expects NAME=VALUE, got {text!r}")
    name, value = text.split("=", 1)
    return name.strip(), value


def parse_sets(items: list[str]) -> dict:
    """`--set NAME=JSON` items into a dict of overrides."""
    out = {}
    for item in items:
        name, value = _key_value(item, "--set")
        try:
            out[name] = json.loads(value)
        except json.JSONDecodeError:
            raise UsageError(f"--set {name}: value must be JSON (a number or nested list), got {value!r}") from None
    return out


def parse_inits(items: list[str]) -> dict:
    out = {}
    for item in items:
        name, value = _key_value(item, "--init")
        try:
            out[name] = float(value)
        except ValueError:
            raise UsageError(f"--init {name}: value must be a number, got {value!r}") from None
        if not math.isfinite(out[name]):
            raise UsageError(f"--init {name}: value must be finite, got {value!r}")
    return out


def build_params(modes: int | None, sets: dict, param_file: str | None = None):
    """Paper defaults, then a JSON parameter file, then `--set` overrides."""
    import twfbip_jax as tj

    if modes is not None and not 1 <= modes <= 8:
        raise UsageError(f"--modes must be in 1..8, got {modes}")
    try:
        overrides = tj.read_overrides(param_file) if param_file else {}
    except tj.ParameterError as e:
        raise UsageError(f"--params: {e}") from None
    overrides.update(sets)
    n = modes
    if "zeta" in overrides:
        try:
            nz = len(overrides["zeta"][0])
        except (TypeError, IndexError):
            raise UsageError("--set zeta: expected a 2 x n nested list, e.g. [[0.01,0.02],[0.01,0.02]]") from None
        if modes is not None and nz != modes:
            raise UsageError(f"--set zeta has {nz} modes per beam but --modes is {modes}")
        n = nz
    try:
        params = tj.Params.paper(n or 2)
        return params.replace(**overrides)
    except tj.ParameterError as e:
        raise UsageError(str(e)) from None


def _atomic_write_text(path: str, text: str) -> None:
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=os.path.basename(path))
    try:
        with os.fdopen(fd, "w", newline="") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def simulation_csv(sim, n: int, rows=None) -> str:
    """The CSV of a `Simulation`: the contract's first columns, then the rest."""
    import numpy as np
    from twfbip_jax import coordinate_names

    names = coordinate_names(n)
    q, qd = np.asarray(sim.q), np.asarray(sim.q_dot)
    cols = {
        "t": np.asarray(sim.t),
        "X": q[:, 0], "Y": q[:, 1], "phi": q[:, 2], "theta1": q[:, 3], "theta2": q[:, 4],
        "w1_tip": np.asarray(sim.tip_deflection)[:, 0], "w2_tip": np.asarray(sim.tip_deflection)[:, 1],
        "Fs": np.asarray(sim.lateral_force),
        "V1": np.asarray(sim.piezo_voltage)[:, 0], "V2": np.asarray(sim.piezo_voltage)[:, 1],
        "Va1": np.asarray(sim.motor_voltage)[:, 0], "Va2": np.asarray(sim.motor_voltage)[:, 1],
        "i1": np.asarray(sim.motor_current)[:, 0], "i2": np.asarray(sim.motor_current)[:, 1],
        "tau1": np.asarray(sim.motor_torque)[:, 0], "tau2": np.asarray(sim.motor_torque)[:, 1],
        "energy": np.asarray(sim.energy),
    }
    for k in range(5, len(names)):
        cols[names[k]] = q[:, k]
    for k, name in enumerate(names):
        cols[f"{name}_dot"] = qd[:, k]
    rows = slice(None) if rows is None else rows
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols.keys())
    for r in np.stack(list(cols.values()), axis=1)[rows]:
        w.writerow(repr(float(v)) for v in r)
    return buf.getvalue()


def cmd_simulate(argv: list[str]) -> int:
    from twfbip_jax import SCENARIOS

    ap = _Parser(prog="twfbip simulate", description="Simulate a scenario and write its CSV.")
    ap.add_argument("--scenario", required=True, choices=list(SCENARIOS))
    ap.add_argument("--rig", default="robot", choices=["robot", "clamped", "planar"])
    ap.add_argument("--modes", type=int, default=None, help="bending modes per beam, 1..8 (default 2)")
    ap.add_argument("--basis", default="uniform", choices=["uniform", "stepped"])
    ap.add_argument("--t1", type=float, default=None, help="end time [s] (default: the scenario's)")
    ap.add_argument("--samples", type=int, default=201, help="output rows, evenly spaced on [0, t1] (default 201)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="parameter override, JSON value")
    ap.add_argument("--params", default=None, metavar="FILE.json", help="parameter overrides from a JSON object")
    ap.add_argument("--init", action="append", default=[], metavar="COORD=VALUE", help="initial coordinate or rate")
    ap.add_argument("--solver", default="dopri8", help="diffrax solver (default dopri8, see BENCHMARKS.md)")
    ap.add_argument("--rtol", type=float, default=1e-8)
    ap.add_argument("--atol", type=float, default=1e-10)
    ap.add_argument("--max-steps", type=int, default=200_000)
    ap.add_argument("--tilt-limit", default=str(math.pi / 2), help="stop when |theta_j| reaches it [rad]; 'none' never")
    ap.add_argument("--motor-reaction", action="store_true", help="motor stator on the base (MODEL.md option)")
    ap.add_argument("--self-weight", action="store_true", help="geometric stiffness of the beam's own weight")
    ap.add_argument("--out", default=None, metavar="FILE.csv", help="output CSV (default: standard output)")
    a = ap.parse_args(argv)

    import twfbip_jax as tj

    scenario = SCENARIOS[a.scenario]
    t1 = scenario.default_t1 if a.t1 is None else a.t1
    if not (math.isfinite(t1) and t1 > 0):
        raise UsageError(f"--t1 must be a positive number of seconds, got {a.t1}")
    if a.samples < 2:
        raise UsageError(f"--samples must be at least 2, got {a.samples}")
    if a.solver not in tj.SOLVERS:
        raise UsageError(f"--solver must be one of {', '.join(tj.SOLVERS)}, got {a.solver!r}")
    if not (a.rtol > 0 and a.atol > 0):
        raise UsageError("--rtol and --atol must be positive")
    if a.tilt_limit.lower() == "none":
        tilt_limit = None
    else:
        try:
            tilt_limit = float(a.tilt_limit)
        except ValueError:
            raise UsageError(f"--tilt-limit must be a number of radians or 'none', got {a.tilt_limit!r}") from None
        if not tilt_limit > 0:
            raise UsageError(f"--tilt-limit must be positive, got {a.tilt_limit!r}")
    if a.out is not None and not os.path.isdir(os.path.dirname(os.path.abspath(a.out))):
        raise UsageError(f"--out {a.out}: folder does not exist")
    params = build_params(a.modes, parse_sets(a.set), a.params)
    n = params.n_modes
    try:
        y0 = tj.initial_state(n, parse_inits(a.init))
    except ValueError as e:
        raise UsageError(f"--init: {e}") from None
    try:
        sim = tj.simulate(
            params, scenario.piezo(t1), scenario.motor(), rig=a.rig, t1=t1, n_samples=a.samples, y0=y0,
            solver=a.solver, rtol=a.rtol, atol=a.atol, max_steps=a.max_steps, tilt_limit=tilt_limit,
            motor_reaction=a.motor_reaction, self_weight_stiffness=a.self_weight, basis=a.basis,
        )
    except ValueError as e:  # inconsistent initial state for the rig
        raise UsageError(str(e)) from None
    except tj.SimulationError as e:
        print(f"twfbip simulate: {e}", file=sys.stderr)
        return 1
    import numpy as np

    valid = np.asarray(sim.valid)
    if bool(sim.fell):
        print(
            f"twfbip simulate: the robot fell (|theta| reached {tilt_limit:g} rad) at t = {float(sim.t_fall):.4f} s; "
            f"writing the {int(valid.sum())} of {valid.size} rows before the fall (--tilt-limit none to go on)",
            file=sys.stderr,
        )
    text = simulation_csv(sim, n, rows=valid)
    if a.out is None:
        sys.stdout.write(text)
    else:
        _atomic_write_text(a.out, text)
    return 0


def cmd_modes(argv: list[str]) -> int:
    ap = _Parser(prog="twfbip modes", description="Natural frequencies about upright rest, lowest first [Hz].")
    ap.add_argument("--rig", default="clamped", choices=["clamped", "robot", "planar"])
    ap.add_argument("--modes", type=int, default=None)
    ap.add_argument("--basis", default="uniform", choices=["uniform", "stepped"])
    ap.add_argument("--no-gravity", action="store_true")
    ap.add_argument("--self-weight", action="store_true")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)

    import twfbip_jax as tj

    sets = parse_sets(a.set)
    if a.no_gravity:
        sets["g"] = 0.0
    params = build_params(a.modes, sets)
    res = tj.natural_frequencies(params, a.rig, basis=a.basis, self_weight_stiffness=a.self_weight)
    out = {
        "freq_hz": [float(f) for f in res["freq_hz"]],
        "growth_rate_per_s": [float(r) for r in res["growth_rate_per_s"]],
        "n_rigid": res["n_rigid"],
        "rig": a.rig,
        "modes": params.n_modes,
        "basis": a.basis,
        "gravity": not a.no_gravity,
    }
    if a.json:
        print(json.dumps(out))
    else:
        print(f"# natural frequencies [Hz], rig {a.rig}, n = {params.n_modes}, basis {a.basis}, gravity {'off' if a.no_gravity else 'on'}")
        for f in out["freq_hz"]:
            print(f"{f:.6f}")
        for r in out["growth_rate_per_s"]:
            print(f"# unstable mode: growth rate {r:.6f} 1/s (time to double {math.log(2) / r:.3f} s)")
        if out["n_rigid"]:
            print(f"# {out['n_rigid']} rigid-body mode(s) at 0 Hz")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in ("-h", "--help"):
        sys.stdout.write(USAGE)
        return 0
    if not argv:
        print("twfbip: expected a command: simulate, modes, fit or reproduce (twfbip --help)", file=sys.stderr)
        return 2
    command, rest = argv[0], argv[1:]
    try:
        if command == "simulate":
            return cmd_simulate(rest)
        if command == "modes":
            return cmd_modes(rest)
        if command == "fit":
            from sysid.cli import main as fit_main

            return fit_main(rest)
        if command == "reproduce":
            from experiments.reproduce import main as reproduce_main

            return reproduce_main(rest)
        raise UsageError(f"twfbip: unknown command {command!r}; expected simulate, modes, fit or reproduce")
    except UsageError as e:
        msg = str(e)
        if not msg.startswith("twfbip"):
            msg = f"twfbip {command}: {msg}"
        print(msg, file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
