"""Files as every format reads and writes them: one contract for errors, atomic writes.

Every reader of the system opens its file through this module (:func:`read_bytes`,
:func:`read_text`, :func:`read_toml`), so that a file that is missing or cannot be read
raises :class:`~core.errors.InputError` naming the file and saying what to do:

- it does not exist: :class:`~core.errors.MissingFileError` (also a FileNotFoundError);
- it is a folder, may not be read (permission denied) or the system fails to read it;
- its text is not in the expected encoding: :class:`~core.errors.UndecodableFileError`
  (also a FileFormatError).

An invalid file raises :class:`~core.errors.FileFormatError` naming the file and the place
(line, section, key): :func:`read_toml` for a document that is not TOML, the readers for
the rest. Every writer writes through :func:`atomic_write`, so that a failed save never
leaves a truncated or half-written file.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import tomllib
from pathlib import Path

from ..errors import FileFormatError, InputError, MissingFileError, UndecodableFileError

__all__ = ["ASSETS", "atomic_write", "read_bytes", "read_text", "read_toml"]

ASSETS = Path(__file__).resolve().parents[2] / "assets"
"""The files the system ships (marker sets, mappings, the figure, scenes): ``assets/``
beside ``core/`` in a checkout and in the Blender extension alike."""

_ENCODING_NAMES = {"utf-8": "UTF-8", "utf-8-sig": "UTF-8", "utf8": "UTF-8", "ascii": "ASCII",
                   "latin-1": "Latin-1"}


def read_bytes(path, what: str, *, hint: str = "") -> bytes:
    """The content of the file at ``path``.

    Parameters
    ----------
    path : str or os.PathLike
    what : str
        What the file is, for the errors (e.g. ``"C3D file"``).
    hint : str
        What to do when the file does not exist (default: check the path), e.g.
        ``"learn one with StaticMask.learn"``.

    Raises
    ------
    MissingFileError
        No file at ``path``.
    InputError
        ``path`` is a folder, may not be read, or reading it fails.
    """
    path = Path(path)
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise MissingFileError(
            f"{what} {path} does not exist; {hint or 'check the path and the file name'}"
        ) from None
    except IsADirectoryError:
        raise InputError(_folder(what, path)) from None
    except PermissionError:
        if path.is_dir():  # Windows reports a folder as a permission error
            raise InputError(_folder(what, path)) from None
        raise InputError(f"cannot read {what} {path}: permission denied; make it readable "
                         "(chmod u+r) or give a copy you may read") from None
    except OSError as exc:
        raise InputError(f"cannot read {what} {path}: {exc.strerror or exc}; check the path "
                         "and the disk") from None


def _folder(what: str, path: Path) -> str:
    return f"{what} {path} is a folder, not a file; give the path of the file itself"


def read_text(path, what: str, *, encoding="utf-8", hint: str = "") -> str:
    """The text of the file at ``path``, decoded strictly.

    Parameters
    ----------
    path : str or os.PathLike
    what : str
        What the file is, for the errors (e.g. ``"TRC file"``).
    encoding : str or tuple of str
        The file's encoding, or encodings tried in turn (e.g. ``("utf-8-sig",
        "latin-1")``). ``"utf-8-sig"`` drops a byte-order mark.
    hint : str
        As for :func:`read_bytes`.

    Returns
    -------
    str
        Line endings ``\r\n`` and ``\r`` become ``\n``, as in Python's text mode.

    Raises
    ------
    MissingFileError, InputError
        As :func:`read_bytes`.
    UndecodableFileError
        The bytes are not text in (any of) the encoding(s).
    """
    data = read_bytes(path, what, hint=hint)
    encodings = (encoding,) if isinstance(encoding, str) else tuple(encoding)
    for enc in encodings:
        try:
            text = data.decode(enc)
        except UnicodeDecodeError as exc:
            error = exc
            continue
        return text.replace("\r\n", "\n").replace("\r", "\n") if "\r" in text else text
    name = " or ".join(dict.fromkeys(_ENCODING_NAMES.get(e.lower(), e) for e in encodings))
    raise UndecodableFileError(
        f"{what} {path} is not {name} text ({error.reason} at byte {error.start}); give the "
        f"{what} itself, saved as {name} text, not a binary or differently encoded file"
    ) from None


def read_toml(path, what: str, *, hint: str = "") -> dict:
    """The TOML document at ``path`` (UTF-8).

    Parameters
    ----------
    path : str or os.PathLike
    what : str
        What the file is, for the errors (e.g. ``"scene file"``).
    hint : str
        Added to the error when the file is not TOML, e.g. ``"a calibration file has
        [cam_N] tables"``.

    Raises
    ------
    MissingFileError, InputError, UndecodableFileError
        As :func:`read_text`.
    FileFormatError
        The file is not TOML: ``"{path} is not valid TOML: {parser's message with line
        and column}"``; its ``__cause__`` is the :class:`tomllib.TOMLDecodeError`.
    """
    path = Path(path)
    text = read_text(path, what)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise FileFormatError(f"{path} is not valid TOML: {exc}" + (f"; {hint}" if hint else "")
                              ) from exc


@contextlib.contextmanager
def atomic_write(path, mode: str = "w", *, encoding: str | None = "utf-8", newline=None):
    """Open a temporary file beside ``path``; on success it replaces ``path`` atomically.

    If the body of the ``with`` block raises, the temporary file is removed and an existing
    ``path`` is left untouched. The new file gets the permissions of the file it replaces
    (or the usual ``0o666 & ~umask`` for a new file), not the private ones of a temp file.

    Parameters
    ----------
    path : str or os.PathLike
        Destination file; its folder must exist.
    mode : {'w', 'wb'}
        Text or binary.
    encoding, newline
        As for :func:`open` (text mode only).

    Yields
    ------
    file object

    Raises
    ------
    InputError
        ``path`` is a folder, its folder does not exist or may not be written to (before
        anything is written).
    """
    path = Path(path)
    if mode not in ("w", "wb"):
        raise InputError(f"atomic_write mode must be 'w' or 'wb'; got {mode!r}")
    if path.is_dir():
        raise InputError(f"cannot write {path}: it is a folder; give the name of the file to "
                         "write")
    if not path.parent.is_dir():
        raise InputError(f"cannot write {path}: the folder {path.parent} does not exist; "
                         "create it first or write somewhere else")
    try:
        keep_mode = path.stat().st_mode & 0o7777
    except FileNotFoundError:
        keep_mode = None  # os.open below applies the umask to 0o666, as open() does
    try:
        fd, tmp = _create_temp(path)
    except PermissionError:
        raise InputError(f"cannot write {path}: no permission to write in {path.parent}; "
                         "choose a folder you may write to") from None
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
