"""`twfbip reproduce [--out DIR] [--modes N] [--basis B] [--quick] [--gains FILE]`: the paper's section IV on disk,
the runs under the tracking controller and the controllers compared."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from .args import EXIT_FAILED, EXIT_OK, Parser, UsageError, modes_type


def build_parser() -> argparse.ArgumentParser:
    from experiments.reproduce import DEFAULT_OUT
    from twfbip_jax.structure.model import BASES

    p = Parser(
        prog="twfbip reproduce",
        description="Reproduce the paper's section IV: the sweep, the straight run and the turn, as Figs 4-11; "
        "the straight run and the turn under the tracking controller (Figs 12-14); the controllers compared "
        "over parameter draws; their CSV series, report.md and summary.json in the output folder.",
    )
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR", help=f"output folder (default {DEFAULT_OUT}/)")
    p.add_argument("--modes", type=modes_type, default=2, metavar="N", help="assumed modes per beam, 1..8 (default 2, as the paper)")
    p.add_argument("--basis", choices=list(BASES), default="uniform",
                   help="modal basis: the paper's uniform-beam modes (default) or the exact stepped-beam modes")
    p.add_argument("--quick", action="store_true",
                   help="short clamped-rig sweep, 8 parameter draws in the controller comparison: the whole run in "
                   "about two minutes")
    p.add_argument("--gains", default=None, metavar="FILE.json",
                   help="a gains.json of one mode per beam (twfbip control tune) to compare beside the paper's law "
                   "and the LQRs (default: none)")
    return p


def main(argv: list[str]) -> int:
    a = build_parser().parse_args(argv)

    import twfbip_jax as tj
    from experiments.reproduce import reproduce
    from experiments.report import frequency_tables, headline_lines
    from experiments.settings import Settings
    from twfbip_jax.files import OutputPathError, check_writable

    try:
        check_writable(a.out, "--out", folder=True)
    except OutputPathError as e:
        raise UsageError(str(e)) from None
    settings = Settings.make(a.modes, a.quick, tj.Model.from_names("robot", a.basis))
    tuned = None
    if a.gains is not None:
        from twfbip_jax.control.gains import load_policy

        try:
            tuned = load_policy(a.gains, settings.compare_n_modes)
        except ValueError as e:
            raise UsageError(f"--gains {e}") from None
    command = "twfbip reproduce" + ("" if not argv else " " + shlex.join(argv))
    try:
        summary = reproduce(a.out, settings, command, tuned=tuned, gains_file=a.gains)
    except tj.SimulationError as e:
        print(f"twfbip reproduce: {e}", file=sys.stderr)
        return EXIT_FAILED
    print(frequency_tables(summary))
    for line in headline_lines(summary):
        print(line)
    print(f"wrote {Path(a.out) / 'report.md'} and the figures in {a.out}/ in {summary['timing_s']['total_s']:.1f} s")
    return EXIT_OK
