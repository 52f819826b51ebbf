"""`twfbip simulate`: run a scenario and write its CSV (columns: `twfbip_jax.structure.outputs`)."""

from __future__ import annotations

import argparse
import csv
import io
import os
import sys
from typing import TextIO

import numpy as np

from .aliases import deprecated_alias
from .args import (
    EXIT_FAILED,
    EXIT_OK,
    Parser,
    UsageError,
    add_model_options,
    add_parameter_options,
    add_solver_options,
    assignments,
    int_at_least,
    model_from_args,
    options_from_args,
    params_from_args,
    positive_float,
)


def build_parser() -> argparse.ArgumentParser:
    from twfbip_jax.inputs.scenarios import SCENARIOS

    p = Parser(prog="twfbip simulate", description="Simulate a scenario and write its CSV (SI units).")
    p.add_argument("--scenario", default=None, choices=list(SCENARIOS),
                   help="; ".join(f"{k}: {v.description}" for k, v in SCENARIOS.items()) + " (required unless --input)")
    p.add_argument("--input", default=None, metavar="FILE.csv",
                   help="play the input columns (V1, V2, Va1, Va2) of a CSV file, a log or twfbip design's design.csv, "
                        "in place of the scenario's (default scenario rest; output rows at the file's times)")
    p.add_argument("--intersample", action="append", default=[], metavar="[CHANNEL=]KIND",
                   help="with --input: how the inputs (KIND) or one channel (CHANNEL=KIND) are read between samples, "
                        "as fit --intersample (zoh, foh, pchip, spline, auto; "
                        "default auto: spline, or pchip for a channel with a step; a designed input is held: V1=zoh)")
    add_model_options(p)
    p.add_argument("--t1", type=positive_float, default=None, metavar="SECONDS", help="end time [s] (default: the scenario's)")
    p.add_argument("--samples", type=int_at_least(2), default=None, metavar="K",
                   help="output rows, evenly spaced on [0, t1] (default 201; balance: 1 kHz, 1 + 1000 t1)")
    add_parameter_options(p)
    p.add_argument("--y0", action="append", default=[], metavar="COORD=VALUE",
                   help="initial coordinate or rate (theta1=0.05, phi_dot=0.2; default the scenario's, else rest); "
                        "modal coordinates are scaled so that beam j's tip deflection is sum_i W_i(L) qj_i with "
                        "W_i(L) = +-2 (docs/model.md)")
    deprecated_alias(p, "--init", "--y0")
    add_solver_options(p, solver="dopri8", rtol=1e-8, atol=1e-10, max_steps=200_000)
    p.add_argument("--out", default=None, metavar="FILE.csv",
                   help="output CSV, a valid log of twfbip fit and compare (default: standard output)")
    p.add_argument("--save-policy", default=None, metavar="GAINS.json",
                   help="balance: write the digital controller as a gains file (docs/shooting.md) for fit --policy "
                        "(default: not written)")
    drive = p.add_argument_group("drive scenario (docs/control.md)")
    drive.add_argument("--speed", type=float, default=None, metavar="M_PER_S", help="forward speed (default 0.3 m/s)")
    drive.add_argument("--yaw-rate", type=float, default=None, metavar="RAD_PER_S", help="yaw rate of the turn (default 0.5 rad/s)")
    drive.add_argument("--turn-at", type=positive_float, default=None, metavar="SECONDS", help="start of the turn (default 4 s)")
    drive.add_argument("--with-piezo", action="store_true",
                       help="add the patch loop to the tracking LQR (control.patch_loop; docs/control.md)")
    p.add_argument("--policy", default=None, metavar="GAINS.json",
                   help="motor (and piezo) voltages from a linear feedback file (twfbip control; docs/control.md) "
                        "in place of the scenario's motor law (default: the scenario's law)")
    return p


def drive_command(a):
    """The drive scenario's command from `--speed --yaw-rate --turn-at` (`UsageError` if given elsewhere)."""
    import math

    from twfbip_jax.inputs.scenarios import DriveCommand

    given = {k: v for k, v in (("speed", a.speed), ("yaw_rate", a.yaw_rate), ("turn_at", a.turn_at)) if v is not None}
    if given and a.scenario != "drive":
        raise UsageError(f"--{next(iter(given)).replace('_', '-')} applies to --scenario drive only")
    if any(not math.isfinite(v) for v in given.values()):
        raise UsageError("--speed and --yaw-rate must be finite")
    return DriveCommand(**given)


def _cell(v: float) -> str:
    # -0.0 reads as a sign the data do not have; NaN never reaches here (rows before a fall).
    return repr(float(v) + 0.0)


