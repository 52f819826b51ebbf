"""`twfbip control`: design (`lqr`) or gradient-tune (`tune`) a linear feedback and write gains.json."""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from .aliases import deprecated_alias
from .args import (
    EXIT_OK,
    Parser,
    UsageError,
    add_parameter_options,
    add_tolerance_options,
    assignments,
    int_at_least,
    modes_type,
    params_from_args,
    positive_float,
)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--modes", type=modes_type, default=None, metavar="N",
                   help="bending modes per beam, 1..8 (default 2, or the width of --set zeta); the robot rig")
    add_parameter_options(p)
    p.add_argument("--with-piezo", action="store_true",
                   help="the piezo patches are inputs too (active beam damping; default: motors only)")
    p.add_argument("--weights", default=None, metavar="FILE.json",
                   help="LQR weights {tilt, travel, rate, modal, modal_rate, motor_voltage, piezo_voltage} "
                        "(default: control.lqr.LQRWeights(); docs/control.md)")
    p.add_argument("--limit", action="append", default=[], metavar="INPUT=VOLTS",
                   help="saturation of an input (Va1, Va2, V1, V2; default 12 V motors, 100 V patches)")
    p.add_argument("--out", required=True, metavar="GAINS.json", help="the gains file to write")


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="twfbip control", description="Design or tune a linear feedback; write gains.json (docs/control.md).")
    sub = p.add_subparsers(dest="action", required=True, parser_class=Parser)
    lqr = sub.add_parser("lqr", help="LQR on the linearisation about upright rest",
                         description="Design an LQR on the robot's linearisation about upright rest (motors, and the "
                         "patches with --with-piezo) and write it as a gains file for simulate --policy and fit "
                         "--policy (docs/control.md).")
    _common(lqr)
    tune = sub.add_parser("tune", help="start from the LQR or a naive gain, tune it by gradient descent through the simulation",
                          description="Start from the LQR (or a naive PD gain) and tune the gain by Adam on the "
                          "gradient of a tilt-and-effort cost through closed-loop simulations from several initial "
                          "tilts (and parameter draws); report the cost on held-out tilts and write the gains file "
                          "(docs/control.md).")
    _common(tune)
    tune.add_argument("--start", default="lqr", choices=("lqr", "naive"),
                      help="the start gain: lqr (the LQR of --weights; default) or naive (a PD on each motor's own "
                           "tilt, tuning.naive_gain; motors only, no --weights or --with-piezo)")
    tune.add_argument("--iterations", type=int_at_least(1), default=20, metavar="N", help="Adam iterations (default 20)")
    deprecated_alias(tune, "--steps", "--iterations")
    tune.add_argument("--learning-rate", type=positive_float, default=0.05,
                      help="Adam step on relative gain changes (default 0.05)")
    tune.add_argument("--t1", type=positive_float, default=2.0, metavar="SECONDS", help="horizon of each run (default 2 s)")
    tune.add_argument("--samples", type=int_at_least(2), default=41, metavar="K", help="cost samples per run (default 41)")
    tune.add_argument("--tilts", default="0.05,0.1", metavar="RAD,...",
                      help="initial tilts of the training runs [rad] (default 0.05,0.1)")
    tune.add_argument("--held-out", default="0.07,0.12", metavar="RAD,...",
                      help="initial tilts of the held-out runs [rad] (default 0.07,0.12)")
    tune.add_argument("--vary", action="append", default=[], metavar="SPEC",
                      help="parameter draws per run, NAME~DIST(a,b) (as twfbip montecarlo; default: none, the "
                           "nominal parameters)")
    tune.add_argument("--seed", type=int_at_least(0), default=0,
                      help="seed of the command's random numbers: the --vary draws (default 0; the held-out runs "
                           "use seed + 1)")
    tune.add_argument("--plot", default=None, metavar="FILE.png", help="the cost curve figure (default: none)")
    tune.add_argument("--quiet", action="store_true", help="no progress bar")
    add_tolerance_options(tune, rtol=1e-7, atol=1e-9)
    return p


def _floats(text: str, option: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"{option}: expected numbers separated by commas, got {text!r}") from None
    if not values or not all(np.isfinite(values)):
        raise UsageError(f"{option}: expected finite numbers, got {text!r}")
    return values


