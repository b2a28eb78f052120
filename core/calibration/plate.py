"""Plate calibration (SMAC, paper section 4.1): a planar marker plate in several poses.

Woltring's Simultaneous Multiframe Analytical Calibration: a plate of markers (default 48,
6 × 8, :mod:`.grid`) is recorded in at least three poses; every camera sees the whole
plate at least once. All internal and external camera parameters and all plate poses are
then adjusted together. The first pose (lowest pose number) is the reference: the world
frame is the plate frame in that pose — origin at the first marker of the first row,
X along the rows, Z out of the marker side.

Steps of :func:`calibrate_plate`:

1. identify the markers of each camera image (given, or ordered by :func:`.grid.order_grid`;
   an image that cannot be ordered is skipped and reported, never guessed);
2. initial intrinsics per camera by Zhang's method from the homographies of its full views,
   with zero skew and square pixels (``B = K⁻ᵀK⁻¹ ∝ [[w, 0, b13], [0, w, b23], [b13, b23,
   b33]]``, two equations ``h1ᵀBh2 = 0``, ``h1ᵀBh1 = h2ᵀBh2`` per view; with fewer than two
   views, or an implausible result, the principal point is put at the image centre and only
   the focal length solved) — Zhang, "A flexible new technique for camera calibration",
   PAMI 22(11), 2000;
3. the plate pose in each view (``cv2.solvePnP``, IPPE), refined with the camera's
   intrinsics and distortion in a one-camera bundle adjustment;
4. camera and plate poses chained from the reference pose over the graph of views;
5. the joint bundle adjustment (:class:`.bundle.Bundle`) of every camera's internal and
   external parameters and the plate poses (reference pose fixed), with outlier rejection;
6. the quality figures (:mod:`.report`), the known lengths being the distances between the
   plate's markers triangulated in each pose.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..camera.model import Camera, CameraSet, matrix_to_rodrigues
from ..errors import CalibrationError, InputError
from .bundle import Bundle, BundleResult, rodrigues_batch
from .grid import GridOrderError, fit_homography, order_grid
from .report import quality_metadata, rigid_length_errors

__all__ = ["DEFAULT_FREE", "PlateResult", "zhang_intrinsics", "calibrate_plate"]

DEFAULT_FREE = ("focal", "principal_point", "k1", "k2", "tangential", "extrinsics")


@dataclass
class PlateResult:
    """Details of a plate calibration besides the :class:`CameraSet`.

    Attributes
    ----------
    bundle : BundleResult
    poses : (P, 4, 4) ndarray
        Plate → world transforms of the poses (``poses[0]`` is the identity).
    pose_labels : list
        The pose numbers (``frame`` values), in order.
    skipped : list of dict
        Views (``camera``, ``pose``, ``reason``) that were not used.
    """

    bundle: BundleResult
    poses: np.ndarray
    pose_labels: list
    skipped: list = field(default_factory=list)


def zhang_intrinsics(homographies, size) -> np.ndarray:
    """Initial ``K (3, 3)`` (zero skew, square pixels) from plate → image homographies.

    Parameters
    ----------
    homographies : sequence of (3, 3)
        One per view of the plate (plate plane coordinates → raw pixels).
    size : (w, h)
        Image size; the principal point falls back to its centre.
    """
    w_img, h_img = size
    c0 = np.array([(w_img - 1) / 2, (h_img - 1) / 2])
    s = float(max(w_img, h_img))
    T = np.array([[1 / s, 0, -c0[0] / s], [0, 1 / s, -c0[1] / s], [0, 0, 1.0]])
    Hs = [T @ np.asarray(H, float) for H in homographies]

    def rows(H, cols):
        def v(i, j):
            hi, hj = H[:, i], H[:, j]
            full = [hi[0] * hj[0] + hi[1] * hj[1], hi[0] * hj[2] + hi[2] * hj[0],
                    hi[1] * hj[2] + hi[2] * hj[1], hi[2] * hj[2]]
            return np.array(full)[cols]
        return [v(0, 1), v(0, 0) - v(1, 1)]

    if len(Hs) >= 2:
        A = np.array([r / np.linalg.norm(r) for H in Hs for r in rows(H, [0, 1, 2, 3])])
        b = np.linalg.svd(A)[2][-1]
        b = b if b[0] > 0 else -b
        cx, cy = -b[1] / b[0], -b[2] / b[0]
        f2 = b[3] / b[0] - cx * cx - cy * cy
        if f2 > 0 and abs(cx) < 0.3 and abs(cy) < 0.3:
            f = np.sqrt(f2)
            return np.array([[f * s, 0, cx * s + c0[0]], [0, f * s, cy * s + c0[1]], [0, 0, 1]])
    A = np.array([r for H in Hs for r in rows(H, [0, 3])])
    b = np.linalg.svd(A)[2][-1]
    if b[0] * b[1] <= 0:
        raise CalibrationError(
            "the plate views give no focal length (seen face-on); record poses tilted by "
            "20–50° towards each camera"
        )
    f = np.sqrt(b[1] / b[0]) * s
    return np.array([[f, 0, c0[0]], [0, f, c0[1]], [0, 0, 1.0]])


def _plane_frame(local):
    c = local.mean(axis=0)
    _, sv, Vt = np.linalg.svd(local - c)
    if sv[2] > 1e-3 * sv[0]:
        raise CalibrationError(
            f"the plate's markers are not coplanar (thickness {sv[2] / sv[0]:.1e} of its "
            "extent); use `primas calibrate dlt` with a 3-D control object instead"
        )
    return (local - c) @ Vt[:2].T


def _views(names, frame, camera, xy, marker, M, grid):
    """(camera, pose) → (marker idx, xy), the skipped views, and the unordered blobs."""
    views, skipped, unordered = {}, [], {}
    order = np.lexsort((frame, camera))
    keys = np.column_stack([camera[order], frame[order]])
    starts = np.flatnonzero(np.r_[True, np.any(keys[1:] != keys[:-1], axis=1)])
    for a, b in zip(starts, np.r_[starts[1:], len(order)], strict=True):
        idx = order[a:b]
        ci, pose = int(camera[idx[0]]), _label(frame[idx[0]])
        if marker is None:
            try:
                mk = order_grid(xy[idx], grid[0], grid[1], offset=grid[2])
            except GridOrderError as exc:
                skipped.append(dict(camera=names[ci], pose=pose, reason=str(exc)))
                unordered[(ci, pose)] = xy[idx]
                continue
        else:
            mk = np.asarray(marker[idx], np.int64)
            if len(np.unique(mk)) != len(mk):
                raise InputError(f"camera {names[ci]} pose {pose}: a marker appears twice")
            if len(mk) < 6:
                skipped.append(dict(camera=names[ci], pose=pose,
                                    reason=f"only {len(mk)} markers (6 needed)"))
                continue
        views[(ci, pose)] = (mk, xy[idx])
    return views, skipped, unordered


def _label(v):
    return v.item() if hasattr(v, "item") else v


def _T(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _inv(T):
    return _T(T[:3, :3].T, -T[:3, :3].T @ T[:3, 3])


def calibrate_plate(
    names,
    frame,
    camera,
    xy,
    local,
    *,
    marker=None,
    grid=None,
    sizes=None,
    intrinsics=None,
    free=DEFAULT_FREE,
    min_poses: int = 3,
    min_views: int = 3,
    loss: str = "soft_l1",
    f_scale: float = 1.0,
    reject_k: float | None = 5.0,
) -> tuple[CameraSet, PlateResult]:
    """Calibrate all cameras from observations of a planar plate in several poses.

    Parameters
    ----------
    names : list of str
        Camera names; ``camera`` indexes it.
    frame, camera : (N,) int
        Pose number and camera index of each observation.
    xy : (N, 2) float
        Raw pixel coordinates.
    local : (M, 3) array_like
        Marker coordinates on the plate (metres); coplanar. For unidentified blobs, the
        grid of :func:`.grid.plate_coordinates`.
    marker : (N,) int, optional
        Marker index (into ``local``) of each observation; None: unidentified blobs,
        ordered with ``grid = (rows, cols, offset)``.
    sizes : list of (w, h), optional
        Image size per camera (needed unless ``intrinsics`` are given).
    intrinsics : list of Camera, optional
        Known internal parameters per camera (K, dist, size); then only the groups in
        ``free`` are adjusted (``("extrinsics",)`` for external parameters only).
    free : iterable of str
        Parameter groups adjusted in the joint bundle adjustment (:data:`.bundle.GROUPS`).
    min_views : int
        A camera that saw the plate in fewer poses keeps its principal point, ``k2``,
        ``k3`` and tangential distortion at their initial values (image centre, 0) — they
        are not determined by so few views — and the metadata warns about it.

    Returns
    -------
    CameraSet, PlateResult
    """
    frame = np.asarray(frame)
    camera = np.asarray(camera, np.int64)
    xy = np.asarray(xy, float)
    local = np.asarray(local, float)
    M = len(local)
    if marker is None and grid is None:
        raise InputError("unidentified blobs need the grid (rows, cols, offset) to order them")
    if marker is not None and (np.min(marker) < 0 or np.max(marker) >= M):
        raise InputError(f"marker indices must be in 0..{M - 1} (rows of the plate coordinates)")
    plane2d = _plane_frame(local)
    pose_labels = sorted({_label(f) for f in np.unique(frame)})
    if len(pose_labels) < min_poses:
        raise CalibrationError(
            f"the plate was recorded in {len(pose_labels)} pose(s); record at least "
            f"{min_poses} poses at clearly different angles (each camera must see the whole "
            "plate at least once)"
        )
    views, skipped, unordered = _views(names, frame, camera, xy, marker, M, grid)
    _check_views(names, pose_labels, views, skipped, M, need_full=intrinsics is None)
    pidx = {p: i for i, p in enumerate(pose_labels)}
    free = tuple(free)
    # --- initial intrinsics and plate poses per view ------------------------------------
    cams, rel = [], {}
    for ci, name in enumerate(names):
        mine = {p: v for (c, p), v in views.items() if c == ci}
        if intrinsics is not None:
            cam0 = intrinsics[ci].replace(R=np.eye(3), t=np.zeros(3))
        else:
            if sizes is None:
                raise InputError("the image sizes are needed (give --size W,H or --intrinsics)")
            full = [fit_homography(plane2d[mk], pts) for mk, pts in mine.values() if len(mk) == M]
            cam0 = Camera(name, sizes[ci], zhang_intrinsics(full, sizes[ci]))
        poses = {p: _pnp(cam0, local[mk], pts) for p, (mk, pts) in mine.items()}
        if intrinsics is None or any(g != "extrinsics" for g in free):
            cam0, poses = _refine_single(cam0, mine, poses, local, free)
        cams.append(cam0)
        rel.update({(ci, p): T for p, T in poses.items()})
    cam_T, pose_T = _chain(names, pose_labels, rel)
    cams = [c.replace(R=cam_T[i][:3, :3], t=cam_T[i][:3, 3]) for i, c in enumerate(cams)]
    # --- joint bundle adjustment --------------------------------------------------------
    P = np.array([pose_T[p] for p in pose_labels])
    free, held = _free_per_camera(names, views, free, min_views)
    res = _joint(cams, free, local, P, views, pidx, loss, f_scale, reject_k)
    recovered = _identify_by_prediction(res, local, pose_labels, unordered)
    if recovered:
        views.update(recovered)
        skipped = [s for s in skipped if (names.index(s["camera"]), s["pose"]) not in recovered]
        P = _poses_of(res)
        res = _joint(res.cameras, free, local, P, views, pidx, loss, f_scale, reject_k)
    poses = _poses_of(res)
    pose_of = np.array([pidx[_label(f)] for f in res.frame])
    err, center = rigid_length_errors(res.cameras, res, local, pose_of, len(P))
    md = quality_metadata(res.cameras, res, method="plate", length_err_m=err, center=center)
    md["warnings"] = held + md["warnings"]
    md.update(units="m", reference=f"plate pose {pose_labels[0]}", plate_poses=len(P),
              skipped_views=len(skipped), views_identified_by_prediction=len(recovered))
    return CameraSet(tuple(res.cameras), md), PlateResult(res, poses, pose_labels, skipped)


def _free_per_camera(names, views, free, min_views):
    """Per-camera free groups: too few views hold the weakly determined intrinsics."""
    out, held = {}, []
    weak = ("principal_point", "k2", "k3", "tangential", "aspect")
    for ci, name in enumerate(names):
        n = sum(1 for c, _ in views if c == ci)
        groups = tuple(free)
        if n < min_views and any(g in groups for g in weak):
            groups = tuple(g for g in groups if g not in weak)
            held.append(f"camera {name} saw the plate in only {n} pose(s): its principal point "
                        "and higher distortion terms were not adjusted; record at least "
                        f"{min_views} poses, tilted differently, in view of {name}")
        out[name] = groups
    return out, held


def _joint(cams, free, local, P, views, pidx, loss, f_scale, reject_k):
    b = Bundle(cams, free=free)
    rvecs = np.array([matrix_to_rodrigues(T[:3, :3]) for T in P])
    fixed = np.zeros(len(P), bool)
    fixed[0] = True
    blk = b.add_rigid(local, rvecs, P[:, :3, 3], fixed=fixed)
    for (ci, p), (mk, pts) in views.items():
        b.observe_rigid(blk, ci, pidx[p], mk, pts, frame=p, marker=mk)
    return b.solve(loss=loss, f_scale=f_scale, reject_k=reject_k)


def _poses_of(res):
    rv, tv = res.poses[0]
    return np.array([_T(R, t) for R, t in zip(rodrigues_batch(rv), tv, strict=True)])


def _identify_by_prediction(res, local, pose_labels, unordered, *, tol=0.25, min_markers=6):
    """Identify blobs of views that could not be ordered (partly outside the image, …)
    by projecting the plate with the calibrated camera and pose: a blob is taken when it is
    the only one within ``tol`` of the local marker spacing of a predicted marker."""
    from scipy.spatial import cKDTree

    poses = _poses_of(res)
    spacing = np.min(np.linalg.norm(local[1:] - local[0], axis=1))
    out = {}
    for (ci, p), pts in unordered.items():
        T = poses[pose_labels.index(p)]
        X = local @ T[:3, :3].T + T[:3, 3]
        cam = res.cameras[ci]
        pred = cam.project(X)
        near = cam.project(X + spacing * T[:3, 0])
        scale = np.linalg.norm(near - pred, axis=1)
        ok = np.all(np.isfinite(pred), axis=1) & cam.in_image(np.nan_to_num(pred, nan=-1e9))
        if ok.sum() < min_markers:
            continue
        idx_ok = np.flatnonzero(ok)
        d, j = cKDTree(pred[ok]).query(pts, k=2)
        good = (d[:, 0] < tol * scale[idx_ok[j[:, 0]]]) & (d[:, 1] > 2 * tol * scale[idx_ok[j[:, 0]]])
        mk = idx_ok[j[good, 0]]
        if len(mk) >= min_markers and len(np.unique(mk)) == len(mk):
            out[(ci, p)] = (mk, pts[good])
    return out


def _check_views(names, pose_labels, views, skipped, M, *, need_full):
    seen_poses = {p for _, p in views}
    for p in pose_labels:
        if p not in seen_poses:
            why = [f"{s['camera']}: {s['reason']}" for s in skipped if s["pose"] == p]
            raise CalibrationError(
                f"plate pose {p} was seen by no camera"
                + (" (" + "; ".join(why) + ")" if why else "")
                + "; record it again in full view of at least one camera, or drop it"
            )
    for ci, name in enumerate(names):
        mine = [len(mk) for (c, _), (mk, _) in views.items() if c == ci]
        why = [f"pose {s['pose']}: {s['reason']}" for s in skipped if s["camera"] == name]
        if not mine:
            raise CalibrationError(
                f"camera {name} has no usable view of the plate"
                + (" (" + "; ".join(why) + ")" if why else "")
                + f"; record poses of the whole plate in front of {name}"
            )
        if need_full and max(mine) < M:
            raise CalibrationError(
                f"camera {name} never saw the whole plate (at most {max(mine)} of {M} "
                f"markers); record one pose with the whole plate in view of {name}, or give "
                "its internal parameters with --intrinsics"
            )


def _pnp(cam, obj, pts):
    ok, rvec, tvec = cv2.solvePnP(obj.astype(np.float64), pts.astype(np.float64),
                                  cam.K, cam.dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        ok, rvec, tvec = cv2.solvePnP(obj, pts, cam.K, cam.dist)
    if not ok:
        raise CalibrationError(f"camera {cam.name}: the plate pose could not be estimated")
    return _T(cv2.Rodrigues(rvec)[0], tvec.ravel())


def _refine_single(cam, mine, poses, local, free):
    """One-camera bundle adjustment: intrinsics (as many as its views support) + plate poses."""
    labels = list(mine)
    n_full = sum(len(mk) == len(local) for mk, _ in mine.values())
    wanted = [g for g in free if g != "extrinsics"]
    groups = wanted if n_full >= 3 else [g for g in wanted if g in ("focal", "k1")]
    b = Bundle([cam], free=groups)
    P = np.array([poses[p] for p in labels])
    blk = b.add_rigid(local, [matrix_to_rodrigues(T[:3, :3]) for T in P], P[:, :3, 3])
    for k, p in enumerate(labels):
        mk, pts = mine[p]
        b.observe_rigid(blk, 0, k, mk, pts)
    res = b.solve(reject_k=None)
    rv, tv = res.poses[0]
    return res.cameras[0], {p: _T(R, t) for p, R, t in zip(labels, rodrigues_batch(rv), tv,
                                                           strict=True)}


def _chain(names, pose_labels, rel):
    """World → camera and plate → world transforms by breadth-first search from pose 0."""
    pose_T = {pose_labels[0]: np.eye(4)}
    cam_T = {}
    queue = deque([("pose", pose_labels[0])])
    while queue:
        kind, key = queue.popleft()
        for (ci, p), V in rel.items():
            if kind == "pose" and p == key and ci not in cam_T:
                cam_T[ci] = V @ _inv(pose_T[p])
                queue.append(("cam", ci))
            elif kind == "cam" and ci == key and p not in pose_T:
                pose_T[p] = _inv(cam_T[ci]) @ V
                queue.append(("pose", p))
    lost = [names[c] for c in range(len(names)) if c not in cam_T]
    if lost:
        raise CalibrationError(
            f"camera(s) {', '.join(lost)} share no plate pose with the reference pose "
            f"{pose_labels[0]} (directly or through other cameras); record a pose seen by "
            f"{lost[0]} and by a camera that is already linked"
        )
    return [cam_T[c] for c in range(len(names))], pose_T