def write_simulation_csv(fh: TextIO, sim, n: int, rows=None) -> None:
    """The CSV of a `Simulation` into `fh`: every column of `output_table(n)`, in its order.

    Times are written with 15 significant digits, so a grid time reads as the grid
    formula gives it (3.525, not 3.5250000000000004); every other value round-trips.
    Rows are written as they are formatted, so the text never sits whole in memory.
    """
    from twfbip_jax.structure.outputs import output_table

    table = output_table(n)
    data = np.stack([np.asarray(row.compute(sim)) for row in table.values()], axis=1)
    data = data[slice(None) if rows is None else rows]
    w = csv.writer(fh, lineterminator="\n")
    w.writerow(table.keys())
    for r in data:
        w.writerow([f"{float(r[0]):.15g}"] + [_cell(v) for v in r[1:]])


def simulation_csv(sim, n: int, rows=None) -> str:
    """`write_simulation_csv` into a string."""
    buf = io.StringIO()
    write_simulation_csv(buf, sim, n, rows)
    return buf.getvalue()


def _check_memory(n: int, samples: int) -> None:
    from twfbip_jax.structure.outputs import output_bytes

    need = output_bytes(n, samples)
    have = _available_bytes()
    if have is not None and need > 0.8 * have:
        raise UsageError(
            f"--samples {samples}: the outputs need about {need / 2**30:.1f} GiB, more than the "
            f"{have / 2**30:.1f} GiB of memory available; use fewer samples (or a shorter --t1)"
        )


def _available_bytes() -> int | None:
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # not on this platform: no estimate
        return None


def main(argv: list[str]) -> int:
    a = build_parser().parse_args(argv)

    import twfbip_jax as tj
    from twfbip_jax.files import OutputPathError, check_writable

    if a.out is not None:
        try:
            check_writable(a.out, "--out")
        except OutputPathError as e:
            raise UsageError(str(e)) from None
    if a.scenario is None and a.input is None:
        raise UsageError("the following arguments are required: --scenario (or --input FILE.csv)")
    a.scenario = a.scenario or "rest"
    scenario = tj.SCENARIOS[a.scenario]
    played = _played_inputs(a) if a.input is not None else None
    if a.intersample and played is None:
        raise UsageError("--intersample applies to --input only")
    t1 = (scenario.default_t1 if played is None else float(played.times[-1])) if a.t1 is None else a.t1
    ts = played.times if played is not None and a.t1 is None and a.samples is None else None
    if ts is not None:
        a.samples = ts.size
    elif a.samples is None:
        a.samples = int(round(1000 * t1)) + 1 if scenario.digital else 201
    if a.save_policy is not None and not scenario.digital:
        raise UsageError(f"--save-policy: the {a.scenario!r} scenario has no controller (use --scenario balance)")
    model = model_from_args(a)
    options = options_from_args(a)
    params = params_from_args(a)
    n = params.n_modes
    _check_memory(n, a.samples)
    try:
        y0 = tj.full_state(model.rig, n, {**dict(scenario.initial), **assignments(a.y0, "--y0", json_values=False)})
    except tj.StateError as e:
        raise UsageError(f"--y0: {e}") from None
    command = drive_command(a)
    if a.with_piezo and (a.scenario != "drive" or a.policy is not None):
        raise UsageError("--with-piezo applies to --scenario drive without --policy (a gains file names its own inputs)")
    if played is not None:
        if t1 > played.times[-1] * (1 + 1e-12):
            raise UsageError(f"--t1 {t1:g}: beyond the last sample of --input {a.input} ({played.times[-1]:g} s from its first)")
        if played.motor is not None and (scenario.digital or a.policy is not None):
            raise UsageError(f"--input {a.input}: has motor columns Va1, Va2, but "
                             f"{'--policy' if a.policy else '--scenario ' + a.scenario} sets the motor voltages")
    if scenario.digital:
        if a.policy is not None:
            raise UsageError(f"--policy: --scenario {a.scenario} runs its own digital controller (write it with --save-policy)")
        return _simulate_digital(a, scenario, params, model, options, t1, y0, played)
    if played is not None and played.motor is not None:
        motor = played.motor_policy
    elif a.policy is not None:
        from twfbip_jax.control.gains import load_policy

        try:
            motor = load_policy(a.policy, n)
        except ValueError as e:
            raise UsageError(f"--policy {e}") from None
    elif a.scenario == "drive":
        if not model.rig.nonholonomic:
            raise UsageError("--scenario drive: the tracking controller needs --rig robot")
        motor = scenario.motor(params, t1, command, with_piezo=a.with_piezo)
    else:
        motor = scenario.motor()
    try:
        piezo = scenario.piezo(t1) if played is None else played.piezo
        sim = tj.simulate(params, piezo, motor, model=model, options=options,
                          t1=t1, ts=ts, n_samples=a.samples, y0=y0)
    except tj.SimulationError as e:
        print(f"twfbip simulate: {e}", file=sys.stderr)
        return EXIT_FAILED
    return _write(a, sim, n)


