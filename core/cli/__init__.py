"""The ``primas`` command line: argument parsing only.

One module per subcommand (``NAME``, ``HELP``, ``add_arguments(parser)``, ``run(args)``),
discovered by :mod:`.command`, so adding a subcommand is adding one file; each parses its
options and calls the stages' API. :class:`~core.errors.PrimasError` messages are printed
without a traceback and give exit status 2.
"""

from .command import build_parser, main

__all__ = ["build_parser", "main"]
