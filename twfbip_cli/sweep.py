"""`twfbip sweep`: a grid of one or two parameters through a scenario (shares `montecarlo`'s engine)."""

from __future__ import annotations

from . import montecarlo


def build_parser():
    return montecarlo.build_parser("sweep")


def main(argv: list[str]) -> int:
    return montecarlo.main(argv, prog="sweep")
