"""The ``primas`` command: the parser of every subcommand, and :func:`main`.

Each subcommand is a module of :mod:`core.cli` defining ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``; modules are discovered, so adding a
subcommand is adding one file.

Exit status: 0 on success; 1 for every error in the input or the work (a
:class:`~core.errors.PrimasError`, or an :class:`OSError` on a file that escaped the
readers), printed as one line ``primas CMD: error: MESSAGE`` without a traceback; 2 for a
usage error as argparse reports it (unknown option, missing required option, bad choice);
130 when interrupted.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import pkgutil
import sys

from .. import __version__
from ..errors import PrimasError

TESTED_BLENDER = ("5.0.1", "4.5.4")
"""The Blender versions (the ``bpy`` module) the system is tested with: the first is
pyproject.toml's optional dependency ``blender`` (``bpy==5.0.1``), the second the 4.5 LTS
the Makefile's ``test-blender45`` installs (``bpy==4.5.4``); tests/test_cli_errors.py
checks that both files (and the README) say so."""

ERROR, INTERRUPTED = 1, 130
"""Exit statuses: an error in the input or the work; interrupted (SIGINT). A usage error
exits with argparse's own status, 2."""


def _command_modules():
    package = importlib.import_module(__package__)
    for info in sorted(pkgutil.iter_modules(package.__path__), key=lambda i: i.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__package__}.{info.name}")
        if hasattr(module, "run") and hasattr(module, "NAME"):
            yield module


def version_line() -> str:
    """What ``primas --version`` prints: the version and the tested Blender versions."""
    return f"primas {__version__} (tested with Blender {' and '.join(TESTED_BLENDER)})"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="primas",
        description="PRIMAS for Blender: marker-based optical motion capture.",
        epilog="Exit status: 0 done, 1 an error in the input or the work (one line "
               "'primas COMMAND: error: ...'), 2 a usage error, 130 interrupted.",
    )
    parser.add_argument("--version", action="version", version=version_line(),
                        help="print the version and the Blender versions it is tested with")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module in _command_modules():
        p = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)  # a usage error exits here with status 2
    try:
        return int(args._run(args) or 0)
    except PrimasError as exc:
        return _error(args.command, str(exc) or type(exc).__name__)
    except KeyboardInterrupt:
        print(f"primas {args.command}: interrupted", file=sys.stderr)
        return INTERRUPTED
    except BrokenPipeError:
        return 0
    except OSError as exc:  # a file the readers and writers did not turn into a PrimasError
        return _error(args.command, os_error_message(exc))


def _error(command: str, message: str) -> int:
    """Print ``primas COMMAND: error: MESSAGE`` as one line; the status of an error."""
    line = "; ".join(part.strip() for part in message.splitlines() if part.strip())
    print(f"primas {command}: error: {line}", file=sys.stderr)
    return ERROR


_WHAT_TO_DO = {
    errno.ENOENT: "check the path (its folder must exist)",
    errno.EISDIR: "it is a folder; give the path of a file",
    errno.ENOTDIR: "a part of the path is a file, not a folder; check the path",
    errno.EEXIST: "something is in the way (a file where a folder goes?); move it or give "
                  "another path",
    errno.EACCES: "check the permissions (chmod) or give a path you may use",
    errno.EPERM: "check the permissions (chmod) or give a path you may use",
    errno.ENOSPC: "free some disk space or give a path on another disk",
    errno.EROFS: "the disk is read-only; give a path on a writable disk",
    errno.EADDRINUSE: "another program uses that address; give another port or stop it",
    errno.EADDRNOTAVAIL: "no network interface has that address; give one of this machine",
}


def os_error_message(exc: OSError) -> str:
    """One line for an :class:`OSError`: the file (or files), what the system said and what
    to do, e.g. ``out/x.toml: No such file or directory; check the path (its folder must
    exist)``."""
    reason = exc.strerror or str(exc) or type(exc).__name__
    files = [str(f) for f in (exc.filename, exc.filename2) if f is not None]
    where = " -> ".join(files)
    todo = _WHAT_TO_DO.get(exc.errno, "check the path and the disk" if files else "")
    return "; ".join(part for part in (f"{where}: {reason}" if where else reason, todo) if part)