def _design(a, params, *, smooth: bool):
    from twfbip_jax.control.lqr import LQRWeights, lqr_controller

    weights = LQRWeights()
    if a.weights:
        from twfbip_jax.files import InputPathError, check_readable

        try:
            check_readable(a.weights, "--weights")
        except InputPathError as e:
            raise UsageError(str(e)) from None
        try:
            with open(a.weights, encoding="utf-8") as fh:
                weights = LQRWeights.from_dict(json.load(fh))
        except (OSError, json.JSONDecodeError, ValueError) as e:
            raise UsageError(f"--weights {a.weights}: {e}") from None
    limits = assignments(a.limit, "--limit", json_values=False)
    if not set(limits) <= {"V1", "V2", "Va1", "Va2"} or any(v <= 0 for v in limits.values()):
        raise UsageError("--limit: expected Va1, Va2, V1 or V2 = a voltage > 0")
    try:
        return lqr_controller(params, weights, with_piezo=a.with_piezo, limits_V=limits, smooth=smooth), weights
    except ValueError as e:
        raise UsageError(f"LQR design failed: {e}") from None


def main(argv: list[str]) -> int:
    a = build_parser().parse_args(argv)
    from twfbip_jax.files import OutputPathError, check_writable

    try:
        check_writable(a.out, "--out")
        if getattr(a, "plot", None):
            check_writable(a.plot, "--plot")
    except OutputPathError as e:
        raise UsageError(str(e)) from None
    params = params_from_args(a)
    n = params.n_modes
    if a.action == "lqr":
        return _lqr(a, params, n)
    return _tune(a, params, n)


def _lqr(a, params, n) -> int:
    import dataclasses

    from twfbip_jax.control.lqr import closed_loop_matrix, linear_model
    from twfbip_jax.control.gains import save_policy
    from twfbip_jax.inputs.policies import INPUTS

    policy, weights = _design(a, params, smooth=False)
    eig = np.linalg.eigvals(closed_loop_matrix(*linear_model(params, INPUTS), policy))
    slowest = float(np.max(eig.real[np.abs(eig) > 1e-9]))
    save_policy(a.out, policy, n, design={"method": "lqr", "weights": dataclasses.asdict(weights),
                                          "slowest_closed_loop_rate_per_s": -slowest})
    print(f"wrote {a.out}: LQR on {', '.join(policy.inputs)}, slowest closed-loop decay {-slowest:.3g} 1/s")
    return EXIT_OK


def _tune(a, params, n) -> int:
    from twfbip_jax.ensembles.distributions import Vary
    from twfbip_jax.control.gains import save_policy
    from twfbip_jax.integration.options import SolverOptions
    from twfbip_jax.control.tuning import SCALE_FLOOR, BatchCost, make_batch, naive_policy, tune

    try:
        varies = [Vary.parse(v) for v in a.vary]
    except ValueError as e:
        raise UsageError(f"--vary: {e}") from None
    if a.start == "naive":
        if a.with_piezo or a.weights:
            raise UsageError("--start naive: the naive gain is a PD on the motors only; drop --with-piezo and --weights")
        limits = assignments(a.limit, "--limit", json_values=False)
        if not set(limits) <= {"Va1", "Va2"} or any(v <= 0 for v in limits.values()) or len(set(limits.values())) > 1:
            raise UsageError("--limit with --start naive: expected Va1 and/or Va2 = one voltage > 0")
        start = naive_policy(n, limit_V=next(iter(limits.values()), 12.0))
    else:
        start, _ = _design(a, params, smooth=True)  # smooth saturation: the cost is differentiable
    train = make_batch(params, _floats(a.tilts, "--tilts"), a.seed, varies)
    held = make_batch(params, _floats(a.held_out, "--held-out"), a.seed + 1, varies)
    options = SolverOptions(rtol=a.rtol, atol=a.atol)
    bar = None
    if not a.quiet:
        from tqdm.auto import tqdm

        bar = tqdm(total=a.iterations, desc="tune", unit="step", file=sys.stderr)
    progress = None if bar is None else (lambda i, c: (bar.update(1), bar.set_postfix(cost=f"{c:.4g}")))
    cost = BatchCost(start, t1=a.t1, n_samples=a.samples, options=options, scale_floor=SCALE_FLOOR[a.start])
    result = tune(cost, train, steps=a.iterations, learning_rate=a.learning_rate, held_out=held, progress=progress)
    if bar is not None:
        bar.close()
    save_policy(a.out, result.policy, n, design={"method": "gradient_tuned", "start": a.start, "costs": result.costs,
                                                 "held_out_costs": result.held_out_costs,
                                                 "held_out_start": result.held_out[0], "held_out_tuned": result.held_out[1]})
    if a.plot:
        from experiments.control_tuning import plot_cost_curves

        plot_cost_curves(a.plot, {a.start: result})
    print(f"wrote {a.out}: from the {a.start} gain, cost {result.costs[0]:.4g} -> {min(result.costs):.4g} (train), "
          f"{result.held_out[0]:.4g} -> {result.held_out[1]:.4g} (held out)")
    return EXIT_OK