def _played_inputs(a):
    """`--input`'s samples as signals (`Sampled`), read between samples as `--intersample` says."""
    from types import SimpleNamespace

    from twfbip_jax.inputs.policies import GivenVoltages
    from twfbip_jax.inputs.signals import Sampled
    from sysid.data.input_file import load_inputs
    from sysid.data.inputs import channel_kinds, logged_channels, resolved_kinds
    from sysid.data.logs import LogError

    from .fit import _intersample

    try:
        inputs = load_inputs(a.input)
    except LogError as e:
        raise UsageError(f"--input {e}") from None
    every, named = _intersample(a.intersample)
    # `--intersample KIND` reads every input column of the file so; CHANNEL=KIND one of them.
    named = {**({c: every for c in inputs.columns} if every else {}), **named}
    kinds = resolved_kinds(channel_kinds(named), logged_channels(inputs.piezo, inputs.motor))
    unused = [c for c in named if c not in inputs.columns]
    if unused:
        raise UsageError(f"--intersample {unused[0]}: --input {a.input} has no column {unused[0]}")
    piezo = Sampled(inputs.times, inputs.piezo, (kinds["V1"], kinds["V2"]))
    motor = None if inputs.motor is None else GivenVoltages(Sampled(inputs.times, inputs.motor, (kinds["Va1"], kinds["Va2"])))
    return SimpleNamespace(times=inputs.times, piezo=piezo, motor=inputs.motor, motor_policy=motor)


def _simulate_digital(a, scenario, params, model, options, t1, y0, played=None) -> int:
    """A scenario with a digital controller (balance): the closed loop, tick to tick."""
    from twfbip_jax.control.digital import samples_per_tick, save_controller, simulate_digital
    from twfbip_jax.files import OutputPathError, check_writable

    if not model.rig.nonholonomic:
        raise UsageError(f"--scenario {a.scenario}: the balancing controller needs --rig robot")
    controller = scenario.controller(params, t1)
    ts = np.linspace(0.0, t1, a.samples)
    try:
        samples_per_tick(ts, controller.rate)
    except ValueError as e:
        raise UsageError(f"--samples {a.samples}: {e} (use --samples 1 + t1 x {controller.rate:g} x k)") from None
    if a.save_policy is not None:
        try:
            check_writable(a.save_policy, "--save-policy")
            save_controller(a.save_policy, controller, params.n_modes)
        except (OutputPathError, OSError) as e:
            raise UsageError(str(e)) from None
    piezo = scenario.piezo(t1) if played is None else played.piezo
    sim = simulate_digital(params, piezo, controller, model=model, options=options, ts=ts, y0=y0)
    if not bool(np.all(np.asarray(sim.valid))):
        print("twfbip simulate: the closed-loop simulation failed (non-finite state)", file=sys.stderr)
        return EXIT_FAILED
    return _write(a, sim, params.n_modes)


def _write(a, sim, n) -> int:
    from twfbip_jax.files import atomic_path

    valid = np.asarray(sim.valid)
    if not np.all(np.isfinite(np.asarray(sim.q)[valid])):
        print("twfbip simulate: the simulation produced non-finite values; nothing written "
              "(tighten --rtol/--atol or check the parameters)", file=sys.stderr)
        return EXIT_FAILED
    if bool(sim.fell):
        print(
            f"twfbip simulate: the robot fell (|theta| reached {a.tilt_limit:g} rad) at t = {float(sim.t_fall):.4f} s; "
            f"writing the {int(valid.sum())} of {valid.size} rows before the fall (--tilt-limit none to go on)",
            file=sys.stderr,
        )
    if a.out is None:
        write_simulation_csv(sys.stdout, sim, n, rows=valid)
        return EXIT_OK
    try:
        with atomic_path(a.out) as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
            write_simulation_csv(fh, sim, n, rows=valid)
    except OSError as e:
        print(f"twfbip simulate: could not write {a.out}: {e.strerror or e}; nothing written", file=sys.stderr)
        return EXIT_FAILED
    t = np.asarray(sim.t)[valid]
    print(f"twfbip simulate: wrote {a.out} ({t.size} rows, t = {t[0]:g}..{t[-1]:g} s, "
          f"{a.scenario} on the {a.rig} rig, {n} mode{'s' if n > 1 else ''})", file=sys.stderr)
    return EXIT_OK
