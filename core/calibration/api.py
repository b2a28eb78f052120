"""One keyword-only function per calibration method, as ``primas calibrate`` and the
Calibration panel run them.

- :func:`dlt` — identified observations of a 3-D control object (``control``);
- :func:`plate` — a planar plate in ≥ 3 poses: unidentified blobs of a ``grid`` with
  ``spacing``, or identified points with ``object_points``; ``size`` or ``intrinsics``;
- :func:`ball` — one marker waved through the volume (``intrinsics``; a ``rod`` of
  ``rod_length`` sets the scale);
- :func:`stick` — a wand with markers ``distances`` apart (``intrinsics``, or ``focal``
  and ``size`` to adjust the internal parameters from);
- :func:`link` — calibrations of camera subsets (``parts``) joined through known markers
  (``object_points``) all cameras saw;
- :func:`floor` — a ``calibration`` re-expressed in the axes of an L-frame (``lframe``).

Each takes the observations (an :class:`~core.formats.observations_csv.Observations2D`,
an observations CSV, or a list of these merged by camera name) and keyword-only settings
with the meanings of the command's options (:mod:`.settings` reads them: a setting naming
a file also takes the loaded object), and returns a :class:`CalibrationResult`; nothing is
printed. :func:`calibrate` runs a method by name (:data:`METHODS`), :func:`calibrate_files`
reads the observation files, calibrates and writes the calibration file.

Messages are worded with the command's option names (``dlt needs --control CTRL.csv``);
the Calibration panel adds its own names for them.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..camera.model import Camera, CameraSet
from ..errors import InputError
from ..formats.calibration_toml import load_calibration, save_calibration
from .ball import calibrate_ball
from .dlt import DEFAULT_REFINE, calibrate_dlt
from .floor import DEFAULT_LFRAME, calibrate_floor
from .grid import plate_coordinates
from .linking import link_calibrations
from .plate import DEFAULT_FREE, calibrate_plate
from .report import summary
from .settings import (
    calibration_of,
    calibrations_of,
    cameras_for,
    finite,
    free_groups,
    given,
    grid_shape,
    image_size,
    marker_indices,
    named,
    object_markers,
    observations_of,
    point_table,
    rod_recording,
    seeing_cameras,
    wand_positions,
    with_initial,
)
from .stick import INTRINSIC_FREE, calibrate_stick

__all__ = ["CalibrationResult", "METHODS", "METHOD_NAMES", "STAGES", "dlt", "plate", "ball",
           "stick", "link", "floor", "calibrate", "calibrate_files", "settings_of"]

STAGES = ("reading observations", "calibrating", "writing the calibration file")
"""The stages of :func:`calibrate_files`, as its ``stage`` callback counts them."""


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """What a calibration method gives back.

    Attributes
    ----------
    method : str
        The method's name (a key of :data:`METHODS`).
    camera_set : CameraSet
        The calibrated cameras (metres); quality figures in its ``metadata``.
    rejected : list of dict
        The rejected observations (``camera``, ``frame``, ``marker`` — the marker's name
        where the points are named —, ``residual_px``).
    notes : list of str
        What the method says besides the quality figures, one line each, as the command
        prints them (skipped plate poses, the world and scale, linking and L-frame figures).
    details : object
        The method's own result (:class:`~core.calibration.plate.PlateResult`, ...).
    path : str or None
        The calibration file :func:`calibrate_files` wrote (``camera_set`` as stored).
    seconds : float
        How long the method (or :func:`calibrate_files`, reading and writing too) took.
    """

    method: str
    camera_set: CameraSet
    rejected: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    details: object = None
    path: str | None = None
    seconds: float = 0.0

    @property
    def summary(self) -> str:
        """The printable table of the quality figures (:func:`.report.summary`)."""
        return summary(self.camera_set, self.rejected)


def _timed(method):
    """The method, with the time it took in its result's ``seconds``."""

    @functools.wraps(method)
    def timed(observations, **settings) -> CalibrationResult:
        start = time.perf_counter()
        result = method(observations, **settings)
        return dataclasses.replace(result, seconds=time.perf_counter() - start)

    return timed


