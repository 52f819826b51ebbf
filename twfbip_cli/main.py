"""`twfbip`: the command line, one module per subcommand over `twfbip_jax`, `sysid`, `experiments`.

Every subcommand reports bad input in one line on standard error and exits 2, a
runtime failure exits 1 (nothing written), Ctrl-C exits 130 with one line
(docs/errors.md).
"""

from __future__ import annotations

import importlib
import sys

from .args import EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, UsageError

COMMANDS = {
    "simulate": ("twfbip_cli.simulate", "run a scenario and write its CSV"),
    "modes": ("twfbip_cli.modes", "natural frequencies of the linearised system about upright rest"),
    "fit": ("twfbip_cli.fit", "identify parameters from CSV logs (sysid)"),
    "compare": ("twfbip_cli.compare", "validate a fitted model on other logs: fit % and residual analysis"),
    "reproduce": ("twfbip_cli.reproduce", "the paper's section IV: figures and report"),
    "study": ("twfbip_cli.study", "the project's studies: convergence, basis bias, fit benchmark"),
}
USAGE = "usage: twfbip {" + ",".join(COMMANDS) + "} ...\n\n" + "".join(
    f"  {name:<10} {text}\n" for name, (_, text) in COMMANDS.items()
)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in ("-h", "--help"):
        sys.stdout.write(USAGE)
        return EXIT_OK
    if not argv:
        print(f"twfbip: expected a command: {', '.join(COMMANDS)} (twfbip --help)", file=sys.stderr)
        return EXIT_USAGE
    command, rest = argv[0], argv[1:]
    try:
        if command not in COMMANDS:
            raise UsageError(f"twfbip: unknown command {command!r}; expected one of {', '.join(COMMANDS)}")
        module = importlib.import_module(COMMANDS[command][0])
        return module.main(rest)
    except UsageError as e:
        msg = str(e)
        if not msg.startswith("twfbip"):
            msg = f"twfbip {command}: {msg}"
        print(msg, file=sys.stderr)
        return EXIT_USAGE
    except SystemExit as e:  # --help
        return int(e.code or 0) if not isinstance(e.code, str) else EXIT_USAGE
    except KeyboardInterrupt:
        # Every writer is atomic, so an interrupt leaves old files whole and no partial ones.
        print(f"twfbip {command}: interrupted; no partial files written", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
