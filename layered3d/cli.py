"""Command-line entry point: ``layered3d SUBCOMMAND ...``.

Each subcommand lives in its own module under :mod:`layered3d.commands` and exposes
``register(subparsers)``, which adds its parser and sets ``func`` to a callable taking the
parsed ``argparse.Namespace`` and returning an exit code.

``-q``/``--quiet`` and ``-v``/``--verbose`` (repeatable) are global options: before the
subcommand (``layered3d -v optimize ...``) or among its own options (``layered3d optimize
... -v``); they set what :mod:`layered3d.console` shows. Exit codes: see
:mod:`layered3d.errors` and :data:`EPILOG`.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import logging
import os
import re
import sys
from collections.abc import Sequence

from layered3d import console
from layered3d.commands import COMMANDS
from layered3d.errors import EXIT_INTERRUPTED, REPORTED_ERRORS, error_text, exit_code
from layered3d.jobfile import AFTER_COMMAND_DESTS, prepare_job

log = logging.getLogger(__name__)

#: The end of ``layered3d --help``: verbosity and exit codes (as README, "Exit codes").
EPILOG = """\
output:
  -q shows only errors and the data a command exists to print (no progress, notes or
  warnings); the default adds status lines, warnings and progress; -v adds the libraries'
  info records, -vv their debug records (on stderr, as "layered3d: info: ...").
  -q/-v go before the command or among its options.

exit codes:
  0    success
  1    runtime error: an input missing, unreadable or malformed, inputs that do not fit
       each other or the options, a plan over the memory budget, a failed solve, a device
       that does not answer, out of memory
  2    usage error: the command line or job file is wrong by itself (unknown option or
       key, a value out of range, contradicting or inapplicable options, a needed option
       missing)
  130  interrupted (Ctrl-C)
"""

_VERBOSE_FLAG = re.compile(r"^-v+$")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """Build the top-level parser with every registered subcommand.

    ``only`` (a command name) builds that command's parser alone: every other command gets a
    parser with its help but no options, and its module is not imported (nor what it
    imports), so that ``layered3d COMMAND`` starts as fast as that command allows; any other
    name (``""``) builds none (enough for ``layered3d --help``, which lists the commands from
    :data:`layered3d.commands.COMMANDS`, and for its errors). ``None`` builds them all.
    """
    parser = argparse.ArgumentParser(
        prog="layered3d",
        description="Layered 3D light field displays: masks, printing, alignment, backlight.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"layered3d {package_version()}")
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="show only errors and the command's own data")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="show the libraries' info records (-vv: debug records too)")
    # every namespace holds the after-command forms too (a command may not take them)
    parser.set_defaults(**{AFTER_COMMAND_DESTS[0]: False, AFTER_COMMAND_DESTS[1]: 0})
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, entry in COMMANDS.items():
        if only is None or name == only:
            importlib.import_module(entry.module).register(sub)
        else:
            sub.add_parser(name, help=entry.help)
    for command in sub.choices.values():
        command.add_argument("--config", metavar="JOB.toml",
                             help="job file: any of these options as TOML keys named like the "
                                  "long options (input = \"views/\", layers = 5); options given "
                                  "here override it (see README, Job files)")
        g = command.add_argument_group("output (also accepted before the command)")
        g.add_argument("-q", "--quiet", dest=AFTER_COMMAND_DESTS[0], action="store_true",
                       default=argparse.SUPPRESS,
                       help="show only errors and the command's own data")
        g.add_argument("-v", "--verbose", dest=AFTER_COMMAND_DESTS[1], action="count",
                       default=argparse.SUPPRESS,
                       help="show info records (-vv: debug records too)")
    return parser


def split_global(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """``argv`` split into the global output options before the command and the rest
    (``["-v", "optimize", "x"]`` → ``(["-v"], ["optimize", "x"])``)."""
    args = list(argv)
    i = 0
    while i < len(args) and (args[i] in ("-q", "--quiet", "--verbose")
                             or _VERBOSE_FLAG.match(args[i])):
        i += 1
    return args[:i], args[i:]


def verbosity_of(quiet: bool, verbose: int) -> int:
    """The verbosity the options ask for: ``-q`` (before or after the command) wins, else the
    count of ``-v``."""
    return console.QUIET if quiet else int(verbose)


def package_version() -> str:
    """The installed package's version (``pyproject.toml``), or ``unknown`` where the package
    is not installed (run from a source tree)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("layered3d")
    except PackageNotFoundError:
        return "unknown"


