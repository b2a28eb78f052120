"""Files as every format reads and writes them: one contract for errors, atomic writes.

Every reader of the system opens its file through this module, so that a missing or
unreadable file raises :class:`~core.errors.InputError` naming the file, and every writer
writes through :func:`atomic_write`, so that a failed save never leaves a truncated or
half-written file. An invalid file raises :class:`~core.errors.FileFormatError` naming the
place (the reader's job).
"""

from __future__ import annotations

import contextlib
import os
import secrets
import tomllib
from pathlib import Path

from ..errors import FileFormatError, InputError

__all__ = ["ASSETS", "atomic_write", "read_toml"]

ASSETS = Path(__file__).resolve().parents[2] / "assets"
"""The files the system ships (marker sets, mappings, the figure, scenes): ``assets/``
beside ``core/`` in a checkout and in the Blender extension alike."""


def read_toml(path, what: str) -> dict:
    """The TOML document at ``path``; ``what`` names the file in the errors (e.g. "scene
    file"): InputError when it does not exist, FileFormatError when it is not TOML."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{what} {path} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise FileFormatError(f"{path} is not valid TOML: {exc}") from exc


@contextlib.contextmanager
def atomic_write(path, mode: str = "w", *, encoding: str | None = "utf-8", newline=None):
    """Open a temporary file beside ``path``; on success it replaces ``path`` atomically.

    If the body of the ``with`` block raises, the temporary file is removed and an existing
    ``path`` is left untouched. The new file gets the permissions of the file it replaces
    (or the usual ``0o666 & ~umask`` for a new file), not the private ones of a temp file.

    Parameters
    ----------
    path : str or os.PathLike
        Destination file; its directory must exist.
    mode : {'w', 'wb'}
        Text or binary.
    encoding, newline
        As for :func:`open` (text mode only).

    Yields
    ------
    file object
    """
    path = Path(path)
    if mode not in ("w", "wb"):
        raise InputError(f"atomic_write mode must be 'w' or 'wb'; got {mode!r}")
    try:
        keep_mode = path.stat().st_mode & 0o7777
    except FileNotFoundError:
        keep_mode = None  # os.open below applies the umask to 0o666, as open() does
    fd, tmp = _create_temp(path)
    try:
        kwargs = {} if "b" in mode else dict(encoding=encoding, newline=newline)
        with os.fdopen(fd, mode, **kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        if keep_mode is not None:
            os.chmod(tmp, keep_mode)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _create_temp(path: Path) -> tuple[int, Path]:
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp"
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"could not create a temporary file beside {path}")
