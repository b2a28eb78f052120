"""Linear triangulation: the least-squares point closest to a set of rays.

The one implementation of the linear forward intersection. A point ``X`` seen along unit
rays ``v_k`` from origins ``C_k`` minimises ``Σ_k |(I − v_k v_kᵀ)(X − C_k)|²``, i.e. it
solves the 3 × 3 system ``(n I − Σ_k v_k v_kᵀ) X = Σ_k (C_k − v_k (v_k · C_k))``; for two
rays it is the midpoint of their shortest common perpendicular.

- :func:`intersect_rays` solves it for many points at once on a dense ``(M, C)`` layout
  (one slot per camera, a mask of the rays used), by the adjugate, vectorised: matching
  and the per-frame reconstruction of the live host call it per frame;
- :func:`triangulate` takes sparse observations (camera, point, raw pixel) as the
  calibration methods and their quality figures have them, turns them into rays with the
  cameras' model and lays them out densely for :func:`intersect_rays` (a point observed
  more than once by one camera gets one slot per observation, each with the camera's
  centre).

Conventions: world metres, rays unit world directions from the camera centres
(:meth:`core.camera.Camera.rays`), raw pixels (OpenCV).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

__all__ = ["intersect_rays", "triangulate", "symmetric_cofactors"]


def symmetric_cofactors(a00, a01, a02, a11, a12, a22):
    """Cofactors and determinant of symmetric 3 × 3 matrices given by their six entries
    (arrays of one shape): ``(c00, c01, c02, c11, c12, c22, det)``, so that the inverse is
    ``C / det`` (``C`` symmetric). Cheaper and vectorised better than a batched solve."""
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    return c00, c01, c02, c11, c12, c22, a00 * c00 + a01 * c01 + a02 * c02


def intersect_rays(centers: np.ndarray, rays: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Points closest (least squares) to sets of rays: the linear forward intersection.

    Minimises ``Σ_c |(I − v_c v_cᵀ)(X − C_c)|²`` over the rays used, i.e. solves
    ``(n I − Σ v vᵀ) X = Σ (C − v (v · C))`` (by the adjugate, vectorised). For two rays
    this is the midpoint of their shortest common perpendicular.

    Parameters
    ----------
    centers : (C, 3)
        Ray origins (the camera centres), metres.
    rays : (M, C, 3)
        Unit directions (any value where ``mask`` is False).
    mask : (M, C) bool
        Rays used; at least two non-parallel per point.

    Returns
    -------
    (M, 3) float64
        Metres; NaN where the rays are (nearly) parallel or fewer than two:
        ``det(n I − Σ v vᵀ) <= 1e-10 n³``.
    """
    w = mask.astype(np.float64)
    one = np.ones(mask.shape[1])
    vx, vy, vz = (np.where(mask, rays[..., k], 0.0) for k in range(3))
    n = w @ one
    a00 = n - (vx * vx) @ one
    a11 = n - (vy * vy) @ one
    a22 = n - (vz * vz) @ one
    a01 = -(vx * vy) @ one
    a02 = -(vx * vz) @ one
    a12 = -(vy * vz) @ one
    cx, cy, cz = centers[:, 0], centers[:, 1], centers[:, 2]
    vc = vx * cx + vy * cy + vz * cz
    r0 = w @ cx - (vc * vx) @ one
    r1 = w @ cy - (vc * vy) @ one
    r2 = w @ cz - (vc * vz) @ one
    c00, c01, c02, c11, c12, c22, det = symmetric_cofactors(a00, a01, a02, a11, a12, a22)
    ok = det > 1e-10 * np.maximum(n, 1.0) ** 3
    X = np.column_stack([c00 * r0 + c01 * r1 + c02 * r2, c01 * r0 + c11 * r1 + c12 * r2,
                         c02 * r0 + c12 * r1 + c22 * r2]) / np.where(ok, det, np.nan)[:, None]
    return X


def triangulate(cameras, camera, point, xy, n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares intersection of the observation rays of sparse observations.

    Each observation's ray (:meth:`core.camera.Camera.rays` of its raw pixel) is put in a
    dense ``(points, slots)`` layout — slot ``camera + C k`` for the ``k``-th observation
    of a point by that camera, with that camera's centre — and intersected by
    :func:`intersect_rays`.

    Parameters
    ----------
    cameras : sequence of Camera
    camera, point : (N,) int
        Camera index (into ``cameras``) and point index (``0 <= point < n_points``) of
        each observation; a point may be observed more than once by one camera.
    xy : (N, 2)
        Raw pixel coordinates.
    n_points : int

    Returns
    -------
    X : (n_points, 3)
        ``argmin Σ ‖(I − v vᵀ)(X − C)‖²`` over the rays (v unit, C the camera centre),
        metres; NaN for points with fewer than two usable rays or (nearly) parallel ones
        (see :func:`intersect_rays`).
    n_rays : (n_points,) int
        Usable rays of each point (pixels that can be undistorted).
    """
    cams = list(cameras)
    camera = np.asarray(camera, np.int64).reshape(-1)
    point = np.asarray(point, np.int64).reshape(-1)
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    if not len(camera) == len(point) == len(xy):
        raise InputError(f"camera ({len(camera)}), point ({len(point)}) and xy ({len(xy)}) "
                         "must have one entry per observation")
    if len(camera) and (camera.min() < 0 or camera.max() >= len(cams)):
        raise InputError(f"camera indices must be in 0..{len(cams) - 1} (one per camera "
                         f"given); got {camera.min()}..{camera.max()}")
    if len(point) and (point.min() < 0 or point.max() >= n_points):
        raise InputError(f"point indices must be in 0..{n_points - 1} (n_points = {n_points}); "
                         f"got {point.min()}..{point.max()}")
    v = np.empty((len(camera), 3))
    for ci, cam in enumerate(cams):
        m = camera == ci
        if np.any(m):
            v[m] = cam.rays(xy[m])
    ok = np.all(np.isfinite(v), axis=1)
    n_rays = np.bincount(point[ok], minlength=n_points)
    X = np.full((n_points, 3), np.nan)
    used = n_rays >= 2
    ok &= used[point]
    if not np.any(ok):
        return X, n_rays
    camera, point, v = camera[ok], point[ok], v[ok]
    row = np.cumsum(used)[point] - 1  # the point's row among the used ones
    C = len(cams)
    key = row * C + camera
    order = np.argsort(key, kind="stable")
    first = np.ones(len(key), bool)
    first[1:] = key[order][1:] != key[order][:-1]
    start = np.flatnonzero(first)
    rank = np.empty(len(key), np.int64)
    rank[order] = np.arange(len(key)) - np.repeat(start, np.diff(np.append(start, len(key))))
    slot = rank * C + camera
    S = C * (int(rank.max()) + 1)
    rays = np.zeros((int(used.sum()), S, 3))
    mask = np.zeros(rays.shape[:2], bool)
    rays[row, slot] = v
    mask[row, slot] = True
    centers = np.tile(np.array([c.center for c in cams]), (S // C, 1))
    X[used] = intersect_rays(centers, rays, mask)
    return X, n_rays
