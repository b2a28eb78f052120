"""How the rig's files (marker sets, figures, mappings) are read: one way for all three.

The files are read through :func:`core.formats.files.read_toml`, so they keep the contract
of every file the system reads: a missing or unreadable file raises
:class:`~core.errors.InputError` naming the file, a file that is not TOML raises
:class:`~core.errors.FileFormatError` naming it (here with a hint at the rig files' usual
mistake, a table defined twice), and the readers raise FileFormatError naming the file and
the table for what is wrong inside (:func:`fail`).
"""

from __future__ import annotations

import tomllib

from ..errors import FileFormatError
from ..formats.files import read_toml

__all__ = ["read_rig_file", "fail"]


def read_rig_file(path, what: str, *, hint: str = "", hint_if: str = "") -> dict:
    """The TOML document of a rig file.

    Parameters
    ----------
    path : str or os.PathLike
    what : str
        What the file is, for the errors (e.g. ``"marker-set file"``).
    hint : str
        Added after "is not valid TOML" when the file is not TOML, e.g.
        ``"(a bone defined twice?)"``.
    hint_if : str
        Only add ``hint`` when the TOML parser's message contains this (case-insensitive);
        empty: always.

    Raises
    ------
    InputError
        The file does not exist or cannot be read.
    FileFormatError
        It is not TOML (the file and the parser's line and column).
    """
    try:
        return read_toml(path, what)
    except FileFormatError as exc:
        cause = exc.__cause__
        if not hint or not isinstance(cause, tomllib.TOMLDecodeError):
            raise
        if hint_if and hint_if.lower() not in str(cause).lower():
            raise
        raise FileFormatError(f"{path} is not valid TOML {hint}: {cause}") from cause


def fail(path, message: str):
    """Raise the FileFormatError of a rig file: ``"{path}: {message}"``."""
    raise FileFormatError(f"{path}: {message}")
