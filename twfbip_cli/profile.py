"""`twfbip profile`: profile likelihood intervals of a fit, beside its Wald intervals.

    twfbip profile RESULT.json LOG.csv [LOG2.csv ...] [--param NAME]... [--points K]
        [--level P] [--out profile.json] [--plot profile.png] [--quiet]

Rebuilds the fit from its result file and logs (`sysid.uncertainty.rebuild`), then, for
each named free value (a label such as `zeta[1,1]`, or a whole field; default every free
value), holds it on a grid around the estimate and re-optimises the others until the cost
rises by the chi-square threshold or a bound is hit (`sysid.uncertainty.profile`). Prints
the profile and Wald intervals side by side and names the practically non-identifiable
values (a side that stays below the threshold). `--out` holds `intervals` and `wald`
(`{NAME: [lo, hi]}`, null for an open side) and every profile's grid. Exit status: 0
profiled, 1 the simulation failed at the estimate (nothing written), 2 bad input.
"""

from __future__ import annotations

import argparse
import sys

from twfbip_jax.files import write_json

from .args import EXIT_FAILED, Parser, UsageError, check_output_paths, int_at_least, progress, write_results
from .fit_result import add_result_arguments, rebuild_fit


def _level(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a probability in (0, 1), got {text!r}") from None
    if not 0 < v < 1:
        raise argparse.ArgumentTypeError(f"expected a probability in (0, 1), got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="twfbip profile",
        description="Profile likelihood intervals of a fit (a result file of `twfbip fit`): each free value "
        "held on a grid, the others re-optimised; printed beside the Wald intervals, with the values the data "
        "do not bound named.",
    )
    add_result_arguments(p)
    p.add_argument("--param", action="append", default=[], metavar="NAME",
                   help="free value to profile: a label (zeta[1,1], gamma[0], y0.theta1[0]) or a whole field (zeta); "
                        "repeatable (default: every free value)")
    p.add_argument("--points", type=int_at_least(1), default=8, metavar="K",
                   help="grid steps per side up to 1.25 Wald half-widths; the steps then grow until the threshold "
                        "or a bound (default 8)")
    p.add_argument("--level", type=_level, default=0.95, metavar="P",
                   help="confidence level of the intervals (default 0.95: threshold 3.84)")
    p.add_argument("--out", metavar="profile.json", help="write the intervals and profiles (JSON, atomically; default: not written)")
    p.add_argument("--plot", metavar="profile.png", help="plot the profiles with both intervals (.png, .pdf, .svg; default: none)")
    p.add_argument("--quiet", action="store_true", help="no progress output (default: progress on stderr)")
    return p


def main(argv: list[str]) -> int:
    """Entry point of `twfbip profile`; `argv` excludes the subcommand name."""
    from sysid.uncertainty.profile import ProfileError, element_indices, profile_problem

    args = build_parser().parse_args(argv)
    say = progress(args.quiet)
    check_output_paths({"--out": args.out, "--plot": args.plot}, figures=("--plot",))
    fit = rebuild_fit(args.result, args.logs)
    names = args.param or fit.labels
    try:
        element_indices(fit.labels, names)
    except ProfileError as e:
        raise UsageError(str(e)) from None
    say(f"profiling {', '.join(names)} of {args.result} ({len(fit.labels)} free values, both sides of each in one "
        "batch); the first call compiles (about a minute)")
    try:
        prof = profile_problem(fit.problem, names, sigma2=fit.sigma2, points=args.points, level=args.level, say=say)
    except ProfileError as e:
        print(f"twfbip profile: error: {e}; nothing written", file=sys.stderr)
        return EXIT_FAILED
    say(f"profiled in {prof.seconds:.1f} s ({prof.solves} batched solves, "
        f"{prof.seconds / len(prof.profiles):.1f} s per value)")
    print(prof.summary())
    for label in prof.non_identifiable:
        print(f"twfbip profile: warning: {label} is {prof[label].verdict}", file=sys.stderr)
    data = {"result": args.result, "logs": list(args.logs), **prof.to_json()}

    def plot(path):
        from sysid.uncertainty.plots import plot_profile

        plot_profile(prof, path)

    return write_results(((args.out, lambda path: write_json(path, data)), (args.plot, plot)), "twfbip profile", say)
