"""The settings of the calibration methods of :mod:`.api`, read into what the methods use.

A setting that names a file takes either the path or the loaded object (a calibration
file or its :class:`~core.camera.model.CameraSet`, a ``marker,x,y,z`` table or its
``(names, xyz)``, an observations CSV or its
:class:`~core.formats.observations_csv.Observations2D`). The settings the command line
spells as text take that text too (``"1280,1024"`` or ``(1280, 1024)``, ``"6x8"`` or
``(6, 8)``, ``"focal,k1"`` or ``("focal", "k1")``, ``"0.2,0.3"`` or ``(0.2, 0.3)``), so
that the command and the Calibration panel share one reading of them.

Messages are worded with the options of ``primas calibrate`` (``--size``), as the command
shows them; the Calibration panel adds its own names of those options.
"""

from __future__ import annotations

import os

import numpy as np

from ..camera.model import Camera, CameraSet
from ..errors import CalibrationError, InputError
from ..formats.calibration_toml import load_calibration
from ..formats.control_points import read_control_points
from ..formats.observations_csv import Observations2D, read_observations
from .stick import DEFAULT_WAND

__all__ = ["given", "observations_of", "merge_observations", "finite", "rod_recording",
           "image_size", "grid_shape", "free_groups", "wand_positions", "calibration_of",
           "calibrations_of", "point_table", "marker_indices", "object_markers", "cameras_for",
           "seeing_cameras", "with_initial", "named"]

_PATH = (str, os.PathLike)


def given(value) -> bool:
    """False for a setting left out: None, False or blank text."""
    if value is None or value is False:
        return False
    return not (isinstance(value, str) and not value.strip())


# --- observations ----------------------------------------------------------------------------


def observations_of(observations) -> Observations2D:
    """One :class:`Observations2D` from one, from a CSV path, or from a sequence of these
    (merged by camera name, :func:`merge_observations`)."""
    if isinstance(observations, Observations2D):
        return observations
    if isinstance(observations, _PATH):
        return read_observations(observations)
    try:
        parts = list(observations)
    except TypeError:
        raise InputError(f"observations must be an Observations2D, a CSV file or a list of "
                         f"them; got {type(observations).__name__}") from None
    if not parts:
        raise InputError("no observations: give the recordings (Observations2D or CSV files "
                         "frame,camera,x,y[,marker]) to calibrate from")
    return merge_observations([observations_of(p) for p in parts])


def merge_observations(parts: list[Observations2D]) -> Observations2D:
    """One :class:`Observations2D` from several files; cameras matched by name."""
    if len(parts) == 1:
        return parts[0]
    names: list[str] = []
    for p in parts:
        names += [n for n in p.camera_names if n not in names]
    parts = [p.reorder_cameras(names) for p in parts]
    with_marker = [p.marker is not None for p in parts]
    if any(with_marker) and not all(with_marker):
        raise InputError("some observation files have a marker column and some do not; "
                         "give identified and unidentified observations separately")
    return Observations2D(
        frame=np.concatenate([p.frame for p in parts]),
        camera=np.concatenate([p.camera for p in parts]),
        xy=np.vstack([p.xy for p in parts]),
        marker=np.concatenate([p.marker for p in parts]) if all(with_marker) else None,
        camera_names=names,
    )


def finite(obs: Observations2D) -> Observations2D:
    """The observations whose ``x`` and ``y`` are both finite."""
    return obs.select(np.all(np.isfinite(obs.xy), axis=1))


def rod_recording(rod, camera_names) -> tuple:
    """``(frame, camera, xy)`` of a rod recording (path or Observations2D) in the order of
    ``camera_names``."""
    r = finite(rod if isinstance(rod, Observations2D) else read_observations(rod))
    r = r.reorder_cameras(camera_names)
    return r.frame, r.camera, r.xy


# --- text settings ---------------------------------------------------------------------------


def image_size(size) -> tuple[int, int] | None:
    """``(W, H)`` pixels from ``"W,H"`` or a pair; None when not given."""
    if not given(size):
        return None
    try:
        w, h = (int(v) for v in (size.split(",") if isinstance(size, str) else size))
    except (ValueError, TypeError):
        raise InputError(f"--size must be W,H in pixels (e.g. 1280,1024); got {size!r}") from None
    if w <= 0 or h <= 0:
        raise InputError(f"--size must be positive; got {size!r}")
    return w, h


def grid_shape(grid) -> tuple[int, int]:
    """``(rows, cols)`` of the plate's grid from ``"ROWSxCOLS"`` or a pair."""
    try:
        rows, cols = (int(v) for v in (grid.lower().split("x") if isinstance(grid, str)
                                       else grid))
    except (ValueError, TypeError):
        raise InputError(f"--grid must be ROWSxCOLS (e.g. 6x8); got {grid!r}") from None
    return rows, cols


def free_groups(free) -> tuple[str, ...] | None:
    """Parameter group names from ``"g1,g2"`` or a sequence; None when not given."""
    if not given(free):
        return None
    items = free.split(",") if isinstance(free, str) else list(free)
    return tuple(str(g).strip() for g in items) or None


def wand_positions(distances) -> np.ndarray:
    """Marker positions ``(M,)`` along the wand (metres, from 0) from the distances between
    consecutive markers (``"0.2,0.3"`` or a sequence); the 0.2, 0.3 m wand when not given."""
    if not given(distances):
        return np.array(DEFAULT_WAND, float)
    try:
        gaps = [float(v) for v in (distances.split(",") if isinstance(distances, str)
                                   else distances)]
    except (ValueError, TypeError):
        raise InputError(f"--distances must be metres separated by commas (e.g. 0.2,0.3); "
                         f"got {distances!r}") from None
    if not gaps or min(gaps) <= 0:
        raise InputError(f"--distances must be positive (metres); got {distances!r}")
    return np.concatenate([[0.0], np.cumsum(gaps)])


