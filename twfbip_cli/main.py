"""`twfbip`: the command line, one module per subcommand over `twfbip_jax`, `sysid`, `experiments`.

Every subcommand reports bad input in one line on standard error and exits 2, a
runtime failure exits 1 (nothing written), Ctrl-C exits 130, SIGTERM 143 and SIGHUP
129, each with one line (docs/errors.md).
"""

from __future__ import annotations

import importlib
import os
import signal
import sys
import traceback

# Before numpy or jaxlib load OpenBLAS (jaxlib's LAPACK kernels are scipy's): XLA
# already calls those kernels from its own threads, one per core, and OpenBLAS's own
# pool under each of them only oversubscribes the cores (docs/errors.md). The caller
# can still ask for more.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from .args import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, UsageError

COMMANDS = {
    "simulate": ("twfbip_cli.simulate", "run a scenario and write its CSV"),
    "modes": ("twfbip_cli.modes", "natural frequencies of the linearised system about upright rest"),
    "fit": ("twfbip_cli.fit", "identify parameters from CSV logs (sysid)"),
    "compare": ("twfbip_cli.compare", "validate a fitted model on other logs: fit % and residual analysis"),
    "profile": ("twfbip_cli.profile", "profile likelihood intervals of a fit, beside its Wald intervals"),
    "posterior": ("twfbip_cli.posterior", "sample the posterior of a fit (NUTS): draws, R-hat, ESS, corner plot"),
    "reproduce": ("twfbip_cli.reproduce", "the paper's section IV: figures and report"),
    "montecarlo": ("twfbip_cli.montecarlo", "Monte Carlo of a scenario over parameter draws (or a fit's covariance)"),
    "sweep": ("twfbip_cli.sweep", "a grid of one or two parameters through a scenario"),
    "study": ("twfbip_cli.study", "the project's studies: convergence, basis bias, fit benchmark"),
    "control": ("twfbip_cli.control", "design (LQR) or gradient-tune a feedback controller; write gains.json"),
    "design": ("twfbip_cli.design", "design the input of a test: most precise parameters within the limits"),
}
USAGE = "usage: twfbip {" + ",".join(COMMANDS) + "} ...\n\n" + "".join(
    f"  {name:<10} {text}\n" for name, (_, text) in COMMANDS.items()
)


def _use_compilation_cache(command: str) -> str | None:
    """JAX's persistent compilation cache, so that a second run skips XLA's compile, and
    the program cache of single runs (`twfbip_jax.integration.program_cache`), so that it skips tracing.

    `TWFBIP_CACHE_DIR` sets the folder (default `~/.cache/twfbip-jax`);
    `TWFBIP_NO_CACHE=1` turns it off (the tests do, to leave the home folder alone).
    A folder that cannot be used (a file, read-only, `/proc`, a full disk) gives one
    warning line and a run without either cache. Returns the folder in use, if any.
    """
    if os.environ.get("TWFBIP_NO_CACHE"):
        return None
    # equinox's runtime checks are host callbacks, which make an executable uncacheable;
    # as NaN instead they still fail the run (every command checks for non-finite
    # results and the solver's status), so the compiled solve can be cached.
    os.environ.setdefault("EQX_ON_ERROR", "nan")
    import jax

    from twfbip_jax.integration import program_cache

    given = os.environ.get("TWFBIP_CACHE_DIR")
    folder = given or os.path.join(os.path.expanduser("~"), ".cache", "twfbip-jax")
    problem = program_cache.folder_problem(folder)
    if problem is not None:
        where = "TWFBIP_CACHE_DIR" if given else "the default cache folder"
        print(f"twfbip {command}: warning: {where} {folder}: {problem}; running without the cache "
              "(TWFBIP_NO_CACHE=1 turns it off)", file=sys.stderr, flush=True)
        return None
    jax.config.update("jax_compilation_cache_dir", folder)
    # And the traced programs of single runs, so that a second run skips Python tracing too.
    os.environ.setdefault(program_cache.ENVIRONMENT, os.path.join(folder, "programs"))
    # Every compile is cached, the small ones too: a fit's eager array operations are some
    # seventy programs of 10-200 ms each, seconds of a second run if compiled afresh.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return folder


def _fast_compile(cache_folder: str | None) -> None:
    """XLA:CPU's faster-compiling emitters where this XLA knows the flag (about a third less
    compile CPU; `twfbip_jax.integration.xla_flags`). The child Python that checks the
    flag runs once per jaxlib version when a cache folder keeps its answer, else every run."""
    from twfbip_jax.integration import xla_flags

    record = os.path.join(cache_folder, "xla-flags.json") if cache_folder else None
    xla_flags.use_fast_compile(record)


