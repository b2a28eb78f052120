"""Initial external parameters of a camera set from point correspondences alone.

Used by single-marker (``ball``) and wand (``stick``) calibration when no initial estimate
is given. Input: observations of identified 3-D points (one ball position per frame, or
identified wand markers) by cameras whose internal parameters are known (or nominal).

Steps of :func:`initial_extrinsics`:

1. undistort every observation to normalised coordinates (:meth:`Camera.normalize`);
2. check each camera saw enough frames and the trajectory is not degenerate in its image
   (all on a line); errors name the camera and say what to record;
3. the camera graph: cameras are nodes, an edge joins two cameras with at least
   ``min_shared`` common points, weighted by that count; a graph that is not connected is
   an error naming the camera groups;
4. a maximum spanning tree grown from the first camera (Prim), so each camera is reached
   through the pair with the most shared points;
5. per tree edge a check that no homography maps most of the pair's points (the points
   would lie in a plane, which leaves the essential matrix ambiguous), then the essential
   matrix (``cv2.findEssentialMat``, ``USAC_ACCURATE``: RANSAC with local optimisation on
   the inliers, on normalised coordinates, so ``K = I``) and the relative pose
   (``cv2.recoverPose``): ``X_c = R_rel X_p + s t_rel`` with ``‖t_rel‖ = 1``;
6. the relative scale ``s`` of each edge after the first (whose baseline is 1 by
   definition) from the depths, in the parent's frame, of the points shared by the pair
   and already triangulated with the cameras placed so far:
   ``s = median(z_known / z_pair)`` (``z_pair`` triangulated with the unit baseline);
7. all points triangulated with all cameras; a point cloud that is (nearly) a line or a
   plane is an error.

The world frame is the first camera's (``R = I``, ``t = 0``); the scale is arbitrary (the
first edge's baseline is 1) until the caller fixes it with a known length.

References
----------
Nistér, "An efficient solution to the five-point relative pose problem", PAMI 26(6), 2004
(``cv2.findEssentialMat``); Hartley & Zisserman, *Multiple View Geometry*, 2nd ed., §9.6.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..errors import CalibrationError, InputError
from ..reconstruct.triangulation import triangulate

__all__ = ["InitialResult", "camera_graph", "spanning_tree", "initial_extrinsics",
           "check_spread", "check_views"]


@dataclass
class InitialResult:
    """Outcome of :func:`initial_extrinsics`.

    Attributes
    ----------
    cameras : list of Camera
        The cameras with their initial ``R``, ``t`` (world = the first camera's frame).
    points : (P, 3) ndarray
        Triangulated points (NaN where seen by fewer than two cameras).
    tree : list of (parent, child, shared)
        The spanning tree's edges (camera indices) in the order they were used.
    inliers : dict
        ``(parent, child)`` → fraction of RANSAC inliers of that edge.
    """

    cameras: list
    points: np.ndarray
    tree: list
    inliers: dict = field(default_factory=dict)


def camera_graph(camera, point, n_cameras: int, n_points: int) -> np.ndarray:
    """Shared-point counts ``(C, C)`` of every camera pair (diagonal: points per camera)."""
    A = np.zeros((n_cameras, n_points), np.float64)
    A[np.asarray(camera, np.int64), np.asarray(point, np.int64)] = 1.0
    return (A @ A.T).astype(np.int64)


def spanning_tree(shared: np.ndarray, names, *, min_shared: int, root: int = 0,
                  what: str = "the marker") -> list[tuple[int, int, int]]:
    """Maximum spanning tree ``[(parent, child, weight)]`` of the graph ``shared (C, C)``.

    Edges need at least ``min_shared`` shared points. Raises :class:`CalibrationError`
    naming the groups of cameras when the graph is not connected.
    """
    C = len(shared)
    W = np.where(shared >= min_shared, shared, 0)
    np.fill_diagonal(W, 0)
    placed = {root}
    edges = []
    while len(placed) < C:
        best = None
        for p in placed:
            for c in range(C):
                if c not in placed and W[p, c] > 0 and (best is None or W[p, c] > best[2]):
                    best = (p, c, int(W[p, c]))
        if best is None:
            groups = _components(W > 0)
            text = " | ".join("{" + ", ".join(names[i] for i in g) + "}" for g in groups)
            raise CalibrationError(
                f"the cameras form {len(groups)} groups that do not see {what} together "
                f"(at least {min_shared} common frames are needed): {text}; record {what} "
                "where cameras of different groups see it at the same time")
        edges.append(best)
        placed.add(best[1])
    return edges


def _components(adj: np.ndarray) -> list[list[int]]:
    left = set(range(len(adj)))
    out = []
    while left:
        stack = [min(left)]
        comp = set(stack)
        while stack:
            i = stack.pop()
            for j in np.flatnonzero(adj[i]):
                if j not in comp:
                    comp.add(int(j))
                    stack.append(int(j))
        left -= comp
        out.append(sorted(comp))
    return out


def check_spread(points: np.ndarray, *, what: str = "the marker", min_ratio: float = 0.05):
    """Raise :class:`CalibrationError` when points ``(P, 3)`` lie (nearly) on a line or plane.

    ``min_ratio`` bounds the ratio of the smallest (second) to the largest singular value of
    the centred cloud.
    """
    X = points[np.all(np.isfinite(points), axis=1)]
    if len(X) < 4:
        raise CalibrationError(f"fewer than 4 positions of {what} could be triangulated; "
                               f"wave {what} through the volume seen by several cameras at once")
    s = np.linalg.svd(X - X.mean(axis=0), compute_uv=False)
    if s[1] < min_ratio * s[0]:
        raise CalibrationError(f"{what} moved along a straight line; wave it through the whole "
                               "volume: up and down, left and right, near and far")
    if s[2] < min_ratio * s[0]:
        raise CalibrationError(f"{what} stayed in one plane; wave it through the whole volume, "
                               "also up and down, not only at one height")


def check_views(cameras, camera, frame, xy, *, min_frames: int = 30,
                what: str = "the marker") -> None:
    """Raise :class:`CalibrationError` naming a camera that saw ``what`` in fewer than
    ``min_frames`` frames (or never), or only along one line of its image.

    ``camera``, ``frame`` ``(N,)`` and raw pixels ``xy (N, 2)`` of the observations.
    """
    camera = np.asarray(camera, np.int64)
    xy = np.asarray(xy, float)
    norm = np.full_like(xy, np.nan)
    for ci, cam in enumerate(cameras):
        m = camera == ci
        if np.any(m):
            norm[m] = cam.normalize(xy[m])
    ok = np.all(np.isfinite(norm), axis=1)
    _check_cameras(cameras, camera[ok], np.asarray(frame)[ok], norm[ok], min_frames, what)


def _check_cameras(cameras, camera, frame, norm, min_frames, what):
    for ci, cam in enumerate(cameras):
        m = camera == ci
        n = len(np.unique(frame[m]))
        if n == 0:
            raise CalibrationError(f"camera {cam.name} never saw {what}; check that it is "
                                   f"switched on and aimed into the volume, then wave {what} "
                                   f"in front of {cam.name}")
        if n < min_frames:
            raise CalibrationError(f"camera {cam.name} saw {what} in {n} frames (at least "
                                   f"{min_frames} are needed); wave it in front of {cam.name}")
        x = norm[m] - norm[m].mean(axis=0)
        s = np.linalg.svd(x, compute_uv=False)
        if len(s) < 2 or s[1] < 0.01 * s[0]:
            raise CalibrationError(
                f"camera {cam.name} saw {what} only along one line of its image; {what} moved "
                "along a straight line: wave it through the whole volume (up and down, left "
                "and right, near and far)")


def initial_extrinsics(cameras, camera, point, xy, *, frame=None, min_frames: int = 30,
                       min_shared: int = 15, ransac_px: float = 1.0,
                       what: str = "the marker") -> InitialResult:
    """Initial ``R``, ``t`` of every camera from correspondences (see the module docstring).

    Parameters
    ----------
    cameras : sequence of Camera
        Internal parameters (``K``, ``dist``, ``size``); ``R``, ``t`` are ignored.
    camera, point : (N,) int
        Camera index and point index (``0 … P−1``, e.g. the frame) of each observation.
    xy : (N, 2)
        Raw pixel coordinates.
    frame : (N,) int, optional
        Frame of each observation, for counting frames per camera (default ``point``).
    min_frames : int
        Frames each camera must see.
    min_shared : int
        Common points an edge of the camera graph needs.
    ransac_px : float
        RANSAC threshold of the essential matrices (pixels, converted with each pair's
        mean focal length).
    what : str
        The recorded object, for messages ("the marker", "the wand").

    Returns
    -------
    InitialResult
    """
    cameras = list(cameras)
    camera = np.asarray(camera, np.int64)
    point = np.asarray(point, np.int64)
    xy = np.asarray(xy, np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) != len(camera) or len(xy) != len(point):
        raise InputError(f"camera {camera.shape}, point {point.shape} and xy {xy.shape} must "
                         "describe the same N observations, xy of shape (N, 2)")
    frame = point if frame is None else np.asarray(frame, np.int64)
    norm = np.full_like(xy, np.nan)
    for ci, cam in enumerate(cameras):
        m = camera == ci
        if np.any(m):
            norm[m] = cam.normalize(xy[m])
    ok = np.all(np.isfinite(norm), axis=1)
    camera, point, xy, norm, frame = camera[ok], point[ok], xy[ok], norm[ok], frame[ok]
    C = len(cameras)
    names = [c.name for c in cameras]
    _check_cameras(cameras, camera, frame, norm, min_frames, what)
    P = int(point.max()) + 1
    # one observation per (camera, point): index table
    table = -np.ones((C, P), np.int64)
    table[camera, point] = np.arange(len(camera))
    shared = camera_graph(camera, point, C, P)
    tree = spanning_tree(shared, names, min_shared=min_shared, what=what)
    R = {0: np.eye(3)}
    t = {0: np.zeros(3)}
    inliers = {}
    placed = [cameras[0].replace(R=np.eye(3), t=np.zeros(3))]
    order = [0]
    for k, (p, c, _) in enumerate(tree):
        both = np.flatnonzero((table[p] >= 0) & (table[c] >= 0))
        a, b = norm[table[p, both]], norm[table[c, both]]
        f = 0.5 * (cameras[p].K[0, 0] + cameras[c].K[0, 0])
        _check_not_planar(a, b, ransac_px / f, what)
        E, mask = cv2.findEssentialMat(a, b, np.eye(3), method=cv2.USAC_ACCURATE, prob=0.9999,
                                       threshold=ransac_px / f)
        if E is None or E.shape != (3, 3):
            raise CalibrationError(
                f"no relative pose of cameras {names[p]} and {names[c]} fits their {len(both)} "
                f"common points; wave {what} through more of the volume both of them see")
        n_in, Rr, tr, mask2 = cv2.recoverPose(E, a, b, np.eye(3), mask=mask.copy())
        inl = mask2.ravel() > 0
        inliers[(p, c)] = float(inl.mean())
        if n_in < 8:
            raise CalibrationError(
                f"cameras {names[p]} and {names[c]}: only {n_in} of their {len(both)} common "
                f"points fit one relative pose; check that both see the same {what} (one "
                "marker per frame, no reflections) and wave it through more of the volume")
        tr = tr.ravel()
        Xp = _triangulate_pair(a[inl], b[inl], Rr, tr)
        if k == 0:
            s = 1.0
        else:
            s = _edge_scale(placed, order, camera, point, xy, both[inl], Xp, R[p], t[p],
                            P, names[p], names[c], what)
        R[c] = Rr @ R[p]
        t[c] = Rr @ t[p] + s * tr
        placed.append(cameras[c].replace(R=R[c], t=t[c]))
        order.append(c)
    out = [None] * C
    for i, cam in zip(order, placed, strict=True):
        out[i] = cam
    X, _ = triangulate(out, camera, point, xy, P)
    check_spread(X, what=what)
    return InitialResult(out, X, tree, inliers)


def _check_not_planar(a, b, threshold, what, *, max_fraction: float = 0.8):
    """Raise when one homography maps most points of a pair: the points lie in a plane.

    (Planar points do not determine the essential matrix uniquely; Hartley & Zisserman
    §11.9 on degenerate configurations.)"""
    step = max(1, len(a) // 500)
    H, mask = cv2.findHomography(a[::step], b[::step], cv2.RANSAC, 3.0 * threshold)
    if H is not None and mask is not None and mask.mean() > max_fraction:
        raise CalibrationError(f"{what} stayed in one plane; wave it through the whole volume, "
                               "also up and down, not only at one height")


def _triangulate_pair(a, b, Rr, tr):
    """Points ``(n, 3)`` in the first camera's frame from normalised coordinates."""
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.hstack([Rr, tr[:, None]])
    Xh = cv2.triangulatePoints(P1, P2, a.T.astype(np.float64), b.T.astype(np.float64))
    return (Xh[:3] / Xh[3]).T


def _edge_scale(placed, order, camera, point, xy, pts, Xp, Rp, tp, P, name_p, name_c, what):
    """Median depth ratio of already-triangulated points to the pair's unit-baseline points."""
    pos = {c: i for i, c in enumerate(order)}
    sel = np.isin(camera, order)
    cam_idx = np.array([pos[c] for c in camera[sel]], np.int64)
    X, n = triangulate(placed, cam_idx, point[sel], xy[sel], P)
    known = n[pts] >= 2
    zk = (X[pts[known]] @ Rp.T + tp)[:, 2]
    zp = Xp[known, 2]
    good = (zk > 0) & (zp > 0)
    if good.sum() < 5:
        raise CalibrationError(
            f"cameras {name_p} and {name_c} share too few frames with the cameras linked "
            f"before them to carry the scale over; wave {what} where {name_p}, {name_c} and a "
            "third camera see it together")
    return float(np.median(zk[good] / zp[good]))
