"""`twfbip modes`: natural frequencies of the linearised system about upright rest."""

from __future__ import annotations

import argparse
import json
import math

from .args import EXIT_OK, Parser, add_model_options, add_parameter_options, model_from_args, params_from_args


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="twfbip modes", description="Natural frequencies about upright rest, lowest first [Hz].")
    add_model_options(p)
    p.add_argument("--no-gravity", action="store_true", help="g = 0 (the beams' bare bending frequencies; default: gravity on)")
    add_parameter_options(p, params_file=False)
    p.add_argument("--json", action="store_true", help="one JSON object on standard output (default: a text table)")
    return p


def _labels(params, model, values: list[float], key: str = "freq_hz") -> list[str]:
    """What each mode is: the clamped rig's two beams are alike (each mode twice); the
    robot's modes are in phase (both sides alike: the planar rig's modes) or in anti-phase."""
    import dataclasses

    import numpy as np

    import twfbip_jax as tj

    if isinstance(model.rig, tj.Clamped):
        return [f"bending mode {k // 2 + 1}, beam {k % 2 + 1} (the two beams are alike)" for k in range(len(values))]
    if isinstance(model.rig, tj.Robot):
        planar = np.asarray(tj.natural_frequencies(params, dataclasses.replace(model, rig=tj.Planar()))[key])
        return ["in phase (both sides alike)" if planar.size and np.min(np.abs(planar - v)) <= 1e-6 * abs(v)
                else "anti-phase (the sides opposite)" for v in values]
    return ["both sides alike (the planar rig ties them)"] * len(values)


def main(argv: list[str]) -> int:
    a = build_parser().parse_args(argv)

    import twfbip_jax as tj

    params = params_from_args(a, {"g": 0.0} if a.no_gravity else None)
    model = model_from_args(a)
    res = tj.natural_frequencies(params, model)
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
        return EXIT_OK
    print(f"# natural frequencies [Hz], rig {a.rig}, n = {params.n_modes}, basis {a.basis}, "
          f"gravity {'off' if a.no_gravity else 'on'}")
    for f, label in zip(out["freq_hz"], _labels(params, model, out["freq_hz"])):
        print(f"{f:.6f}  # {label}")
    for r, label in zip(out["growth_rate_per_s"], _labels(params, model, out["growth_rate_per_s"], "growth_rate_per_s")):
        print(f"# unstable mode, {label}: growth rate {r:.6f} 1/s (time constant 1/rate {1 / r:.3f} s, "
              f"time to double ln2/rate {math.log(2) / r:.3f} s)")
    if out["n_rigid"]:
        print(f"# {out['n_rigid']} rigid-body mode(s) at 0 Hz")
    return EXIT_OK
