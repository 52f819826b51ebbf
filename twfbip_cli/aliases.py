"""Old option spellings, kept one release after a rename: each still works and says its new name.

An option name means one thing across every subcommand (`tests/test_cli_options.py`
holds the table of shared names). When a name had to change, the old spelling is
registered here as a hidden alias of the new option: it parses as the new one does
(same type, choices and destination) and prints one line on standard error naming
the new spelling, e.g.

    twfbip simulate: --init is deprecated and goes in the next release; use --y0
"""

from __future__ import annotations

import argparse
import sys
from typing import Callable, Sequence

class DeprecatedAlias(argparse.Action):
    """Parses as `target` does, after one line on stderr; `convert` maps the old value to the
    new option's values (a list: one call of the target each)."""

    def __init__(self, option_strings, dest, *, target: argparse.Action, new: str,
                 convert: Callable[[object], Sequence[object]] | None = None, **kwargs):
        super().__init__(option_strings, dest, **kwargs)
        self.target, self.new, self.convert = target, new, convert

    def __call__(self, parser, namespace, values, option_string=None):
        said = namespace.__dict__.setdefault("_deprecated_said", set())
        if option_string not in said:
            said.add(option_string)
            print(f"{parser.prog}: {option_string} is deprecated and goes in the next release; use {self.new}",
                  file=sys.stderr)
        for value in (self.convert(values) if self.convert else [values]):
            self.target(parser, namespace, value, self.target.option_strings[0])


def option(parser: argparse.ArgumentParser, name: str) -> argparse.Action:
    """The action of option `name` in `parser`."""
    for action in parser._actions:
        if name in action.option_strings:
            return action
    raise KeyError(name)


def deprecated_alias(parser: argparse.ArgumentParser, old: str, new: str, *, says: str | None = None,
                     convert: Callable[[object], Sequence[object]] | None = None, nargs=None,
                     choices: Sequence[str] | None = None, metavar: str | None = None) -> None:
    """Register `old` as a hidden, deprecated spelling of the existing option `new`.

    Without `convert` the alias takes the target's arguments (type, choices, nargs);
    with it, `nargs`/`choices` describe the old option's own arguments and `convert`
    turns them into the new option's values. `says` is the replacement shown to the
    user (default `new`).
    """
    target = option(parser, new)
    kwargs: dict = {"dest": target.dest, "default": argparse.SUPPRESS, "help": argparse.SUPPRESS,
                    "action": DeprecatedAlias, "target": target, "new": says or new, "convert": convert}
    if convert is None:
        kwargs["nargs"] = target.nargs
        if target.nargs != 0:
            kwargs.update(type=target.type, choices=target.choices, metavar=target.metavar)
    else:
        kwargs.update(nargs=nargs, choices=choices, metavar=metavar)
    alias = parser.add_argument(old, **kwargs)
    alias.deprecated_for = says or new


def is_deprecated(action: argparse.Action) -> bool:
    return isinstance(action, DeprecatedAlias)
