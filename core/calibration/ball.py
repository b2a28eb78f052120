"""Single-marker ("ball") calibration, paper section 4.2.

One marker is moved through the volume while all cameras record it; the internal
parameters are known (e.g. from a plate calibration). The external parameters of all
cameras follow from the single-marker correspondences alone. Steps of
:func:`calibrate_ball`:

1. one blob per image: static reflections (a blob at the same place in many frames, in
   company of other blobs, :func:`.stick.static_reflections`) are ignored with a warning,
   then images (camera, frame) with more than one blob (a second marker, a passing
   reflection) are dropped and counted;
2. the initial estimate: given (``initial``; cameras that no longer fit it — moved since —
   are re-estimated from the others, :func:`repose_moved_cameras`), or
   :func:`.initial.initial_extrinsics` (pairwise essential matrices chained over the camera
   graph; world = the first camera's frame, arbitrary scale);
3. a bundle adjustment of all cameras' external parameters but the first's (the gauge)
   and the marker positions (free 3-D points), the best-observed point held to fix the
   scale; outlier rejection (with a rod, which follows, on at most 1000 of the points:
   this step only prepares the pairing of the rod's ends);
4. with a rod recording (two markers at a known distance ``rod_length``): the rod's ends
   are paired across cameras (:func:`.stick.pair_rod_markers`), the world scaled so the
   triangulated rods have their length, and a joint bundle adjustment of cameras, ball
   points and rod poses (5 DoF each) makes the scale exact (no point is held any more);
   without a rod the scale stays that of the initial estimate and the report says so;
5. the quality figures (:mod:`.report`): reprojection RMS, coverage, and with a rod its
   length RMS, bias and 1 : N.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..camera.model import CameraSet
from ..errors import CalibrationError, InputError
from ..reconstruct.triangulation import triangulate
from .bundle import Bundle, BundleResult
from .initial import InitialResult, check_spread, check_views, initial_extrinsics
from .report import quality_metadata, rigid_length_errors
from .stick import (
    image_groups,
    pair_rod_markers,
    reflection_warnings,
    rejection_warnings,
    rescaled,
    rod_poses,
    static_reflections,
    world_reference,
)

__all__ = ["BallResult", "single_blob", "calibrate_ball", "repose_moved_cameras"]


@dataclass
class BallResult:
    """Details of a ball calibration besides the :class:`CameraSet`.

    Attributes
    ----------
    bundle : BundleResult
        The final adjustment (ball points first, then the rod's observations).
    initial : InitialResult or None
        None when an initial estimate was given.
    points : (P, 3) ndarray
        Adjusted marker positions, one per used frame (``frames``).
    frames : (P,) int
    n_ball : int
        Observations of the ball in ``bundle`` (the rod's follow).
    multi_blob_images : int
        Images dropped for showing more than one blob.
    """

    bundle: BundleResult
    initial: InitialResult | None
    points: np.ndarray
    frames: np.ndarray
    n_ball: int
    multi_blob_images: int = 0
    notes: list = field(default_factory=list)


def single_blob(frame, camera) -> np.ndarray:
    """Mask ``(N,)`` of observations that are the only blob of their (camera, frame) image."""
    gid, counts = image_groups(frame, camera)
    return counts[gid] == 1


def _as_arrays(frame, camera, xy, what):
    frame = np.asarray(frame, np.int64)
    camera = np.asarray(camera, np.int64)
    xy = np.asarray(xy, float)
    if xy.ndim != 2 or xy.shape[1] != 2 or not (len(frame) == len(camera) == len(xy)):
        raise InputError(f"{what}: frame {frame.shape}, camera {camera.shape} and xy "
                         f"{xy.shape} must describe the same N observations, xy (N, 2)")
    ok = np.all(np.isfinite(xy), axis=1)
    return frame[ok], camera[ok], xy[ok]


def calibrate_ball(cameras, frame, camera, xy, *, initial: bool = False, rod=None,
                   rod_length: float | None = None, loss: str = "soft_l1",
                   f_scale: float = 1.0, reject_k: float | None = 5.0,
                   min_frames: int = 30) -> tuple[CameraSet, BallResult]:
    """External parameters of all cameras from one marker waved through the volume.

    Parameters
    ----------
    cameras : sequence of Camera
        Internal parameters of each camera index (held fixed). With ``initial`` their
        ``R``, ``t`` are the initial estimate (and define world and scale).
    frame, camera : (N,) int
        Frame and camera index of each blob of the ball recording.
    xy : (N, 2)
        Raw pixel coordinates.
    rod : (frame (K,), camera (K,), xy (K, 2)), optional
        Unidentified blobs of a rod recording (two markers per frame, ``rod_length``
        metres apart) that sets the scale.
    min_frames : int
        Frames each camera must see the marker in.

    Returns
    -------
    CameraSet, BallResult
    """
    cameras = list(cameras)
    frame, camera, xy = _as_arrays(frame, camera, xy, "the ball recording")
    if rod is not None and (rod_length is None or not rod_length > 0):
        raise InputError(f"a rod recording needs the rod's length in metres (> 0); got "
                         f"{rod_length!r}")
    refl = static_reflections(frame, camera, xy)
    refl_warnings = reflection_warnings(camera, xy, refl, [c.name for c in cameras])
    frame, camera, xy = frame[~refl], camera[~refl], xy[~refl]
    one = single_blob(frame, camera)
    n_multi = len(np.unique(image_groups(frame[~one], camera[~one])[0])) if np.any(~one) else 0
    frame, camera, xy = frame[one], camera[one], xy[one]
    frames, point = np.unique(frame, return_inverse=True)
    init = None
    notes = []
    if initial:
        check_views(cameras, camera, frame, xy, min_frames=min_frames, what="the marker")
        cams, notes = repose_moved_cameras(cameras, camera, point, xy, len(frames))
    else:
        init = initial_extrinsics(cameras, camera, point, xy, frame=frame,
                                  min_frames=min_frames, what="the marker")
        cams = init.cameras
    X, n = triangulate(cams, camera, point, xy, len(frames))
    check_spread(X, what="the marker")
    seen = n[point] >= 2
    keep_pt = n >= 2
    new_pt = np.cumsum(keep_pt) - 1
    camera, point, xy, frame = camera[seen], new_pt[point[seen]], xy[seen], frame[seen]
    frames, X = frames[keep_pt], X[keep_pt]
    # with a rod this adjustment only prepares the rod's pairing: a subset of points will do
    step = int(np.ceil(len(X) / 1000)) if rod is not None else 1
    sub = point % step == 0
    held = np.zeros(len(X[::step]), bool)
    held[int(np.argmax(np.bincount(point[sub] // step, minlength=len(held))))] = True
    res = _adjust(cams, X[::step], held, camera[sub], point[sub] // step, xy[sub], frame[sub],
                  None, loss, f_scale, reject_k)
    cams = res.cameras
    err = center = None
    if rod is not None:
        rframe, rcam, rxy = _as_arrays(*rod, "the rod recording")
        rmark = pair_rod_markers(cams, rframe, rcam, rxy, gate_px=2.0)
        use = rmark >= 0
        if not np.any(use):
            raise CalibrationError("no rod image could be matched between cameras (each "
                                   "needs exactly two blobs in two or more cameras); record "
                                   "the rod again in view of several cameras")
        rframes, rpose = np.unique(rframe[use], return_inverse=True)
        pos = (0.0, float(rod_length))
        Xr, _ = triangulate(cams, rcam[use], rpose * 2 + rmark[use], rxy[use], 2 * len(rframes))
        meas = np.linalg.norm(Xr[0::2] - Xr[1::2], axis=1)
        if np.sum(np.isfinite(meas)) < 3:
            raise CalibrationError(f"the rod was triangulated in only {np.sum(np.isfinite(meas))}"
                                   " frames; record it in view of several cameras at once, in "
                                   "many positions")
        s = float(rod_length / np.nanmedian(meas))
        cams = rescaled(cams, s)
        rv, tv, ok = rod_poses(cams, rpose, rcam[use], rmark[use], rxy[use], len(rframes), pos)
        keep = ok[rpose]
        new_pose = np.cumsum(ok) - 1
        rod_obs = (tv[ok], rv[ok], rcam[use][keep], new_pose[rpose[keep]], rmark[use][keep],
                   rxy[use][keep], pos)
        X, _ = triangulate(cams, camera, point, xy, len(X))
        res = _adjust(cams, X, np.zeros(len(X), bool), camera, point, xy, frame, rod_obs, loss,
                      f_scale, reject_k)
        n_ball = len(camera)
        rod_part = _slice(res, slice(n_ball, None))
        local = np.array([[0.0, 0, 0], [rod_length, 0, 0]])
        err, _ = rigid_length_errors(res.cameras, rod_part, local,
                                     np.asarray(rod_part.frame, np.int64), int(ok.sum()))
        scale_note = f"rod of {rod_length} m ({int(ok.sum())} frames)"
    else:
        notes.append("no rod recording: the scale is that of the initial estimate "
                     + ("(the --initial calibration)" if initial else
                        "(arbitrary: the first camera pair's baseline is 1)")
                     + "; record a rod with two markers at a known distance and give it")
        scale_note = "initial estimate" if initial else "arbitrary"
    points = res.points[0]
    center = np.mean(points, axis=0)
    md = quality_metadata(res.cameras, res, method="ball", length_err_m=err, center=center)
    md["warnings"] = (notes + md["warnings"] + rejection_warnings(res, res.cameras)
                      + refl_warnings)
    if n_multi:
        md["warnings"].append(f"{n_multi} images showed more than one blob and were not used; "
                              "remove reflections and other markers from the volume")
    md.update(units="m", reference=world_reference(cams[0].name, initial), scale=scale_note,
              ball_frames=len(frames), multi_blob_images=n_multi)
    return CameraSet(tuple(res.cameras), md), BallResult(res, init, points, frames,
                                                        len(camera), n_multi, notes)


def repose_moved_cameras(cameras, camera, point, xy, n_points: int, *, max_px: float = 3.0):
    """Re-estimate cameras of an initial estimate that no longer fit (moved since).

    Repeatedly: each camera's observations are compared with the points triangulated by
    all the other cameras; the camera with the largest median reprojection error, if
    above ``max_px``, gets a new pose from those points (``cv2.solvePnPRansac``). Returns
    the cameras and a note per re-estimated camera.
    """
    import cv2

    cams = list(cameras)
    notes = []
    for _ in range(len(cams)):
        errs, points = [], []
        for ci, cam in enumerate(cams):
            other = camera != ci
            others = [c for i, c in enumerate(cams) if i != ci]
            idx = np.where(camera[other] > ci, camera[other] - 1, camera[other])
            X, n = triangulate(others, idx, point[other], xy[other], n_points)
            mine = np.flatnonzero((camera == ci) & (n[point] >= 2))
            d = np.linalg.norm(cam.project(X[point[mine]]) - xy[mine], axis=1) if len(
                mine) else np.zeros(0)
            errs.append(float(np.nanmedian(d)) if len(d) else 0.0)
            points.append((X[point[mine]], xy[mine]))
        worst = int(np.argmax(errs))
        if errs[worst] <= max_px:
            break
        X, uv = points[worst]
        cam = cams[worst]
        ok, rvec, tvec, inl = cv2.solvePnPRansac(X, uv, cam.K, cam.dist,
                                                 reprojectionError=2.0, iterationsCount=500)
        if not ok or inl is None or len(inl) < 6:
            raise CalibrationError(
                f"camera {cam.name} does not fit the initial calibration (median "
                f"{errs[worst]:.1f} px off) and could not be re-estimated; calibrate without "
                "--initial")
        cams[worst] = cam.replace(R=cv2.Rodrigues(rvec)[0], t=tvec.ravel())
        notes.append(f"camera {cam.name} was {errs[worst]:.1f} px (median) off its initial "
                     "estimate, as if moved since: its pose was re-estimated from the others")
    return cams, notes


def _slice(res: BundleResult, sl) -> BundleResult:
    return replace(res, residuals=res.residuals[sl], inlier=res.inlier[sl],
                   camera=res.camera[sl], frame=res.frame[sl], marker=res.marker[sl],
                   xy=res.xy[sl])


def _adjust(cams, X, held, camera, point, xy, frame, rod_obs, loss, f_scale, reject_k):
    b = Bundle(cams, free={c.name: (() if i == 0 else ("extrinsics",))
                           for i, c in enumerate(cams)})
    blk = b.add_points(X, fixed=held)
    b.observe_points(blk, camera, point, xy, frame=frame, marker=0)
    if rod_obs is not None:
        tv, rv, rcam, rpose, rmark, rxy, pos = rod_obs
        r = b.add_rigid([[0.0, 0, 0], [pos[1] - pos[0], 0, 0]], rv, tv)
        b.observe_rigid(r, rcam, rpose, rmark, rxy, frame=rpose, marker=rmark)
    return b.solve(loss=loss, f_scale=f_scale, reject_k=reject_k)