def command_parser(parser: argparse.ArgumentParser, command: str) -> argparse.ArgumentParser | None:
    """The parser of subcommand ``command`` of :func:`build_parser`'s parser (``None`` if it
    has none)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices.get(command)
    return None


#: Arrays of this many bytes or more are mapped on their own (:func:`limit_heap_growth`).
HEAP_MMAP_THRESHOLD = 32 << 20
#: Freed heap memory kept for reuse before glibc returns it (:func:`limit_heap_growth`).
HEAP_TRIM_THRESHOLD = 64 << 20


def limit_heap_growth() -> None:
    """Set glibc's heap policy for a run: arrays of 32 MiB or more (glibc's largest mmap
    threshold) are mapped on their own and go back to the system when freed; smaller ones
    come from the heap, which keeps up to 64 MiB of freed memory for the next ones.

    glibc's default raises its mmap threshold to 32 MiB after the first large ``free`` and keeps
    freed arrays of that size resident (at the thesis reference size peak RSS grew from 626 to
    757 MB); a fixed 1 MiB threshold kept peak memory down but made every new array of 1 MiB
    or more fault in its pages afresh: the output stage's per-view sRGB, error and metric
    arrays (3 MiB at 512² RGB) then took 3× their time, 36 against 12 ms a view, the
    reference size's output stage 8.5 s against 4.4 s, and every solver iteration faulted in
    its layer-sized arrays (issue 17, 2-core AMD EPYC; with an 8 MiB threshold the reference
    solve took 7.6 s, with 32 MiB 7.3 s, peak RSS 838 against 860 MB). The heap's 64 MiB
    bound keeps the peak within a few % of the arrays alive at once; large arrays are mapped
    with transparent huge pages where the system allows (numpy asks for them from 4 MiB).
    No-op where glibc's ``mallopt`` is not available.
    """
    from optimize.heap import set_heap_policy

    set_heap_policy(HEAP_MMAP_THRESHOLD, HEAP_TRIM_THRESHOLD)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the process exit code (0 success, 1 runtime error, 2 usage error,
    130 interrupted; argparse exits 2 itself for a command line it cannot parse).

    ``argv`` ``None`` (the command line of the process: the ``layered3d`` script, ``python -m
    layered3d``) also prepares a quick exit (:func:`quick_exit`).
    """
    if argv is None:
        try:
            return _main(sys.argv[1:])
        finally:
            quick_exit()
    return _main(argv)


def quick_exit() -> None:
    """Let the interpreter exit without walking the objects the command made.

    At exit Python collects garbage over every object still alive; after a solve numba's
    compiler state holds so many that this took 0.5 s (issue 17, bench_endtoend's ``exit``),
    as long as a small solve. Moving them to the collector's permanent generation
    (:func:`gc.freeze`) skips that walk; objects are still released by reference counting,
    ``atexit`` handlers and ``weakref.finalize`` callbacks still run, and the memory goes back
    with the process. Only for the process's own command (``main()`` without ``argv``): a
    caller that goes on running keeps its collector as it was.
    """
    gc.freeze()


def _main(argv: Sequence[str]) -> int:
    limit_heap_growth()
    argv = list(argv)
    _head, rest = split_global(argv)
    command = rest[0] if rest and not rest[0].startswith("-") else ""
    parser = build_parser(only=command)
    sub = command_parser(parser, command)
    try:
        job = prepare_job(sub, command, rest[1:]) if sub is not None else None
    except REPORTED_ERRORS as exc:  # the job file (UsageError)
        print(f"layered3d {command}: error: {error_text(exc)}", file=sys.stderr)
        return exit_code(exc)
    args = parser.parse_args(argv)
    args.job = job
    with console.configured(verbosity_of(args.quiet or bool(args.quiet_after),
                                         args.verbose + int(args.verbose_after or 0))):
        try:
            return int(args.func(args) or 0)
        except REPORTED_ERRORS as exc:
            if os.environ.get("LAYERED3D_DEBUG"):
                raise
            log.debug("the error's traceback:", exc_info=True)
            print(f"layered3d {args.command}: error: {error_text(exc)}", file=sys.stderr)
            return exit_code(exc)
        except KeyboardInterrupt:
            print(f"layered3d {args.command}: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