@_timed
def dlt(observations, *, control=None, size=None, classical: bool = False, free=None,
        loss: str = "soft_l1", f_scale: float = 1.0,
        reject_k: float | None = 5.0) -> CalibrationResult:
    """Calibrate from identified observations of a 3-D control object (DLT).

    Parameters
    ----------
    observations : Observations2D, path or list of them
        Identified image points (the ``marker`` column names the control point), raw px.
    control : path or (names, xyz)
        The control points, ``marker,x,y,z`` (metres); required.
    size : "W,H" or (W, H), optional
        Image size in pixels of every camera (default: from the observations' extent).
    classical : bool
        The 11-parameter DLT instead of Hatze's modified DLT.
    free : "g1,g2" or sequence of str, optional
        Parameter groups to adjust (default
        :data:`~core.calibration.dlt.DEFAULT_REFINE`).
    loss, f_scale, reject_k
        Robust loss, its scale (px) and the rejection threshold (× robust sigma; 0 or
        None: no rejection).
    """
    if not given(control):
        raise InputError("dlt needs --control CTRL.csv (marker,x,y,z of the control points)")
    obs = finite(observations_of(observations))
    names, ctrl = point_table(control, "control")
    marker = marker_indices(obs, names, "control")
    cs, res = calibrate_dlt(obs.camera_names, (obs.camera, marker, obs.xy), ctrl,
                            size=image_size(size), modified=not classical,
                            refine=free_groups(free) or DEFAULT_REFINE, loss=loss,
                            f_scale=f_scale, reject_k=reject_k or None)
    cs, rejected = named(cs, res.rejected, names)
    return CalibrationResult("dlt", cs, rejected, [], res)


@_timed
def plate(observations, *, size=None, intrinsics=None, fix_intrinsics: bool = False,
          grid=None, spacing: float | None = None, offset: float = 0.3, object_points=None,
          free=None, loss: str = "soft_l1", f_scale: float = 1.0,
          reject_k: float | None = 5.0) -> CalibrationResult:
    """Calibrate from a planar plate recorded in several poses (SMAC).

    Parameters
    ----------
    observations : Observations2D, path or list of them
        ``frame`` is the pose; unidentified blobs (with ``grid``) or identified points
        (with ``object_points``), raw px.
    size : "W,H" or (W, H), optional
        Image size in pixels (all cameras); needed unless ``intrinsics`` is given.
    intrinsics : path or CameraSet, optional
        Internal parameters (matrix, distortion, size) of the cameras.
    fix_intrinsics : bool
        Keep the ``intrinsics`` fixed (external parameters only).
    grid : "ROWSxCOLS" or (rows, cols), optional
        Grid of unidentified blobs, with ``spacing`` (metres) and ``offset`` (of the
        orientation marker, the last of the first row, along its row, in spacings).
    object_points : path or (names, xyz), optional
        Plate coordinates ``marker,x,y,z`` (metres) of identified points.
    free, loss, f_scale, reject_k
        As for :func:`dlt` (default groups :data:`~core.calibration.plate.DEFAULT_FREE`).
    """
    obs = finite(observations_of(observations))
    intr, sizes = None, None
    if given(intrinsics):
        obs, intr = cameras_for(obs, intrinsics)
        sizes = [c.size for c in intr]
    elif given(size):
        sizes = [image_size(size)] * len(obs.camera_names)
    else:
        raise InputError("plate needs the image size: give --size W,H or --intrinsics CAL.toml")
    fixed = intr is not None and fix_intrinsics
    free = free_groups(free) or (("extrinsics",) if fixed else DEFAULT_FREE)
    names = None
    if given(object_points):
        names, local = point_table(object_points, "object")
        marker, layout = marker_indices(obs, names, "object"), None
    elif given(grid):
        rows, cols = grid_shape(grid)
        if spacing is None:
            raise InputError("--grid needs --spacing S (distance between markers, metres)")
        local = plate_coordinates(rows, cols, spacing, offset=offset)
        marker, layout = None, (rows, cols, offset)
    else:
        raise InputError("plate needs --grid ROWSxCOLS --spacing S (unidentified blobs) or "
                         "--object OBJ.csv (identified points)")
    cs, pr = calibrate_plate(obs.camera_names, obs.frame, obs.camera, obs.xy, local,
                             marker=marker, grid=layout, sizes=sizes, intrinsics=intr,
                             free=free, loss=loss, f_scale=f_scale, reject_k=reject_k or None)
    notes = [f"skipped: camera {s['camera']} pose {s['pose']}: {s['reason']}"
             for s in pr.skipped]
    cs, rejected = named(cs, pr.bundle.rejected, names)
    return CalibrationResult("plate", cs, rejected, notes, pr)


