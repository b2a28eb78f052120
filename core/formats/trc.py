"""TRC marker files (OpenSim's track row column format), read and written.

Layout (tab-separated; OpenSim ``TRCFileAdapter``, Pose2Sim ``header_trc``)::

    PathFileType  4  (X/Y/Z)  walk.trc
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
    60.00  60.00  151  41  m  60.00  1  151
    Frame#  Time  R.ASIS  <tab><tab>  L.ASIS ...
    <tab><tab>  X1  Y1  Z1  X2  Y2  Z2 ...
    <blank line>
    1  0.000000  0.617  1.055  0.170 ...

Missing samples are empty fields (NaN). OpenSim models are Y-up, so files read here get
``metadata["up_axis"] = "+Y"`` (turn them to Blender's Z-up with
:func:`core.take.up_axis_rotation`), and :func:`write_trc` turns a take into Y-up by default.
Times are ``(frame - first) / DataRate``: the Time column is often rounded (OpenSim's
example ``subject01_walk1.trc``) and is not used.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import FileFormatError, InputError
from ..take import Take, unique_labels, up_axis_rotation
from .c3d import UNITS
from .files import atomic_write, read_text

__all__ = ["read_trc", "write_trc", "HEADER_KEYS"]

HEADER_KEYS = (
    "DataRate",
    "CameraRate",
    "NumFrames",
    "NumMarkers",
    "Units",
    "OrigDataRate",
    "OrigDataStartFrame",
    "OrigNumFrames",
)


def read_trc(path) -> Take:
    """Read a TRC file into a :class:`~core.take.Take` (metres, the file's axes).

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    Take
        Coordinates converted from ``Units`` (mm, cm, m, ...) to metres; ``residual`` NaN
        (TRC has none); rows placed by their ``Frame#`` (a skipped frame number is a gap);
        metadata ``source_units``, ``up_axis = "+Y"``, ``trc_header`` (the header values),
        ``original_labels``.

    Raises
    ------
    InputError
        The file does not exist or cannot be read (see :mod:`core.formats.files`); the
        message names it. (Text that is not UTF-8 is read as Latin-1.)
    FileFormatError
        Not a TRC file, a header value missing or not a number, unknown units, a row with
        more values than the markers, a value that is not a number; with the file and the
        line number.
    """
    path = Path(path)
    where = str(path)
    lines = read_text(path, "TRC file", encoding=("utf-8-sig", "latin-1")).split("\n")
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise FileFormatError(
            f"{where}, line 1: a TRC file starts with 'PathFileType'; got {lines[0][:80]!r}"
        )
    keys = lines[1].split("\t")
    values = lines[2].split("\t")
    header = {k.strip(): v.strip() for k, v in zip(keys, values, strict=False) if k.strip()}
    for key in ("DataRate", "Units"):
        if not header.get(key):
            raise FileFormatError(f"{where}, lines 2-3: the header has no {key} value")
    try:
        rate = float(header["DataRate"])
    except ValueError:
        raise FileFormatError(
            f"{where}, line 3: DataRate must be a number; got {header['DataRate']!r}"
        ) from None
    units = header["Units"].lower()
    if units not in UNITS:
        raise FileFormatError(
            f"{where}, line 3: unknown Units {header['Units']!r}; use one of {', '.join(UNITS)}"
        )
    names = lines[3].split("\t")
    if len(names) < 2 or names[0].strip() != "Frame#":
        raise FileFormatError(
            f"{where}, line 4: the column header must start with 'Frame#<tab>Time'; "
            f"got {lines[3][:80]!r}"
        )
    raw_labels = [n.strip() for n in names[2:] if n.strip()]
    n_markers = len(raw_labels)
    n_cols = 2 + 3 * n_markers
    body = [(i + 1, line) for i, line in enumerate(lines[5:], start=5) if line.strip()]
    rows = []
    for number, line in body:
        fields = line.split("\t")
        extra = fields[n_cols:]
        if any(f.strip() for f in extra):
            raise FileFormatError(
                f"{where}, line {number}: {len(fields)} values, more than Frame#, Time and "
                f"3 × {n_markers} coordinates of the markers named on line 4"
            )
        rows.append(fields[:n_cols] + [""] * (n_cols - len(fields)))
    if not rows:
        raise FileFormatError(f"{where}: the file has no data rows after the 5 header lines")
    table = np.array(rows, dtype=object)
    frames = _numbers(table[:, 0], where, body, "Frame#", integer=True)
    coords = _numbers(table[:, 2:], where, body, "coordinate")
    first = int(frames.min())
    n_frames = int(frames.max()) - first + 1
    xyz = np.full((n_frames, n_markers, 3), np.nan)
    xyz[frames - first] = coords.reshape(len(rows), n_markers, 3) * UNITS[units]
    return Take(
        xyz=xyz,
        labels=unique_labels(raw_labels),
        rate=rate,
        first_frame=first,
        residual=np.full(xyz.shape[:2], np.nan),
        metadata={
            "source_file": where,
            "source_format": "trc",
            "source_units": units,
            "up_axis": "+Y",
            "original_labels": raw_labels,
            "trc_header": header,
        },
    )


def _numbers(values: np.ndarray, where: str, body, what: str, *, integer: bool = False):
    flat = [v.strip() or "nan" for v in values.ravel().tolist()]
    try:
        out = np.array(flat, dtype=np.float64).reshape(values.shape)
    except ValueError:
        width = values.shape[1] if values.ndim == 2 else 1
        for i, v in enumerate(flat):
            try:
                float(v)
            except ValueError:
                line = body[i // width][0]
                raise FileFormatError(
                    f"{where}, line {line}: {what} must be a number; got {v!r}"
                ) from None
        raise  # pragma: no cover
    if integer:
        if not np.all(np.isfinite(out)) or np.any(out != np.round(out)):
            bad = int(np.flatnonzero(~np.isfinite(out) | (out != np.round(out)))[0])
            raise FileFormatError(
                f"{where}, line {body[bad][0]}: {what} must be an integer frame number; "
                f"got {values.ravel()[bad]!r}"
            )
        return out.astype(np.int64)
    return out


def write_trc(path, take: Take, *, units: str = "m", up_axis: str | None = "+Y") -> None:
    """Write ``take`` as an OpenSim TRC file, atomically.

    Parameters
    ----------
    path : str or os.PathLike
    take : Take
    units : str
        ``"m"`` (default, OpenSim's and Pose2Sim's) or ``"mm"``, ``"cm"``, ...
    up_axis : str or None
        The file's vertical: the take (whose vertical is ``take.metadata["up_axis"]``,
        default +Z) is rotated with :func:`~core.take.up_axis_rotation` so this axis is up
        (``"+Y"`` for OpenSim: ``(x, y, z) → (x, z, -y)`` from Z-up). None writes the
        coordinates unrotated.

    Notes
    -----
    Coordinates are written with Python's shortest round-trip repr (they read back bit for
    bit in metres; other units to about 1e-16 relative); missing samples as empty fields;
    the Time column is ``i / rate`` to six decimals.
    """
    if not isinstance(take, Take):
        raise InputError(f"write_trc needs a Take; got {type(take).__name__}")
    if units.lower() not in UNITS:
        raise InputError(f"units must be one of {', '.join(UNITS)}; got {units!r}")
    bad = [label for label in take.labels if any(c in label for c in "\t\r\n")]
    if bad:
        raise InputError(f"TRC labels cannot hold tabs or line breaks; got {bad}")
    xyz = take.xyz
    if up_axis is not None:
        turn = up_axis_rotation(up_axis).T @ up_axis_rotation(take.metadata)
        xyz = xyz @ turn.T
    xyz = xyz / UNITS[units.lower()]
    n_frames, n_markers = xyz.shape[:2]
    rate = f"{take.rate:.2f}" if round(take.rate, 2) == take.rate else repr(take.rate)
    head = [
        f"PathFileType\t4\t(X/Y/Z)\t{Path(path).name}",
        "\t".join(HEADER_KEYS),
        "\t".join(
            [rate, rate, str(n_frames), str(n_markers), units, rate]
            + [str(take.first_frame), str(n_frames)]
        ),
        "Frame#\tTime\t" + "".join(f"{label}\t\t\t" for label in take.labels),
        "\t\t" + "".join(f"X{i}\tY{i}\tZ{i}\t" for i in range(1, n_markers + 1)),
        "",
    ]
    numbers = np.array(list(map(repr, xyz.reshape(n_frames, -1).ravel().tolist())), dtype=object)
    numbers[np.isnan(xyz).ravel()] = ""
    numbers = numbers.reshape(n_frames, -1)
    frames = take.frame_numbers().tolist()
    times = [f"{t:.6f}" for t in take.frame_times().tolist()]
    rows = (
        "\t".join([str(f), t, *r]) for f, t, r in zip(frames, times, numbers.tolist(), strict=True)
    )
    with atomic_write(path, newline="\n") as f:
        f.write("\n".join(head) + "\n")
        f.write("\n".join(rows) + "\n")
