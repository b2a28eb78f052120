"""3-D points as CSV, long format: one row per marker and frame.

File layout (metres; the reconstruction's output)::

    frame,marker,x,y,z,residual,cameras
    1,LASI,0.1025,0.3321,0.9410,0.12,4
    1,17,0.5500,-0.2000,1.0100,0.30,2
    1,,0.0100,0.0200,0.0300,0.25,2

* ``frame``: integer frame number;
* ``marker``: a label, a track id, or empty for an unidentified point;
* ``x``, ``y``, ``z``: metres in the project's world (Blender's: Z up — a take with another
  ``metadata["up_axis"]`` is turned by :func:`~core.take.up_axis_rotation` on writing);
  ``residual``: RMS reprojection error in px (``nan`` where
  unknown; 0 = interpolated or filtered); ``cameras``: how many cameras saw the point.

Columns are found by name (order free; ``residual`` and ``cameras`` optional on read, an
optional ``time`` column in seconds gives the rate). :func:`write_points_csv` writes only
observed samples — plus rows of NaN coordinates for every marker at the first frame and one
at the last frame if it is empty, so the label order and the frame range survive — and
reads back bit for bit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import FileFormatError, InputError
from ..take import Take, up_axis_rotation
from .files import atomic_write, read_text
from .observations_csv import (
    _categories,
    _number_column,
    _parse,
    _quoted,
    _split_fields,
    _text_column,
)

__all__ = ["read_points_csv", "write_points_csv", "COLUMNS", "DEFAULT_RATE"]

COLUMNS = ("frame", "marker", "x", "y", "z", "residual", "cameras")
DEFAULT_RATE = 100.0


def read_points_csv(path, *, rate: float | None = None) -> Take:
    """Read a points CSV (see the module docstring) into a :class:`~core.take.Take`.

    Parameters
    ----------
    path : str or os.PathLike
    rate : float, optional
        Frame rate in Hz. The CSV has no rate of its own: default from a ``time`` column if
        there is one, else :data:`DEFAULT_RATE` (100 Hz) with ``metadata["rate_assumed"] =
        True``.

    Returns
    -------
    Take
        Markers in order of first appearance; frames ``min(frame) .. max(frame)``, gaps NaN.
        Rows with an empty marker go to ``metadata["unlabelled"]``: a dict of ``frame (N,)``,
        ``xyz (N, 3)``, ``residual (N,)``, ``cameras (N,)``.

    Raises
    ------
    InputError
        The file does not exist, cannot be read or is not UTF-8 text (see
        :mod:`core.formats.files`); the message names it.
    FileFormatError
        Missing columns, a wrong field count, a non-integer frame, a non-numeric value, the
        same marker twice in one frame; with the file and the line number.
    """
    path = Path(path)
    where = str(path)
    text = read_text(path, "points CSV file", encoding="utf-8-sig")
    head, _, body = text.partition("\n")
    header = [h.strip() for h in head.split(",")]
    missing = [c for c in COLUMNS[:5] if c not in header]
    if missing or len(set(header)) != len(header):
        raise FileFormatError(
            f"{where}, line 1: the header must name the columns {','.join(COLUMNS)} once each "
            f"(residual and cameras optional); got {head[:200]!r}"
            + (f", which lacks {', '.join(missing)}" if missing else "")
        )
    columns, lines = _split_fields(body, len(header), where)
    col = dict(zip(header, columns, strict=True))
    n = len(lines)
    if n == 0:
        raise FileFormatError(f"{where}: no data rows after the header")
    frame = _parse(col["frame"], np.int64, "frame", where, lines)
    xyz = np.column_stack([_floats(col[c], c, where, lines) for c in "xyz"])
    residual = (
        _floats(col["residual"], "residual", where, lines)
        if "residual" in col
        else np.full(n, np.nan)
    )
    cameras = (
        _parse([v.strip() or "0" for v in col["cameras"]], np.int64, "cameras", where, lines)
        if "cameras" in col
        else np.zeros(n, np.int64)
    )
    codes, names = _categories(col["marker"])
    first, last = int(frame.min()), int(frame.max())
    metadata = {"source_file": where, "source_format": "csv", "source_units": "m", "up_axis": "+Z"}
    if rate is None and "time" in col:
        time = _floats(col["time"], "time", where, lines)
        span = time[frame == last].mean() - time[frame == first].mean()
        if last > first and span > 0:
            rate = (last - first) / span
    if rate is None:
        rate = DEFAULT_RATE
        metadata["rate_assumed"] = True
    if "" in names:
        empty = codes == names.index("")
        metadata["unlabelled"] = {
            "frame": frame[empty],
            "xyz": xyz[empty],
            "residual": residual[empty],
            "cameras": cameras[empty],
        }
        keep = ~empty
        frame, xyz, residual, cameras, lines = (
            a[keep] for a in (frame, xyz, residual, cameras, lines)
        )
        index = names.index("")
        codes = codes[keep]
        codes = codes - (codes > index)
        names = names[:index] + names[index + 1 :]
    shape = (last - first + 1, len(names))
    flat = (frame - first) * len(names) + codes
    seen = np.bincount(flat, minlength=shape[0] * shape[1])
    if np.any(seen > 1):
        i = int(np.flatnonzero(seen[flat] > 1)[1])
        raise FileFormatError(
            f"{where}, line {lines[i]}: marker {names[codes[i]]!r} appears twice in frame "
            f"{frame[i]}; each marker has at most one row per frame"
        )
    out_xyz = np.full(shape + (3,), np.nan)
    out_res = np.full(shape, np.nan)
    out_cam = np.zeros(shape, np.int64)
    out_xyz.reshape(-1, 3)[flat] = xyz
    out_res.reshape(-1)[flat] = residual
    out_cam.reshape(-1)[flat] = cameras
    return Take(
        xyz=out_xyz,
        labels=names,
        rate=rate,
        first_frame=first,
        residual=out_res,
        cameras=out_cam,
        metadata=metadata,
    )


def _floats(values: list[str], name: str, where: str, lines) -> np.ndarray:
    """The column as float64; empty fields are NaN; a non-number is an error with its line."""
    try:
        return np.array(values, dtype=np.float64)  # the common case: every field a number
    except ValueError:
        filled = [v if v.strip() else "nan" for v in values]
        return _parse(filled, np.float64, name, where, lines)


def write_points_csv(path, take: Take) -> None:
    """Write ``take`` as a points CSV, atomically (rows ordered by frame, then marker).

    Coordinates and residuals use Python's shortest round-trip repr (``nan`` where
    unknown). Unlabelled points in ``take.metadata["unlabelled"]`` (as
    :func:`read_points_csv` returns them) are written with an empty marker.
    """
    if not isinstance(take, Take):
        raise InputError(f"write_points_csv needs a Take; got {type(take).__name__}")
    if not take.labels:
        raise InputError("the take has no markers; a points CSV needs at least one")
    valid = take.valid()
    if take.n_frames:
        valid[0] = True  # every marker in the first frame (nan where missing): label order
        valid[-1, 0] |= not valid[-1].any()  # and the last frame: the frame range survives
    f_idx, k_idx = np.nonzero(valid)
    frames = take.frame_numbers()[f_idx]
    labels = np.array(_text_column(take.labels), dtype=object)[k_idx]
    to_world = up_axis_rotation(take.metadata).T  # rows @ to_world: the file's axes to Z up
    xyz = take.xyz[f_idx, k_idx] @ to_world
    residual = take.residual[f_idx, k_idx]
    cameras = take.cameras[f_idx, k_idx]
    extra = take.metadata.get("unlabelled")
    if extra is not None and len(extra.get("frame", ())):
        frames = np.concatenate([frames, np.asarray(extra["frame"], np.int64)])
        labels = np.concatenate([labels, np.full(len(extra["frame"]), "", dtype=object)])
        xyz = np.concatenate([xyz, np.asarray(extra["xyz"], np.float64).reshape(-1, 3) @ to_world])
        residual = np.concatenate([residual, np.asarray(extra["residual"], np.float64)])
        cameras = np.concatenate([cameras, np.asarray(extra["cameras"], np.int64)])
        order = np.argsort(frames, kind="stable")
        frames, labels, xyz, residual, cameras = (
            a[order] for a in (frames, labels, xyz, residual, cameras)
        )
    columns = [
        list(map(str, frames.tolist())),
        labels.tolist(),
        _number_column(xyz[:, 0]),
        _number_column(xyz[:, 1]),
        _number_column(xyz[:, 2]),
        _number_column(residual),
        list(map(str, cameras.tolist())),
    ]
    with atomic_write(path, newline="") as f:
        f.write(",".join(_quoted(list(COLUMNS))) + "\n")
        if len(frames):
            f.write("\n".join(map(",".join, zip(*columns, strict=True))))
            f.write("\n")
