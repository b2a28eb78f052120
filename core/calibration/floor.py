"""World axes and origin from an L-frame recorded after calibration (the ``floor`` step).

An L-frame with 3–4 markers at known positions (default :data:`DEFAULT_LFRAME`: arms of
0.4 m along X and 0.3 m along Y, a third marker at 0.15 m on the X arm) lies on the floor.
Its markers are located in the calibration's world (:func:`locate_object`), the similarity
``X = s R x + t`` from its local coordinates ``x`` fitted (:func:`similarity`, Umeyama),
and the cameras re-expressed in the L-frame's frame by the rotation and translation
(:func:`transform_cameras`): origin at the corner marker, X along the long arm, Y along the
short one, Z = X × Y up. The scale ``s`` is not applied but reported as a check of the
calibration's scale (a warning when it is off by more than ``max_scale_error``).

Marker identity: identified observations (a marker index per observation) are triangulated
directly; unidentified blobs are matched and intersected per frame with
:func:`core.reconstruct.reconstruct_frame` and the markers told apart by their distances
(the permutation whose pairwise distances fit the known ones best).

References
----------
Umeyama, "Least-squares estimation of transformation parameters between two point
patterns", PAMI 13(4), 1991.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import permutations

import numpy as np

from ..camera.model import CameraSet
from ..errors import CalibrationError, InputError
from ..reconstruct.triangulation import triangulate

__all__ = ["DEFAULT_LFRAME", "FloorResult", "similarity", "transform_cameras",
           "identify_by_distances", "locate_object", "calibrate_floor"]

DEFAULT_LFRAME = {"origin": (0.0, 0.0, 0.0), "x_mid": (0.15, 0.0, 0.0),
                  "x_end": (0.4, 0.0, 0.0), "y_end": (0.0, 0.3, 0.0)}
"""The default L-frame: arms of 0.4 m (X) and 0.3 m (Y), a third marker at 0.15 m on X."""


@dataclass
class FloorResult:
    """Details of :func:`calibrate_floor`.

    Attributes
    ----------
    points : (M, 3) ndarray
        The L-frame's markers in the old world (mean over frames).
    spread_mm : (M,) ndarray
        RMS scatter of each marker's position over the frames (mm).
    frames : int
        Frames in which the L-frame was found.
    scale : float
        ``s`` of the fit (measured / nominal size).
    fit_rms_mm : float
        RMS distance of the markers from the fitted similarity (mm).
    transform : (4, 4) ndarray
        The new world's pose in the old world (``X_old = T[:3, :3] X_new + T[:3, 3]``).
    """

    points: np.ndarray
    spread_mm: np.ndarray
    frames: int
    scale: float
    fit_rms_mm: float
    transform: np.ndarray


def similarity(A, B) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares ``s, R, t`` with ``B ≈ s R A + t`` for points ``(M, 3)`` (Umeyama).

    ``R`` is a proper rotation (``det R = +1``); at least three non-collinear points.
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    if A.shape != B.shape or A.ndim != 2 or A.shape[1] != 3 or len(A) < 3:
        raise InputError(f"similarity needs two (M, 3) point sets with M >= 3; got shapes "
                         f"{A.shape} and {B.shape}")
    ma, mb = A.mean(axis=0), B.mean(axis=0)
    a, b = A - ma, B - mb
    U, S, Vt = np.linalg.svd(b.T @ a / len(A))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    R = U @ D @ Vt
    var = np.mean(np.sum(a * a, axis=1))
    s = float(np.trace(np.diag(S) @ D) / var)
    return s, R, mb - s * R @ ma


def transform_cameras(camera_set: CameraSet, R, t, *, scale: float = 1.0) -> CameraSet:
    """The cameras in a new world frame whose points are ``X_old = scale R X_new + t``.

    ``R_c' = R_c R``, ``t_c' = (R_c t + t_c) / scale`` (projections are unchanged).
    """
    R = np.asarray(R, float)
    t = np.asarray(t, float)
    cams = [c.replace(R=c.R @ R, t=(c.R @ t + c.t) / scale) for c in camera_set]
    return camera_set.replace(cameras=cams)


def identify_by_distances(X, local, *, tol: float) -> tuple[np.ndarray, float] | None:
    """Which of the points ``X (K, 3)`` is which marker of ``local (M, 3)``, ``K ≥ M``.

    Returns the row of ``X`` for each marker ``(M,)`` and the RMS distance misfit (m) of
    the best assignment, or None when no assignment fits within ``tol`` or the best is not
    unique (the second best within ``tol`` as well, e.g. a symmetric object).
    """
    M, K = len(local), len(X)
    if K < M or K > 9:
        return None
    i, j = np.triu_indices(M, 1)
    D = np.linalg.norm(local[i] - local[j], axis=1)
    perms = np.array(list(permutations(range(K), M)))
    Xp = X[perms]  # (P, M, 3)
    d = np.linalg.norm(Xp[:, i] - Xp[:, j], axis=2)
    cost = np.sqrt(np.mean((d - D) ** 2, axis=1))
    order = np.argsort(cost)
    if cost[order[0]] > tol or (len(order) > 1 and cost[order[1]] < tol):
        return None
    return perms[order[0]], float(cost[order[0]])


def locate_object(cameras, frame, camera, xy, local, *, marker=None, gate_px: float = 1.0,
                  tol: float | None = None, what: str = "the L-frame"):
    """Positions ``(M, 3)`` of an object's markers in the cameras' world, averaged over frames.

    Parameters
    ----------
    cameras : CameraSet or list of Camera
    frame, camera : (N,) int
    xy : (N, 2)
        Raw pixels.
    local : (M, 3)
        The object's marker coordinates (metres).
    marker : (N,) int, optional
        Identified markers (index into ``local``); otherwise blobs are matched per frame
        (:func:`core.reconstruct.reconstruct_frame`) and told apart by their distances.
    tol : float
        Distance misfit allowed for an identification (m); default 2 % of the object's size.

    Returns
    -------
    X : (M, 3), spread_mm : (M,), n_frames : int
    """
    from ..reconstruct.frame import reconstruct_frame

    local = np.asarray(local, float)
    M = len(local)
    frame = np.asarray(frame, np.int64)
    camera = np.asarray(camera, np.int64)
    xy = np.asarray(xy, float)
    size = np.max(np.linalg.norm(local - local.mean(axis=0), axis=1))
    tol = 0.02 * size if tol is None else tol
    frames = np.unique(frame)
    found = []
    if marker is not None:
        marker = np.asarray(marker, np.int64)
        fi = np.searchsorted(frames, frame)
        X, n = triangulate(list(cameras), camera, fi * M + marker, xy, len(frames) * M)
        X = X.reshape(len(frames), M, 3)
        found = [x for x in X if np.all(np.isfinite(x))]
    else:
        cams = list(cameras)
        for f in frames:
            m = frame == f
            pts = [xy[m & (camera == ci)] for ci in range(len(cams))]
            p3 = reconstruct_frame(cams, pts, gate_px=gate_px)
            got = identify_by_distances(p3.xyz, local, tol=tol) if len(p3) else None
            if got is not None:
                found.append(p3.xyz[got[0]])
    if not found:
        raise CalibrationError(
            f"{what} ({M} markers) was not found in any of the {len(frames)} frames: no "
            "frame showed its markers in two or more cameras at the known distances; check "
            f"the marker positions given for {what}, that the calibration belongs to these "
            f"cameras, and record {what} again in view of several cameras")
    P = np.array(found)
    X = P.mean(axis=0)
    spread = np.sqrt(np.mean(np.sum((P - X) ** 2, axis=2), axis=0)) * 1e3
    return X, spread, len(P)


def calibrate_floor(camera_set: CameraSet, frame, camera, xy, *, local=None, marker=None,
                    names=None, max_scale_error: float = 1e-3,
                    gate_px: float = 1.0) -> tuple[CameraSet, FloorResult]:
    """Re-express a calibration in the frame of an L-frame recorded on the floor.

    Parameters
    ----------
    camera_set : CameraSet
        The calibration (any world frame); camera indices of the observations refer to it.
    frame, camera, xy :
        The L-frame recording (raw pixels), unidentified unless ``marker`` is given.
    local : (M, 3), optional
        The L-frame's marker coordinates (default :data:`DEFAULT_LFRAME`); 3 or 4 markers
        not on one line, the first at the origin.
    names : list of str, optional
        Marker names (for the metadata); default those of :data:`DEFAULT_LFRAME`.

    Returns
    -------
    CameraSet, FloorResult
        The cameras in the L-frame's frame; metadata of the calibration plus a ``floor``
        entry (scale, fit, frames) and ``reference``.
    """
    if local is None:
        names = list(DEFAULT_LFRAME)
        local = np.array(list(DEFAULT_LFRAME.values()), float)
    local = np.asarray(local, float)
    if local.ndim != 2 or local.shape[1] != 3 or not 3 <= len(local) <= 6:
        raise InputError(f"the L-frame needs 3 to 6 markers with (x, y, z) coordinates; got "
                         f"shape {local.shape}")
    s = np.linalg.svd(local - local.mean(axis=0), compute_uv=False)
    if s[1] < 1e-3 * s[0]:
        raise InputError("the L-frame's markers lie on one line; they define no axes — give "
                         "markers on both arms")
    X, spread, n = locate_object(camera_set, frame, camera, xy, local, marker=marker,
                                 gate_px=gate_px)
    scale, R, t = similarity(local, X)
    fit = X - (scale * local @ R.T + t)
    fit_rms = float(np.sqrt(np.mean(np.sum(fit * fit, axis=1)))) * 1e3
    origin = t  # the image of the local origin (0, 0, 0)
    out = transform_cameras(camera_set, R, origin)
    md = dict(camera_set.metadata)
    warnings = list(md.get("warnings", []))
    if abs(scale - 1) > max_scale_error:
        warnings.append(f"the L-frame measures {100 * (scale - 1):+.3f} % against its nominal "
                        "size: check the calibration's scale (rod or wand length) and the "
                        "L-frame's dimensions")
    if fit_rms > 2.0:
        warnings.append(f"the L-frame's markers fit its nominal shape only to {fit_rms:.2f} mm "
                        "RMS; check its marker positions")
    md.update(reference="L-frame (origin at its corner marker, X along its long arm, Z up)",
              warnings=warnings,
              floor={"frames": n, "scale": scale, "fit_rms_mm": fit_rms,
                     "markers": list(names) if names is not None else len(local)})
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, origin
    return out.replace(**md), FloorResult(X, spread, n, scale, fit_rms, T)