# Ensemble commands split a CPU into one XLA host device per core (before JAX starts):
# `simulate_ensemble` then runs one shard per core. Measured on the 2-core machine,
# two devices against the default single device: 1.83-2.03x at chunks 8-64 (BENCHMARKS.md).
HOST_DEVICE_COMMANDS = ("montecarlo", "sweep")


def _host_devices(command: str) -> None:
    """One host device per core for the ensemble commands, unless `XLA_FLAGS` already sets
    the count or JAX is already running (a caller in Python keeps its devices)."""
    flags = os.environ.get("XLA_FLAGS", "")
    if command not in HOST_DEVICE_COMMANDS or "jax" in sys.modules or "xla_force_host_platform_device_count" in flags:
        return
    cores = os.cpu_count() or 1
    if cores > 1:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={cores}".strip()


# The signals a user or a scheduler sends to stop a run: one line, status 128 + signal.
STOP_SIGNALS = {"SIGINT": "interrupted", "SIGTERM": "terminated (SIGTERM)", "SIGHUP": "hung up (SIGHUP)"}


def _exit_on_interrupt(command: str) -> None:
    """Ctrl-C (SIGINT), SIGTERM (a scheduler's stop, `kill`) and SIGHUP (the terminal
    closed) end the process at once with one line and status 130, 143 and 129.

    A KeyboardInterrupt can land inside a callback that swallows it (jaxlib's GC hook
    prints "Exception ignored" and the fit goes on), so the console entry point
    handles the signals itself. Nothing is half-written: results go through
    `files.atomic_path`, whose temporary file of a write under way is removed here
    (the old result stays whole), and the work before them writes nothing.
    """

    def handler(signum, frame):
        # Not imported here: twfbip_jax loads equinox, which must see EQX_ON_ERROR first.
        files = sys.modules.get("twfbip_jax.files")
        if files is not None:
            files.remove_temporaries()
        # A progress bar on the line is cleared first, so that the message is a line of its own.
        bars = sys.modules.get("tqdm")
        for bar in list(getattr(getattr(bars, "tqdm", None), "_instances", ())):
            try:
                bar.close()
            except Exception:  # noqa: BLE001 - the line stays as it is; the exit must not fail
                pass
        what = STOP_SIGNALS.get(signal.Signals(signum).name, "stopped")
        print(f"twfbip {command}: {what}; no partial files written", file=sys.stderr, flush=True)
        os._exit(EXIT_INTERRUPTED if signum == signal.SIGINT else 128 + signum)

    for name in STOP_SIGNALS:
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), handler)


def main(argv: list[str] | None = None) -> int:
    console = argv is None  # the `twfbip` command itself, not a caller in Python
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in ("-h", "--help"):
        sys.stdout.write(USAGE)
        return EXIT_OK
    if not argv:
        print(f"twfbip: expected a command: {', '.join(COMMANDS)} (twfbip --help)", file=sys.stderr)
        return EXIT_USAGE
    command, rest = argv[0], argv[1:]
    if console:
        _exit_on_interrupt(command)
    try:
        if command not in COMMANDS:
            raise UsageError(f"twfbip: unknown command {command!r}; expected one of {', '.join(COMMANDS)}")
        if not (rest and rest[0] in ("-h", "--help")):
            _host_devices(command)
            _fast_compile(_use_compilation_cache(command))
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
    except BrokenPipeError:
        # The reader stopped early (`twfbip simulate ... | head`): not an error of ours.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except OSError as e:  # the disk filled, a folder vanished, a file could not be read: not a bug of ours
        where = f"{e.filename}: " if e.filename else ""
        print(f"twfbip {command}: could not finish: {where}{e.strerror or e}; the files written before it are "
              "whole, the rest were not written", file=sys.stderr)
        return EXIT_FAILED
    except MemoryError:
        print(f"twfbip {command}: out of memory; nothing written (use fewer samples, modes or draws)", file=sys.stderr)
        return EXIT_FAILED
    except Exception as e:  # a failure no check foresaw: still one line, the traceback on request
        if os.environ.get("TWFBIP_DEBUG"):
            traceback.print_exc()
        text = " ".join(str(e).split())
        if "RESOURCE_EXHAUSTED" in text:
            print(f"twfbip {command}: out of memory in the compiled computation; nothing written "
                  "(use fewer samples, modes or draws)", file=sys.stderr)
        else:
            print(f"twfbip {command}: internal error ({type(e).__name__}: {text[:300]}); nothing written; "
                  "please report it (TWFBIP_DEBUG=1 shows the traceback)", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
