"""Reconstruction of a live frame guided by the tracker's predictions.

At the camera rate a marker moves little between frames, and the tracker
(:class:`core.track.tracking.Tracker`) predicts where each tracked marker will be. Projecting the
predictions into every camera and taking the nearest image point within ``search_px``
gives each tracked marker's correspondences directly — most of what the matchers and the
common stage (:func:`core.reconstruct.matching.match_frame`) would search for among all camera pairs.
:func:`guided_reconstruct` then

1. refines those rows as :func:`core.reconstruct.reconstruct_frame` does
   (:func:`core.reconstruct.frame_refiner`: forward intersection, image-space
   Gauss–Newton, rays beyond ``gate_px`` dropped), and keeps the markers left with at least
   ``min_guided`` rays (default 3: a prediction's nearest points in three or more images
   that agree to ``gate_px`` on one 3-D point are that marker, not a ghost);
2. matches the image points no kept marker uses — new markers, markers back from an
   occlusion, predictions that went wrong — with :func:`core.reconstruct.matching.match_frame`, the
   same rules as a frame without predictions.

An image point claimed by two predictions is given to neither (the matcher decides), so a
wrong prediction can cost time but not a wrong correspondence beyond what the gate allows.
With no predictions this is :func:`core.reconstruct.reconstruct_frame`. Where the
predictions are right, the markers and their coordinates are those of the unguided
reconstruction (the same rays through the same refinement), at a fraction of the cost.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..reconstruct.frame import Points3D, frame_refiner, points_from_rows
from ..reconstruct.geometry import observe_frame, points_within, prepare_cameras
from ..reconstruct.matching import MATCHERS, get_matcher, match_frame

__all__ = ["guided_rows", "guided_reconstruct"]


def guided_rows(prepared, frame, predicted: np.ndarray, search_px: float) -> np.ndarray:
    """Rows ``(T, C)`` of global point indices: in each camera the image point nearest the
    projection of each predicted position ``(T, 3)`` within ``search_px`` (``-1``: none, or
    a point two predictions claim)."""
    predicted = np.asarray(predicted, np.float64).reshape(-1, 3)
    T, C = len(predicted), len(prepared)
    if T == 0 or len(frame) == 0:
        return np.full((T, C), -1, np.int64)
    uv = prepared.project(predicted)  # (T, C, 2); NaN behind a camera: no match
    cams = np.broadcast_to(np.arange(C), (T, C)).ravel()
    rows = points_within(frame, cams, uv.reshape(-1, 2), search_px).reshape(T, C)
    used = rows[rows >= 0]
    claims = np.bincount(used, minlength=len(frame))
    return np.where((rows >= 0) & (claims[np.maximum(rows, 0)] == 1), rows, -1)


def _confirm(prepared, frame, rows, X, gate_px):
    """As the common stage confirms a hypothesis: in every camera a row lacks, the nearest
    image point no row uses within ``gate_px`` of the projection of its point ``X``.
    Returns ``(which rows, their new rows)`` or None when no row gains a camera."""
    missing = rows < 0
    if not missing.any():
        return None
    used = np.zeros(len(frame), bool)
    used[rows[~missing]] = True
    free = np.flatnonzero(~used)
    if not len(free):
        return None
    sub = frame.subset(free)
    cams = np.broadcast_to(np.arange(rows.shape[1]), rows.shape)
    found = points_within(sub, cams[missing], prepared.project(X)[missing], gate_px)
    new = rows.copy()
    new[missing] = np.where(found >= 0, free[np.maximum(found, 0)], -1)
    taken = new[missing][found >= 0]
    claims = np.bincount(taken, minlength=len(frame))
    new[missing] = np.where((new[missing] >= 0) & (claims[np.maximum(new[missing], 0)] == 1),
                            new[missing], -1)
    which = np.flatnonzero((new != rows).any(axis=1))
    return (which, new[which]) if len(which) else None


def guided_reconstruct(cameras, points_by_camera, predicted=None, *, search_px: float = 3.0,
                       min_guided: int = 3, matcher: str = "plane", min_rays: int = 2,
                       gate_px: float = 1.0, sigma_px: float | None = None,
                       iterations: int = 1, two_pass: bool = True, **options) -> Points3D:
    """:func:`core.reconstruct.reconstruct_frame` with the markers at ``predicted`` found
    by projection instead of matching (see the module docstring).

    Parameters
    ----------
    cameras : PreparedCameras (or CameraSet)
    points_by_camera : sequence of (N_i, 2) array_like
        Raw pixel centres per camera, calibration order.
    predicted : (T, 3) array_like, optional
        Predicted marker positions (metres, world), e.g. :meth:`core.track.tracking.Tracker.
        predict`; NaN rows are ignored.
    search_px : float
        Radius around a prediction's projection in which its image point is taken (px).
    min_guided : int
        Rays a guided marker needs after the refinement to be kept without matching.
    matcher : str
        A name of :data:`core.reconstruct.matching.MATCHERS` (used only for the points the predictions
        leave).
    min_rays, gate_px, sigma_px, iterations, two_pass, **options
        As :func:`core.reconstruct.reconstruct_frame`.

    Returns
    -------
    Points3D
        Guided markers first, then the matched ones.
    """
    if not (np.isfinite(search_px) and search_px > 0):
        raise InputError(f"search_px must be a positive number of pixels; got {search_px!r}")
    if int(min_guided) != min_guided or min_guided < 2:
        raise InputError(f"min_guided must be an integer >= 2; got {min_guided!r}")
    if int(min_rays) != min_rays or min_rays < 2:
        raise InputError(f"min_rays must be an integer >= 2 (two rays meet in a point); "
                         f"got {min_rays!r}")
    if not np.isfinite(gate_px) or gate_px <= 0:
        raise InputError(f"gate_px must be a positive number of pixels; got {gate_px!r}")
    if not (isinstance(matcher, str) and matcher in MATCHERS):
        get_matcher(matcher)  # an unknown name fails before any work
    prepared = prepare_cameras(cameras)
    C = len(prepared)
    frame = observe_frame(prepared, points_by_camera)
    counts = frame.counts()
    if np.count_nonzero(counts) < max(2, min_rays):
        # nothing to reconstruct: the unguided function gives the right notes
        from ..reconstruct.frame import reconstruct_frame

        return reconstruct_frame(prepared, points_by_camera, matcher=matcher,
                                 min_rays=min_rays, gate_px=gate_px, sigma_px=sigma_px,
                                 iterations=iterations, two_pass=two_pass, **options)
    refine = frame_refiner(prepared, iterations=iterations, gate_px=gate_px, sigma_px=sigma_px)
    predicted = np.zeros((0, 3)) if predicted is None else \
        np.asarray(predicted, np.float64).reshape(-1, 3)
    predicted = predicted[np.isfinite(predicted).all(axis=1)]
    rows = guided_rows(prepared, frame, predicted, search_px)
    need = max(int(min_guided), int(min_rays))
    rows = rows[(rows >= 0).sum(axis=1) >= need]
    parts = []
    if len(rows):
        rows, X, residual, cov = refine(frame, rows)
        ok = ((rows >= 0).sum(axis=1) >= need) & np.isfinite(X @ np.ones(3))
        rows, X, residual, cov = rows[ok], X[ok], residual[ok], cov[ok]
        gained = _confirm(prepared, frame, rows, X, gate_px)
        if gained is not None:
            rows[gained[0]] = gained[1]
            again = refine(frame, gained[1])
            rows[gained[0]] = again[0]
            X[gained[0]], residual[gained[0]], cov[gained[0]] = again[1:]
            ok = ((rows >= 0).sum(axis=1) >= need) & np.isfinite(X @ np.ones(3))
            rows, X, residual, cov = rows[ok], X[ok], residual[ok], cov[ok]
        parts.append((rows, X, residual, cov))
    used = np.zeros(len(frame), bool)
    for part in parts:
        used[part[0][part[0] >= 0]] = True
    rest = np.flatnonzero(~used)
    if np.count_nonzero(np.bincount(frame.camera[rest], minlength=C)) >= max(2, min_rays):
        r2, X2, res2, cov2 = match_frame(prepared, frame.subset(rest), matcher,
                                         gate_px=gate_px, min_rays=min_rays,
                                         two_pass=two_pass, refine=refine, **options)
        parts.append((np.where(r2 >= 0, rest[np.maximum(r2, 0)], -1), X2, res2, cov2))
    parts = [p for p in parts if len(p[0])]
    if not parts:
        return points_from_rows(frame, np.zeros((0, C), np.int64), None, None, None)
    if len(parts) == 1:
        rows, X, residual, cov = parts[0]
    else:
        rows, X, residual, cov = (np.concatenate([p[k] for p in parts]) for k in range(4))
    return points_from_rows(frame, rows.reshape(-1, C), X.reshape(-1, 3), residual,
                            cov.reshape(-1, 3, 3), min_rays=min_rays)
