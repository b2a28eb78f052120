"""Point tables: named 3-D points as CSV, ``marker,x,y,z`` in metres.

The control points of a DLT object, the points of an identified calibration plate, the
known markers that link calibrations and the markers of an L-frame are all given this way::

    marker,x,y,z
    c0,0.0,0.0,0.0
    c1,0.4,0.0,0.0

Columns are found by name (their order is free, further columns are ignored); blank lines
are skipped. Line numbers in error messages count the header as line 1.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from ..errors import FileFormatError
from .files import read_text

__all__ = ["COLUMNS", "read_control_points"]

COLUMNS = ("marker", "x", "y", "z")


def read_control_points(path) -> tuple[list[str], np.ndarray]:
    """Marker names and coordinates of a ``marker,x,y,z`` CSV file (metres).

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    names : list of str
        ``M`` unique marker names, in file order.
    xyz : (M, 3) float64
        Their coordinates (metres).

    Raises
    ------
    InputError
        The file does not exist or cannot be read (the message names it).
    FileFormatError
        The file is not UTF-8 text, is empty, lacks a column, has a row that is not a
        marker name and three finite numbers, names a marker twice or lists no points
        (the message names the file and, where there is one, the line).
    """
    path = Path(path)
    text = read_text(path, "point file", encoding="utf-8-sig",
                     hint="give a CSV file with the header marker,x,y,z (metres)")
    rows = list(csv.reader(io.StringIO(text, newline="")))
    if not rows:
        raise FileFormatError(f"{path} is empty; expected a header marker,x,y,z")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise FileFormatError(f"{path} line 1: missing column(s) {', '.join(missing)}; expected "
                              f"marker,x,y,z; got {','.join(header)}")
    col = {c: header.index(c) for c in COLUMNS}
    names, xyz, lines = [], [], []
    for line, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        try:
            name = row[col["marker"]].strip()
            point = [float(row[col[c]]) for c in "xyz"]
        except (ValueError, IndexError):
            point = None
        if point is None or not all(math.isfinite(v) for v in point):
            raise FileFormatError(f"{path} line {line}: expected a marker name and three "
                                  f"numbers; got {','.join(row)}")
        if not name:
            raise FileFormatError(f"{path} line {line}: empty marker name; name every point")
        names.append(name)
        xyz.append(point)
        lines.append(line)
    seen, repeats = set(), []
    for name, line in zip(names, lines, strict=True):
        if name in seen:
            repeats.append((line, name))
        seen.add(name)
    if repeats:
        dupes = sorted({name for _, name in repeats})
        raise FileFormatError(f"{path} line {repeats[0][0]}: marker(s) {', '.join(dupes)} "
                              "listed more than once")
    if not names:
        raise FileFormatError(f"{path} lists no points")
    return names, np.array(xyz, float)