@_timed
def ball(observations, *, intrinsics=None, initial=None, rod=None,
         rod_length: float | None = None, min_frames: int = 30, loss: str = "soft_l1",
         f_scale: float = 1.0, reject_k: float | None = 5.0) -> CalibrationResult:
    """External parameters of all cameras from one marker waved through the volume.

    Parameters
    ----------
    observations : Observations2D, path or list of them
        Unidentified blobs of the marker, raw px.
    intrinsics : path or CameraSet
        Internal parameters of every camera (held); required. Each must see the marker.
    initial : path or CameraSet, optional
        Initial external parameters (world and scale are then theirs).
    rod : path or Observations2D, optional
        Recording of a rod with two markers ``rod_length`` metres apart (the scale); give
        both or neither.
    min_frames : int
        Frames every camera must see the marker in.
    loss, f_scale, reject_k
        As for :func:`dlt`.
    """
    if not given(intrinsics):
        raise InputError("ball needs --intrinsics CAL.toml: the internal parameters of every "
                         "camera (e.g. from `primas calibrate plate`)")
    if given(rod) != (rod_length is not None):
        raise InputError("give the rod recording and its length together: --rod ROD.csv "
                         "--rod-length L (metres)")
    obs, cams = seeing_cameras(finite(observations_of(observations)), intrinsics, "the marker")
    cams, initial = with_initial(cams, initial)
    rod = rod_recording(rod, obs.camera_names) if given(rod) else None
    cs, res = calibrate_ball(cams, obs.frame, obs.camera, obs.xy, initial=initial, rod=rod,
                             rod_length=rod_length, loss=loss, f_scale=f_scale,
                             reject_k=reject_k or None, min_frames=min_frames)
    notes = [f"world: {cs.metadata['reference']}; scale: {cs.metadata['scale']}"]
    return CalibrationResult("ball", cs, list(res.bundle.rejected), notes, res)


