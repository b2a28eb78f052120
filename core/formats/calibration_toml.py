"""Calibration files: the anipose TOML layout, in metres, readable by aniposelib and Pose2Sim.

Layout written by :func:`save_calibration`::

    [cam_0]                       # one table per camera, in CameraSet order
    name = "left"
    size = [1280, 1024]           # [width, height] px
    matrix = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]
    distortions = [k1, k2, p1, p2, k3]
    rotation = [rx, ry, rz]       # Rodrigues vector of R (world -> camera)
    translation = [tx, ty, tz]    # t in metres: X_c = R X + t
    fisheye = false
    ...
    [metadata]
    units = "m"
    method = "plate"
    created = "2026-12-12T12:00:00+00:00"
    reprojection_rms_px = ...     # and every other entry of CameraSet.metadata

Table names are ``cam_0 … cam_{N-1}``, zero-padded to equal width when there are more than
ten cameras (``cam_00 … cam_11``), so that aniposelib's loader, which sorts the table names,
reads the cameras in the same order as this module does.

Reading (:func:`load_calibration`) also accepts

* Pose2Sim's variant: tables named after the cameras (``[cam_01]``, ``[front]``), four
  distortion terms (k1, k2, p1, p2), ``fisheye = false``; tables called ``metadata``,
  ``capture_volume``, ``charuco`` and ``checkerboard`` are not cameras (Pose2Sim's rule);
* aniposelib's own files, whose translations are in the unit of the calibration board
  (often millimetres) and which carry no ``units``: pass ``units="mm"``.

A missing ``name`` falls back to the table name. Fisheye cameras are not supported.
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

import numpy as np

from ..camera.model import Camera, CameraSet, matrix_to_rodrigues, rodrigues_to_matrix
from ..errors import FileFormatError, InputError
from .files import atomic_write, read_toml

__all__ = [
    "UNITS",
    "load_calibration",
    "save_calibration",
    "calibration_to_dict",
    "calibration_from_dict",
]

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
"""Length units accepted for translations, with their size in metres."""

_NOT_CAMERAS = ("metadata", "capture_volume", "charuco", "checkerboard")
_ORDERS = ("file", "sorted")


# --- writing ----------------------------------------------------------------------------------


def _toml_value(value, where: str):
    """``value`` as TOML-native Python types (numpy → lists/floats); None → dropped."""
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    if isinstance(value, (str, _dt.datetime, _dt.date)):
        return value
    if isinstance(value, np.ndarray):
        return _toml_value(value.tolist(), where)
    if isinstance(value, (list, tuple)):
        items = [_toml_value(v, f"{where}[{i}]") for i, v in enumerate(value)]
        if any(v is None for v in items):
            raise InputError(
                f"metadata entry {where} holds None inside a list, which TOML cannot store; "
                "use NaN for a missing number"
            )
        return items
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise InputError(
                    f"metadata entry {where} has a key {k!r} of type {type(k).__name__}; "
                    "TOML table keys must be strings"
                )
            converted = _toml_value(v, f"{where}.{k}")
            if converted is not None:
                out[k] = converted
        return out
    raise InputError(
        f"metadata entry {where} is a {type(value).__name__}, which TOML cannot store; "
        "convert it to numbers, strings, lists or dicts before saving"
    )


def calibration_to_dict(camera_set: CameraSet) -> dict:
    """The TOML document of ``camera_set`` as a dict (see the module docstring).

    Metadata entries that are None are left out; ``units`` is always ``"m"``; ``method``
    defaults to ``"unknown"`` and ``created`` to the current UTC time (ISO 8601).
    Raises :class:`InputError` naming any metadata entry TOML cannot represent.
    """
    n = len(camera_set)
    width = len(str(n - 1)) if n > 10 else 1
    doc: dict = {}
    for i, cam in enumerate(camera_set):
        doc[f"cam_{i:0{width}d}"] = {
            "name": cam.name,
            "size": [int(cam.size[0]), int(cam.size[1])],
            "matrix": cam.K.tolist(),
            "distortions": cam.dist.tolist(),
            "rotation": matrix_to_rodrigues(cam.R).tolist(),
            "translation": cam.t.tolist(),
            "fisheye": False,
        }
    meta = {
        "units": "m",
        "method": "unknown",
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
    meta.update(_toml_value(dict(camera_set.metadata), "metadata"))
    meta["units"] = "m"
    doc["metadata"] = meta
    return doc


def save_calibration(path, camera_set: CameraSet) -> None:
    """Write ``camera_set`` to ``path`` as anipose-style TOML, atomically.

    Parameters
    ----------
    path : str or os.PathLike
    camera_set : CameraSet
        Cameras in metres; all TOML-representable ``metadata`` entries are written (numpy
        arrays as lists, None entries omitted).

    Notes
    -----
    The document is serialised completely before the file is touched and then written to a
    temporary file that replaces ``path`` (``os.replace``): a failure never leaves a
    truncated or modified file behind.
    """
    if not isinstance(camera_set, CameraSet):
        raise InputError(f"save_calibration needs a CameraSet; got {type(camera_set).__name__}")
    import tomli_w  # only writing needs it (reading uses the standard library's tomllib)

    try:
        text = tomli_w.dumps(calibration_to_dict(camera_set))
    except (TypeError, ValueError) as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"calibration metadata cannot be written as TOML: {exc}") from exc
    with atomic_write(path) as f:
        f.write(text)


# --- reading ----------------------------------------------------------------------------------


def _array(table: dict, key: str, name: str, where: str, shapes: tuple) -> np.ndarray:
    if key not in table:
        raise FileFormatError(
            f"{where}: camera table [{name}] has no {key!r}; every camera needs "
            "name, size, matrix, distortions, rotation and translation"
        )
    try:
        if not _all_numbers(table[key]):
            raise TypeError
        a = np.array(table[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise FileFormatError(
            f"{where}: [{name}] {key} must be numbers; got {table[key]!r}"
        ) from None
    if a.shape not in shapes:
        want = " or ".join(str(s) for s in shapes)
        raise FileFormatError(
            f"{where}: [{name}] {key} must have shape {want}; got shape {a.shape}"
        )
    if not np.all(np.isfinite(a)):
        raise FileFormatError(f"{where}: [{name}] {key} must be finite; got {table[key]!r}")
    return a


def _all_numbers(value) -> bool:
    if isinstance(value, list):
        return all(_all_numbers(v) for v in value)
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _camera(name: str, table: dict, scale: float, where: str) -> Camera:
    if table.get("fisheye", False):
        raise FileFormatError(
            f"{where}: [{name}] is a fisheye camera; only the pinhole model with "
            "k1, k2, p1, p2, k3 distortion is supported: recalibrate it without fisheye"
        )
    size = _array(table, "size", name, where, ((2,),))
    if np.any(size != np.round(size)) or np.any(size <= 0):
        raise FileFormatError(
            f"{where}: [{name}] size must be two positive integers [width, height]; "
            f"got {table['size']!r}"
        )
    K = _array(table, "matrix", name, where, ((3, 3),))
    dist = _array(table, "distortions", name, where, ((4,), (5,)))
    rotation = _array(table, "rotation", name, where, ((3,), (3, 3)))
    t = _array(table, "translation", name, where, ((3,),)) * scale
    cam_name = table.get("name", name)
    if not isinstance(cam_name, str) or not cam_name:
        raise FileFormatError(f"{where}: [{name}] name must be a non-empty string")
    R = rodrigues_to_matrix(rotation) if rotation.shape == (3,) else rotation
    try:
        return Camera(cam_name, (int(size[0]), int(size[1])), K, dist, R, t)
    except InputError as exc:
        raise FileFormatError(f"{where}: [{name}]: {exc}") from None


def calibration_from_dict(
    doc: dict, *, units: str | None = None, order: str = "file", source: str = "calibration"
) -> CameraSet:
    """:class:`CameraSet` from a parsed calibration TOML document (see :func:`load_calibration`).

    ``source`` names the document in error messages.
    """
    if order not in _ORDERS:
        raise InputError(f"order must be one of {', '.join(_ORDERS)}; got {order!r}")
    meta = doc.get("metadata", {})
    if not isinstance(meta, dict):
        raise FileFormatError(f"{source}: 'metadata' must be a table; got {meta!r}")
    if units is not None:
        if units not in UNITS:
            raise InputError(f"units must be one of {', '.join(UNITS)}; got {units!r}")
        unit = units
    else:
        unit = meta.get("units", "m")
        if unit not in UNITS:
            raise FileFormatError(
                f"{source}: [metadata] units = {unit!r} is not one of {', '.join(UNITS)}; "
                "fix the file or pass units= to override it"
            )
    tables = [(k, v) for k, v in doc.items() if isinstance(v, dict) and k not in _NOT_CAMERAS]
    if not tables:
        raise FileFormatError(
            f"{source}: no camera tables found (expected [cam_0], [cam_1], ... with name, size, "
            "matrix, distortions, rotation, translation)"
        )
    if order == "sorted":
        tables.sort(key=lambda kv: kv[0])
    cameras = [_camera(k, v, UNITS[unit], source) for k, v in tables]
    metadata = dict(meta)
    metadata["units"] = "m"
    if unit != "m":
        metadata["source_units"] = unit
    try:
        return CameraSet(cameras, metadata)
    except InputError as exc:
        raise FileFormatError(f"{source}: {exc}") from None


def load_calibration(path, *, units: str | None = None, order: str = "file") -> CameraSet:
    """Read an anipose / aniposelib / Pose2Sim calibration TOML.

    Parameters
    ----------
    path : str or os.PathLike
    units : {'m', 'cm', 'mm'}, optional
        Unit of the file's translations. By default the file's ``[metadata] units``, or
        metres when it has none (Pose2Sim writes metres; aniposelib files are in the board's
        unit, often millimetres: pass ``units="mm"`` for those). Overrides the file.
    order : {'file', 'sorted'}
        ``'file'`` keeps the cameras in the order of their tables; ``'sorted'`` sorts the
        table names as aniposelib's ``CameraGroup.load`` does (``cam_10`` before ``cam_2``).

    Returns
    -------
    CameraSet
        Translations in metres; ``metadata`` is the file's ``[metadata]`` with
        ``units = "m"`` (and ``source_units`` when converted).

    Raises
    ------
    InputError
        The file does not exist (:class:`~core.errors.MissingFileError`), is a folder,
        cannot be read or is not UTF-8 text (:class:`~core.errors.UndecodableFileError`,
        also a FileFormatError); the message names it.
    FileFormatError
        The file is not TOML, or a table or key is missing, of the wrong shape or not finite;
        the message names the file, the table and key.
    """
    path = Path(path)
    doc = read_toml(path, "calibration file", hint="a calibration file has [cam_N] tables")
    return calibration_from_dict(doc, units=units, order=order, source=str(path))
