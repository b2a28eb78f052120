"""The ``primas`` command line: argument parsing only.

One module per subcommand (``NAME``, ``HELP``, ``add_arguments(parser)``, ``run(args)``),
discovered by :mod:`.command`, so adding a subcommand is adding one file; each parses its
options and calls the stages' API. Errors in the input or the work
(:class:`~core.errors.PrimasError`, an :class:`OSError` on a file) are printed as one line
without a traceback and give exit status 1; usage errors (argparse's) give 2.
"""

from .command import build_parser, main

__all__ = ["build_parser", "main"]