@_timed
def stick(observations, *, distances=None, intrinsics=None, focal: float | None = None,
          size=None, initial=None, free=None, min_frames: int = 30, loss: str = "soft_l1",
          f_scale: float = 1.0, reject_k: float | None = 5.0) -> CalibrationResult:
    """Calibrate all cameras from a wand with markers at known distances.

    Parameters
    ----------
    observations : Observations2D, path or list of them
        Unidentified blobs of the wand's markers, raw px.
    distances : "d1,d2" or sequence of float, optional
        Metres between consecutive markers along the wand (default 0.2, 0.3).
    intrinsics : path or CameraSet, optional
        Internal parameters, held unless ``free`` names internal groups to adjust.
    focal : float, optional
        Without ``intrinsics``: the nominal focal length (px) to adjust the internal
        parameters from; needs ``size``.
    size : "W,H" or (W, H), optional
        Image size in pixels (with ``focal``).
    initial : path or CameraSet, optional
        Initial external parameters.
    free : "g1,g2" or sequence of str, optional
        Internal parameter groups to adjust (default
        :data:`~core.calibration.stick.INTRINSIC_FREE`; ``extrinsics`` is always free).
    min_frames, loss, f_scale, reject_k
        As for :func:`ball`.
    """
    obs = finite(observations_of(observations))
    groups = free_groups(free)
    free = tuple(g for g in groups if g not in ("", "extrinsics")) if groups else INTRINSIC_FREE
    if given(intrinsics):  # held, unless `free` names internal groups to adjust from them
        obs, cams = seeing_cameras(obs, intrinsics, "the wand")
        known = not (groups and free)
    elif focal:
        if not given(size):
            raise InputError("stick with --focal needs the image size: --size W,H")
        w, h = image_size(size)
        K = [[focal, 0.0, (w - 1) / 2], [0.0, focal, (h - 1) / 2], [0.0, 0.0, 1.0]]
        cams = [Camera(n, (w, h), K) for n in obs.camera_names]
        known = False
    else:
        raise InputError("stick needs the internal parameters (--intrinsics CAL.toml) or a "
                         "nominal focal length to adjust them from (--focal F --size W,H)")
    cams, initial = with_initial(cams, initial)
    cs, res = calibrate_stick(cams, obs.frame, obs.camera, obs.xy,
                              positions=wand_positions(distances), intrinsics=known,
                              free_intrinsics=free, initial=initial, loss=loss, f_scale=f_scale,
                              reject_k=reject_k or None, min_frames=min_frames)
    notes = [f"note: {note}" for note in res.notes] + [f"world: {cs.metadata['reference']}"]
    return CalibrationResult("stick", cs, list(res.bundle.rejected), notes, res)


@_timed
def link(observations, *, parts=None, object_points=None,
         world: str = "first") -> CalibrationResult:
    """Join calibrations of camera subsets through known markers all cameras saw.

    Parameters
    ----------
    observations : Observations2D, path or list of them
        The linking recording (identified or not), raw px.
    parts : "A.toml,B.toml" or sequence of path or CameraSet
        The calibrations to join; required.
    object_points : path or (names, xyz)
        The known markers ``marker,x,y,z`` (metres); required.
    world : {"first", "object"}
        World of the result: the first part's, or the known marker set's.
    """
    if not given(parts) or not given(object_points):
        raise InputError("link needs --parts A.toml,B.toml (the calibrations to join) and "
                         "--object OBJ.csv (marker,x,y,z of the known markers all cameras saw)")
    parts = calibrations_of(parts, "--parts")
    obs = finite(observations_of(observations))
    names, local = point_table(object_points, "--object")
    marker = object_markers(obs, names, "--object")
    cs, res = link_calibrations(parts, obs.frame, obs.camera, obs.xy, obs.camera_names, local,
                                marker=marker, world=world)
    notes = [f"part {k + 1}: known markers measured {100 * (s - 1):+.4f} % of their size, "
             f"fit {fit:.3f} mm RMS"
             for k, (s, fit) in enumerate(zip(res.scales, res.fit_rms_mm, strict=True))]
    return CalibrationResult("link", cs, [], notes, res)


