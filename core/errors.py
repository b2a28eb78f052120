"""Exception classes of the PRIMAS core.

Every error the core raises on purpose is a :class:`PrimasError`. Errors caused by the
caller's input are also :class:`ValueError` (like scipy and numpy), so generic handlers keep
working. Messages say what was wrong and what to do instead; the command line prints them
without a traceback and exits non-zero, the Blender add-on reports them in the UI.

Files (read through :mod:`core.formats.files`): one that is missing or cannot be read
raises :class:`InputError` (:class:`MissingFileError` when it does not exist,
:class:`UndecodableFileError` when its text cannot be decoded), one whose content is
invalid :class:`FileFormatError`; both name the file.
"""


class PrimasError(Exception):
    """Base class of every error raised by the PRIMAS core."""


class InputError(PrimasError, ValueError):
    """An argument has the wrong shape, dtype, range or value."""


class ImageError(InputError):
    """A camera image cannot be processed (wrong shape, dtype, NaN, ...)."""


class FileFormatError(PrimasError, ValueError):
    """A file is malformed, truncated or of an unsupported variant."""


class MissingFileError(InputError, FileNotFoundError):
    """A file to read does not exist.

    Also a :class:`FileNotFoundError`, so that callers catching that (or :class:`OSError`)
    keep working.
    """


class UndecodableFileError(InputError, FileFormatError):
    """A text file to read is not in the expected encoding (a binary file, say).

    An :class:`InputError` like every file that cannot be read, and also a
    :class:`FileFormatError`, which the text readers raised for it before.
    """


class CalibrationError(PrimasError):
    """A calibration cannot be computed from the given recordings."""


class ReconstructionError(PrimasError):
    """Matching or 3-D reconstruction cannot proceed."""


class ProtocolError(PrimasError, ValueError):
    """A live-capture packet is malformed."""