# --- files or their objects ------------------------------------------------------------------


def calibration_of(value, what: str) -> tuple[CameraSet, str]:
    """The calibration a setting names (a TOML path or a CameraSet) and how messages name
    it: the path, or "the ``what`` calibration" for an object."""
    if isinstance(value, CameraSet):
        return value, f"the {what} calibration"
    if isinstance(value, _PATH):
        return load_calibration(value), str(value)
    raise InputError(f"the {what} calibration must be a calibration file (.toml) or a "
                     f"CameraSet; got {type(value).__name__}")


def calibrations_of(parts, what: str) -> list[CameraSet]:
    """Calibrations from ``"A.toml,B.toml"`` or a sequence of paths and CameraSets."""
    items = [p.strip() for p in parts.split(",")] if isinstance(parts, str) else list(parts)
    return [calibration_of(p, what)[0] for p in items]


def point_table(value, what: str) -> tuple[list[str], np.ndarray]:
    """Names and coordinates ``(M, 3)`` (metres) of a ``marker,x,y,z`` file or of a
    ``(names, xyz)`` pair; ``what`` names the table in messages ("control")."""
    if isinstance(value, _PATH):
        return read_control_points(value)
    try:
        names, xyz = value
        names = [str(n) for n in names]
        xyz = np.array(xyz, float)
    except (TypeError, ValueError):
        raise InputError(f"the {what} points must be a marker,x,y,z file or a pair (names, "
                         f"xyz (M, 3) metres); got {type(value).__name__}") from None
    if xyz.ndim != 2 or xyz.shape[1] != 3 or len(xyz) != len(names) or not len(names):
        raise InputError(f"the {what} points need one name per row of xyz (M, 3), M >= 1; "
                         f"got {len(names)} name(s) and xyz of shape {xyz.shape}")
    if not np.all(np.isfinite(xyz)) or "" in names or len(set(names)) != len(names):
        raise InputError(f"the {what} points need unique non-empty names and finite "
                         "coordinates; fix the table")
    return names, xyz


def marker_indices(obs: Observations2D, names: list[str], what: str) -> np.ndarray:
    """Index into ``names`` of every observation's marker; errors name the unknown ones."""
    if obs.marker is None or np.any(obs.marker == ""):
        raise InputError(f"{what} needs identified observations: give a marker column "
                         "naming the point of every row")
    lookup = {n: i for i, n in enumerate(names)}
    unknown = sorted({m for m in obs.marker if m not in lookup})
    if unknown:
        raise InputError(f"the observations name markers that are not in the {what} file: "
                         f"{', '.join(unknown[:10])}; make the names match")
    return np.array([lookup[m] for m in obs.marker], np.int64)


def object_markers(obs: Observations2D, names: list[str], what: str) -> np.ndarray | None:
    """:func:`marker_indices` for identified observations, None for unidentified ones."""
    identified = obs.marker is not None and not np.any(obs.marker == "")
    return marker_indices(obs, names, what) if identified else None


# --- cameras ---------------------------------------------------------------------------------


def cameras_for(obs: Observations2D, intrinsics) -> tuple[Observations2D, list[Camera]]:
    """(observations in the calibration's camera order, the calibration's cameras they name)
    from the ``--intrinsics`` calibration (path or CameraSet)."""
    return _cameras_in(obs, *calibration_of(intrinsics, "intrinsics"))


def _cameras_in(obs: Observations2D, cal: CameraSet, label: str):
    known = [n for n in cal.names if n in obs.camera_names]
    missing = [n for n in obs.camera_names if n not in cal.names]
    if missing:
        raise InputError(f"camera(s) {', '.join(missing)} of the observations are not in "
                         f"{label} (its cameras: {', '.join(cal.names)}); rename them "
                         "so the names match")
    return obs.reorder_cameras(known), [cal[n] for n in known]


def seeing_cameras(obs: Observations2D, intrinsics, what: str):
    """:func:`cameras_for`, refusing a camera of the calibration that saw nothing."""
    cal, label = calibration_of(intrinsics, "intrinsics")
    obs2, cams = _cameras_in(obs, cal, label)  # names of the observations must be known
    have = [c.name for c in cams]
    silent = [c.name for c in cal if c.name not in have]
    if silent:
        raise CalibrationError(
            f"camera {silent[0]} never saw {what} (no rows in the observations)"
            + (f"; nor did {', '.join(silent[1:])}" if len(silent) > 1 else "")
            + f"; wave {what} in front of {silent[0]}, or remove it from {label}")
    return obs2, cams


def with_initial(cams: list[Camera], initial) -> tuple[list[Camera], bool]:
    """The cameras with the external parameters of the ``--initial`` calibration (path or
    CameraSet), and whether one was given."""
    if not given(initial):
        return cams, False
    init, label = calibration_of(initial, "initial")
    missing = [c.name for c in cams if c.name not in init.names]
    if missing:
        raise InputError(f"camera(s) {', '.join(missing)} are not in {label} (its "
                         f"cameras: {', '.join(init.names)}); make the names match")
    return [c.replace(R=init[c.name].R, t=init[c.name].t) for c in cams], True


def named(cs: CameraSet, rejected: list, names) -> tuple[CameraSet, list]:
    """The calibration and its rejected observations with marker names instead of indices."""
    if names is None:
        return cs, list(rejected)
    rejected = [dict(r, marker=names[r["marker"]]) for r in rejected]
    listed = [dict(r, marker=names[r["marker"]]) for r in cs.metadata["rejected_observations"]]
    return cs.replace(rejected_observations=listed), rejected