@_timed
def floor(observations, *, calibration=None, lframe=None) -> CalibrationResult:
    """Re-express a calibration in the axes and origin of an L-frame on the floor.

    Parameters
    ----------
    observations : Observations2D, path or list of them
        The L-frame recording (identified or not), raw px.
    calibration : path or CameraSet
        The calibration to re-express; required.
    lframe : path or (names, xyz), optional
        The L-frame's markers ``marker,x,y,z`` (metres; default
        :data:`~core.calibration.floor.DEFAULT_LFRAME`: arms of 0.4 and 0.3 m, a third
        marker at 0.15 m).
    """
    if not given(calibration):
        raise InputError("floor needs --calibration CAL.toml: the calibration to re-express "
                         "in the L-frame's axes")
    cal, _ = calibration_of(calibration, "floor")
    obs = finite(observations_of(observations)).reorder_cameras(cal.names)
    if given(lframe):
        names, local = point_table(lframe, "--lframe")
        marker = object_markers(obs, names, "--lframe")
    else:
        names, local = list(DEFAULT_LFRAME), np.array(list(DEFAULT_LFRAME.values()))
        known = obs.marker is not None and not np.any(obs.marker == "") and set(
            obs.marker) <= set(names)
        marker = np.array([names.index(m) for m in obs.marker]) if known else None
    cs, res = calibrate_floor(cal, obs.frame, obs.camera, obs.xy, local=local, marker=marker,
                              names=names)
    notes = [f"L-frame found in {res.frames} frames; its size measures "
             f"{100 * (res.scale - 1):+.4f} % of the nominal, shape fit {res.fit_rms_mm:.3f} mm "
             "RMS"]
    return CalibrationResult("floor", cs, [], notes, res)


METHODS = {"dlt": dlt, "plate": plate, "ball": ball, "stick": stick, "link": link,
           "floor": floor}
"""Method name → ``function(observations, **settings) -> CalibrationResult``."""

METHOD_NAMES = tuple(METHODS)
"""The names of the calibration methods."""


def _method(method: str):
    if method not in METHODS:
        raise InputError(f"unknown calibration method {method!r}; use "
                         f"{', '.join(METHOD_NAMES)}")
    return METHODS[method]


def settings_of(method: str) -> tuple[str, ...]:
    """The names of the keyword-only settings ``method`` takes."""
    params = inspect.signature(_method(method)).parameters.values()
    return tuple(p.name for p in params if p.kind is p.KEYWORD_ONLY)


def calibrate(method: str, observations, **settings) -> CalibrationResult:
    """Run the calibration method named ``method`` (see :data:`METHODS`).

    Raises
    ------
    InputError
        An unknown method (the message lists the methods), or a setting the method needs.
    TypeError
        A setting the method does not take.
    """
    return _method(method)(observations, **settings)


def calibrate_files(method: str, observation_paths, out, *, stage=None,
                    make_folder: bool = False, **settings) -> CalibrationResult:
    """Read the observation files, calibrate with ``method`` and write ``out``.

    Parameters
    ----------
    method : str
        A key of :data:`METHODS`.
    observation_paths : sequence of path
        Observation CSV files (``frame,camera,x,y[,marker]``, raw pixels), merged by camera
        name.
    out : path
        Calibration TOML to write, atomically: an existing file is replaced only on success.
    stage : callable, optional
        ``stage(k)`` when stage ``k`` of :data:`STAGES` begins (from the calling thread).
    make_folder : bool
        Create the folder of ``out`` (and its parents) if it is missing, once the
        calibration succeeded.
    **settings
        The method's settings (:func:`settings_of`).

    Returns
    -------
    CalibrationResult
        With the calibration as stored in ``out`` (its ``created``), ``path`` and the
        ``seconds`` all of it took.

    Raises
    ------
    PrimasError
        Bad settings, unreadable files or a calibration that failed; nothing is written.
    """
    start = time.perf_counter()
    function = _method(method)
    inspect.signature(function).bind(None, **settings)  # a TypeError before any work
    single = isinstance(observation_paths, (str, os.PathLike))
    paths = [observation_paths] if single else list(observation_paths)
    if not paths:
        raise InputError("no observation files: add the CSV files recorded for "
                         f"{method} (frame,camera,x,y[,marker])")
    if out is None or not str(out).strip():
        raise InputError("no output file: give the calibration file to write (.toml)")
    mark = stage or (lambda k: None)
    mark(0)
    obs = observations_of(paths)
    mark(1)
    result = function(obs, **settings)
    mark(2)
    if make_folder:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
    save_calibration(out, result.camera_set)
    return dataclasses.replace(result, camera_set=load_calibration(out), path=str(out),
                               seconds=time.perf_counter() - start)
