"""2-D observations: image points per frame and camera, as CSV.

File layout (one row per image point, raw — distorted — pixel coordinates, OpenCV
convention: x right, y down, the centre of the top-left pixel at (0, 0))::

    frame,camera,x,y[,marker][,more columns...]
    0,left,612.25,400.5,wand_a
    0,right,700.0,388.125,

* ``frame``: integer (for plate calibration the pose number);
* ``camera``: the camera's name, as in the calibration file;
* ``x``, ``y``: pixels; ``nan`` is allowed and kept (an empty field is an error);
* ``marker`` (optional): the identified marker's name, empty where unidentified;
* further columns are kept in :attr:`Observations2D.extra`, as float where every value
  parses (an empty field is NaN), as strings otherwise.

Columns are found by name, so their order is free. Line numbers in error messages count the
header as line 1.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field
from itertools import repeat
from pathlib import Path

import numpy as np

from ..errors import FileFormatError, InputError
from .files import atomic_write, read_text

__all__ = ["Observations2D", "read_observations", "write_observations", "REQUIRED_COLUMNS"]

REQUIRED_COLUMNS = ("frame", "camera", "x", "y")
_NEEDS_QUOTES = frozenset(',"\r\n')


@dataclass(frozen=True, eq=False, kw_only=True)
class Observations2D:
    """Image points of several cameras over frames.

    Parameters
    ----------
    frame : (N,) int64
        Frame (or pose) number of each point.
    camera : (N,) int64
        Index into ``camera_names``.
    xy : (N, 2) float64
        Raw pixel coordinates; NaN allowed.
    marker : (N,) object array of str, or None
        Marker name per point, ``''`` where unidentified; None when there are no names.
    camera_names : list of str
        Unique camera names (a file's are in order of first appearance).
    extra : dict of str to (N,) arrays
        Further per-point columns.
    """

    frame: np.ndarray
    camera: np.ndarray
    xy: np.ndarray
    marker: np.ndarray | None = None
    camera_names: list[str]
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self):
        xy = np.array(self.xy, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise InputError(f"xy must have shape (N, 2); got shape {xy.shape}")
        n = len(xy)
        frame = _int_array(self.frame, "frame", n)
        camera = _int_array(self.camera, "camera", n)
        names = [str(c) for c in self.camera_names]
        if len(set(names)) != len(names) or "" in names:
            raise InputError(f"camera_names must be unique and non-empty; got {names}")
        if n and (camera.min() < 0 or camera.max() >= len(names)):
            raise InputError(
                f"camera indices must be in 0..{len(names) - 1} (one per camera name); "
                f"got values from {camera.min()} to {camera.max()}"
            )
        marker = None
        if self.marker is not None:
            marker = np.array(["" if m is None else str(m) for m in self.marker], dtype=object)
            if marker.shape != (n,):
                raise InputError(f"marker must have shape ({n},); got shape {marker.shape}")
        extra = {}
        for key, values in self.extra.items():
            a = np.array(values)
            if a.shape != (n,):
                raise InputError(f"extra column {key!r} must have shape ({n},); got {a.shape}")
            if key in REQUIRED_COLUMNS or key == "marker":
                raise InputError(f"extra column {key!r} clashes with a standard column")
            a.setflags(write=False)
            extra[str(key)] = a
        for a in (frame, camera, xy) + (() if marker is None else (marker,)):
            a.setflags(write=False)
        object.__setattr__(self, "xy", xy)
        object.__setattr__(self, "frame", frame)
        object.__setattr__(self, "camera", camera)
        object.__setattr__(self, "camera_names", names)
        object.__setattr__(self, "marker", marker)
        object.__setattr__(self, "extra", extra)

    def __len__(self) -> int:
        return len(self.xy)

    def select(self, index) -> Observations2D:
        """The points selected by a boolean mask ``(N,)`` or an index array (same cameras)."""
        return Observations2D(
            frame=self.frame[index],
            camera=self.camera[index],
            xy=self.xy[index],
            marker=None if self.marker is None else self.marker[index],
            camera_names=self.camera_names,
            extra={k: v[index] for k, v in self.extra.items()},
        )

    def frames(self) -> np.ndarray:
        """Sorted unique frame numbers ``(F,)``."""
        return np.unique(self.frame)

    def for_frame(self, frame: int) -> Observations2D:
        """The points of one frame, in file order."""
        return self.select(self.frame == frame)

    def _camera_positions(self, camera_names) -> tuple[np.ndarray, list[str]]:
        """Position in ``camera_names`` of each of our cameras, and that list."""
        if camera_names is None:
            return np.arange(len(self.camera_names), dtype=np.int64), list(self.camera_names)
        wanted = [str(c) for c in camera_names]
        if len(set(wanted)) != len(wanted):
            raise InputError(f"camera names must be unique; got {wanted}")
        unknown = [c for c in self.camera_names if c not in wanted]
        if unknown:
            raise InputError(
                f"the observations name cameras that are not among {', '.join(wanted)}: "
                f"{', '.join(unknown)}; rename them in the CSV (or the calibration) so they match"
            )
        return np.array([wanted.index(c) for c in self.camera_names], dtype=np.int64), wanted

    def points_by_camera(self, frame: int, camera_names=None) -> list[np.ndarray]:
        """The points of ``frame`` as one ``(N_i, 2)`` array per camera.

        Parameters
        ----------
        frame : int
        camera_names : sequence of str, optional
            Order of the returned list (default :attr:`camera_names`); it must contain all
            of :attr:`camera_names` (else :class:`InputError` lists the missing ones) and may
            name further cameras.

        Returns
        -------
        list of (N_i, 2) float64
            File order within each camera; ``(0, 2)`` where a camera saw nothing.
        """
        pos, names = self._camera_positions(camera_names)
        sel = self.frame == frame
        cam, xy = pos[self.camera[sel]], self.xy[sel]
        return [xy[cam == i] for i in range(len(names))]

    def by_camera_frame(self, camera_names=None):
        """Iterate over the frames in increasing order, as :meth:`points_by_camera` of each.

        Yields
        ------
        frame : int
        points : list of (N_i, 2) float64
            One array per camera of ``camera_names`` (default :attr:`camera_names`).
        """
        pos, names = self._camera_positions(camera_names)
        cam = pos[self.camera]
        order = np.lexsort((cam, self.frame))  # stable: file order within (frame, camera)
        frame, cam, xy = self.frame[order], cam[order], self.xy[order]
        bounds = np.flatnonzero(np.diff(frame)) + 1
        bounds = np.concatenate([[0], bounds, [len(frame)]]) if len(frame) else np.zeros(1, int)
        wanted = np.arange(len(names) + 1)
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            cuts = np.searchsorted(cam[a:b], wanted) + a
            yield int(frame[a]), [xy[cuts[i] : cuts[i + 1]] for i in range(len(names))]

    def reorder_cameras(self, camera_names) -> Observations2D:
        """The same points with :attr:`camera_names` replaced by ``camera_names``.

        ``camera_names`` (e.g. a calibration's order) must contain every camera of these
        observations — :class:`InputError` lists those it lacks — and may add cameras that
        have no points.
        """
        pos, names = self._camera_positions(camera_names)
        return Observations2D(
            frame=self.frame,
            camera=pos[self.camera],
            xy=self.xy,
            marker=self.marker,
            camera_names=names,
            extra=self.extra,
        )


def _int_array(values, name: str, n: int) -> np.ndarray:
    a = np.asarray(values)
    if a.shape != (n,):
        raise InputError(f"{name} must have shape ({n},) like xy; got shape {a.shape}")
    if a.size and not np.issubdtype(a.dtype, np.integer):
        if not np.all(np.isfinite(a)) or np.any(a != np.round(a)):
            raise InputError(f"{name} must hold integers; got dtype {a.dtype}")
    return np.array(a, dtype=np.int64)


# --- reading ----------------------------------------------------------------------------------


def _split_fields(body: str, n_cols: int, where: str) -> tuple[list[list[str]], np.ndarray]:
    """Columns of the data lines (lists of str) and the line number of each row.

    Unquoted files take a fast path (one ``str.split`` over the whole text); files with
    quotes go through the csv module.
    """
    if '"' in body:
        rows = list(csv.reader(io.StringIO(body)))
        lines = np.arange(2, len(rows) + 2)
        keep = [i for i, r in enumerate(rows) if r and any(f.strip() for f in r)]
        rows = [rows[i] for i in keep]
        lines = lines[keep]
        for row, line in zip(rows, lines, strict=True):
            if len(row) != n_cols:
                raise _wrong_count(where, line, len(row), n_cols)
        return [list(c) for c in zip(*rows, strict=True)] if rows else [
            [] for _ in range(n_cols)
        ], lines
    text_lines = body.split("\n")
    counts = np.fromiter(map(str.count, text_lines, repeat(",")), np.int64, len(text_lines))
    blank = counts == 0
    blank[blank] = [not text_lines[i].strip() for i in np.flatnonzero(blank)]
    lines = np.flatnonzero(~blank) + 2
    bad = np.flatnonzero((counts != n_cols - 1) & ~blank)
    if bad.size:
        raise _wrong_count(where, bad[0] + 2, counts[bad[0]] + 1, n_cols)
    if blank.any():
        text_lines = [t for t, b in zip(text_lines, blank, strict=True) if not b]
    fields = ",".join(text_lines).split(",") if text_lines else []
    return [fields[i::n_cols] for i in range(n_cols)], lines


def _wrong_count(where, line, got, n_cols) -> FileFormatError:
    return FileFormatError(
        f"{where}, line {line}: {got} fields, but the header has {n_cols}; every row needs a "
        "value for each column (leave marker empty, not absent, for an unidentified point)"
    )


def _parse(column: list[str], dtype, name: str, where: str, lines: np.ndarray) -> np.ndarray:
    try:
        return np.array(column, dtype=dtype)
    except (ValueError, OverflowError):
        convert = int if dtype is np.int64 else float
        for value, line in zip(column, lines, strict=True):
            try:
                convert(value)
            except (ValueError, OverflowError):
                kind = "an integer" if convert is int else "a number (or nan)"
                raise FileFormatError(
                    f"{where}, line {line}: {name} must be {kind}; got {value!r}"
                ) from None
        raise  # pragma: no cover - numpy and Python disagree on a value


def _categories(column: list[str]) -> tuple[np.ndarray, list[str]]:
    """Codes ``(N,)`` into the unique stripped values, which are in first-appearance order."""
    raw = dict.fromkeys(column)  # unique raw strings, first-appearance order (C speed)
    names = list(dict.fromkeys(v.strip() for v in raw))
    code = {v: names.index(v.strip()) for v in raw}
    return np.fromiter(map(code.__getitem__, column), np.int64, len(column)), names


def _extra_column(column: list[str]) -> np.ndarray:
    try:
        return np.array([v if v.strip() else "nan" for v in column], dtype=np.float64)
    except ValueError:
        return np.array(column, dtype=object)


def read_observations(path) -> Observations2D:
    """Read a 2-D observations CSV (see the module docstring).

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    Observations2D
        ``camera_names`` in order of first appearance.

    Raises
    ------
    InputError
        The file does not exist, cannot be read or is not UTF-8 text (see
        :mod:`core.formats.files`); the message names it.
    FileFormatError
        Missing or repeated columns, a row with the wrong number of fields, a frame that is
        not an integer, a coordinate that is not a number, an empty camera name; the message
        gives the file and the line number.
    """
    path = Path(path)
    where = str(path)
    text = read_text(path, "observations file", encoding="utf-8-sig")
    head, _, body = text.partition("\n")
    header = [h.strip() for h in next(csv.reader([head]), [])]
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise FileFormatError(
            f"{where}, line 1: the header lacks {', '.join(missing)}; it must name the columns "
            f"frame,camera,x,y[,marker,...]; got {head[:200]!r}"
        )
    dupes = sorted({h for h in header if header.count(h) > 1})
    if dupes or "" in header:
        raise FileFormatError(
            f"{where}, line 1: column names must be unique and non-empty; got {header}"
        )
    columns, lines = _split_fields(body, len(header), where)
    col = dict(zip(header, columns, strict=True))

    frame = _parse(col["frame"], np.int64, "frame", where, lines)
    xy = np.column_stack([_parse(col[c], np.float64, c, where, lines) for c in ("x", "y")]).reshape(
        -1, 2
    )
    camera, camera_names = _categories(col["camera"])
    if "" in camera_names:
        line = lines[camera == camera_names.index("")][0]
        raise FileFormatError(f"{where}, line {line}: empty camera name; name every camera")
    marker = None
    if "marker" in col:
        codes, names = _categories(col["marker"])
        marker = np.array(names, dtype=object)[codes] if len(codes) else np.zeros(0, object)
    extra = {h: _extra_column(c) for h, c in col.items() if h not in REQUIRED_COLUMNS + ("marker",)}
    return Observations2D(
        frame=frame, camera=camera, xy=xy, marker=marker, camera_names=camera_names, extra=extra
    )


# --- writing ----------------------------------------------------------------------------------


def _quoted(values: list[str]) -> list[str]:
    """CSV-quote the values that need it (commas, quotes, newlines, edge spaces)."""

    def q(v: str) -> str:
        if _NEEDS_QUOTES.intersection(v) or v != v.strip():
            return '"' + v.replace('"', '""') + '"'
        return v

    return [q(v) for v in values]


def _text_column(values) -> list[str]:
    strings = [str(v) for v in np.asarray(values, dtype=object).tolist()]
    unique = set(strings)
    if any(_NEEDS_QUOTES.intersection(u) or u != u.strip() for u in unique):
        return _quoted(strings)
    return strings


def _number_column(values: np.ndarray) -> list[str]:
    """Shortest exact text of each value (Python's repr: reads back bit for bit)."""
    return list(map(repr, values.tolist()))


def write_observations(path, obs: Observations2D) -> None:
    """Write ``obs`` as a CSV that :func:`read_observations` reads back exactly, atomically.

    Columns: ``frame,camera,x,y``, then ``marker`` when ``obs.marker`` is not None, then the
    ``extra`` columns. Coordinates are written with Python's shortest round-trip repr, so
    they read back bit for bit (NaN as ``nan``).
    """
    if not isinstance(obs, Observations2D):
        raise InputError(f"write_observations needs Observations2D; got {type(obs).__name__}")
    names = np.array(_quoted(obs.camera_names), dtype=object)
    header = list(REQUIRED_COLUMNS)
    columns = [
        list(map(str, obs.frame.tolist())),
        names[obs.camera].tolist(),
        _number_column(obs.xy[:, 0]),
        _number_column(obs.xy[:, 1]),
    ]
    if obs.marker is not None:
        header.append("marker")
        columns.append(_text_column(obs.marker))
    for key, values in obs.extra.items():
        header.append(key)
        numeric = np.issubdtype(values.dtype, np.number) or values.dtype == bool
        columns.append(_number_column(values) if numeric else _text_column(values))
    with atomic_write(path, newline="") as f:
        f.write(",".join(_quoted(header)) + "\n")
        if len(obs):
            f.write("\n".join(map(",".join, zip(*columns, strict=True))))
            f.write("\n")
