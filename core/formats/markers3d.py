"""3-D marker files of any supported kind, chosen by extension: C3D, TRC, points CSV.

>>> take = read_markers("walk.c3d")          # doctest: +SKIP
>>> write_markers("walk.trc", take)           # doctest: +SKIP
"""

from __future__ import annotations

from pathlib import Path

from ..errors import FileFormatError, InputError, MissingFileError
from ..take import Take
from .c3d import read_c3d, write_c3d
from .points_csv import read_points_csv, write_points_csv
from .trc import read_trc, write_trc

__all__ = ["read_markers", "write_markers", "SUPPORTED"]

SUPPORTED = {
    ".c3d": (read_c3d, write_c3d),
    ".trc": (read_trc, write_trc),
    ".csv": (read_points_csv, write_points_csv),
}


def _kind(path, action: str, error):
    suffix = Path(path).suffix.lower()
    if suffix not in SUPPORTED:
        raise error(
            f"cannot {action} {Path(path).name!r}: unknown extension {suffix or '(none)'!r}; "
            f"marker files must be {', '.join(SUPPORTED)}"
        )
    return SUPPORTED[suffix]


def read_markers(path, **options) -> Take:
    """Read a C3D, TRC or points-CSV file into a :class:`~core.take.Take` (metres).

    ``options`` go to the reader (e.g. ``rate=`` for a CSV).

    Raises
    ------
    MissingFileError
        No file at ``path`` (an :class:`~core.errors.InputError` and a FileNotFoundError).
    InputError
        The file is a folder or cannot be read (the reader's :mod:`core.formats.files`).
    FileFormatError
        An unknown extension or a malformed file (naming the file and the place).
    """
    reader, _ = _kind(path, "read", FileFormatError)
    if not Path(path).exists():
        raise MissingFileError(f"no marker file at {path}; check the path and the file name")
    return reader(path, **options)


def write_markers(path, take: Take, **options) -> None:
    """Write ``take`` as C3D (mm), TRC (m, Y-up) or points CSV (m) by ``path``'s extension.

    ``options`` go to the writer (e.g. ``storage="integer"`` for C3D, ``units="mm"`` for
    TRC). Every writer replaces the file atomically.
    """
    _, writer = _kind(path, "write", InputError)
    writer(path, take, **options)
