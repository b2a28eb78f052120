"""Stereometric matching of marker images (paper section 5).

The marker images of one frame set are unidentified: which image in camera *i* belongs to
which image in camera *j*? Four matchers of the paper propose candidate correspondences,
chosen by name from :data:`MATCHERS`:

- ``rays`` — inverse ray tracing: two observation rays whose shortest common
  perpendicular is shorter than a tolerance (mm) meet at a candidate marker (5.1, fig. 5);
- ``epipolar`` — a band of ``gate_px`` around the epipolar line in the other image, and a
  third camera's epipolar lines intersecting there (5.2, fig. 6);
- ``slope`` — classification by epipolar line slopes about the virtual image
  ``x_j in i`` of the other camera's projection centre, the slope conversion between the
  two pencils precomputed from the calibration (5.3, fig. 7);
- ``plane`` (default) — classification by epipolar plane angle (5.4).

Each matcher is ``f(prepared, frame, *, gate_px, **options) -> (K, C) int``: rows of
global point indices (``-1`` where a camera has no point in the hypothesis), at least two
per row. The **common stage** :func:`resolve` is the same for all:

1. every hypothesis is intersected (least squares on its rays) and projected into every
   other camera, where the nearest point within ``gate_px`` confirms it;
2. a camera whose ray disagrees (reprojection beyond ``gate_px``) is dropped;
3. hypotheses are ranked by quality — more rays, then lower RMS reprojection residual —
   and assigned greedily so that each 2-D point is used at most once (ghosts lose to real
   markers, which are confirmed by more cameras);
4. what is left with only two rays is accepted only where unambiguous: neither 2-D point
   has another candidate partner among the unused points.

Conventions: raw pixels in, OpenCV convention; rays are unit world directions from the
camera centres (:meth:`core.camera.Camera.rays`); world units metres.

Adding a matcher is one function in a module of this package and one line in
:data:`MATCHERS`.
"""

from __future__ import annotations

import heapq
import importlib
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..camera import Camera, CameraSet, distort_normalized
from ..errors import InputError

__all__ = [
    "MATCHERS",
    "PreparedCameras",
    "FrameObservations",
    "prepare_cameras",
    "observe_frame",
    "matcher_names",
    "get_matcher",
    "intersect_rays",
    "points_within",
    "candidates_in_window",
    "resolve",
    "match_frame",
]

#: name → "module:function" of every matcher (resolved on first use).
MATCHERS = {
    "rays": "rays:match_rays",
    "epipolar": "epipolar:match_epipolar",
    "slope": "slope:match_slope",
    "plane": "plane:match_plane",
}

#: Iterations of :func:`cv2.undistortPointsIter` (converges to ~1e-13 px for real lenses).
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-15)
#: Offset between cameras in the stacked 2-D search tree (px); far beyond any image.
_CAMERA_SPACING = 1.0e7


def matcher_names() -> list[str]:
    """Names accepted by ``reconstruct_frame(matcher=...)``."""
    return list(MATCHERS)


def get_matcher(name: str):
    """The matcher function called ``name`` (see :data:`MATCHERS`)."""
    try:
        target = MATCHERS[name]
    except (KeyError, TypeError):
        raise InputError(
            f"unknown matcher {name!r}; choose one of: {', '.join(MATCHERS)}"
        ) from None
    module_name, func_name = target.split(":")
    module = importlib.import_module(f"{__name__}.{module_name}")
    return getattr(module, func_name)


@dataclass(eq=False)
class PreparedCameras:
    """Camera parameters stacked for vectorised use, plus per-pair geometry.

    Build with :func:`prepare_cameras` once per calibration and reuse it for every frame
    (the live host does); matchers keep their own precomputations in :attr:`cache`.

    Attributes
    ----------
    cameras : CameraSet
    K : (C, 3, 3)
    dist : (C, 5)
    R : (C, 3, 3)
    t : (C, 3)
    centers : (C, 3)
        Projection centres in world coordinates.
    size : (C, 2)
        Image ``(width, height)``.
    focal : (C,)
        Mean focal length ``(fx + fy) / 2`` in px (converts pixel gates to angles).
    pairs : (P, 2) int
        Every camera pair ``(i, j)`` with ``i < j``, ``P = C (C - 1) / 2``.
    baseline : (P, 3)
        ``b = (C_j − C_i) / |C_j − C_i|``.
    e1, e2 : (P, 3)
        Orthonormal pair perpendicular to ``b`` (``e1 × e2 = b``); ``e1`` is the normal of
        the epipolar plane containing the mean viewing direction of the two cameras.
    primary : (Q,) int
        Disjoint camera pairs (indices into :attr:`pairs`) with well-crossing optical axes,
        covering every camera: the first matching pass uses only these (see
        :func:`match_frame`).
    cache : dict
        Per-matcher precomputations (filled on first use).
    """

    cameras: CameraSet
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    centers: np.ndarray
    size: np.ndarray
    focal: np.ndarray
    pairs: np.ndarray
    baseline: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    primary: np.ndarray
    cache: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.K)

    def project(self, X: np.ndarray) -> np.ndarray:
        """Raw pixels of world points in every camera, as :meth:`Camera.project`.

        Parameters
        ----------
        X : (M, 3) float64

        Returns
        -------
        (M, C, 2) float64
            NaN where a point is at or behind a camera.
        """
        C = len(self.R)
        Xc = (X @ self.R.reshape(3 * C, 3).T).reshape(-1, C, 3) + self.t
        z = Xc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = Xc[..., :2] / z[..., None]
        xy[z <= 0] = np.nan
        M = len(z)
        dist = np.broadcast_to(self.dist.T[:, None, :], (5, M, C)).reshape(5, M * C)
        xyd = distort_normalized(xy.reshape(M * C, 2), dist).reshape(M, C, 2)
        K = self.K
        u = K[:, 0, 0] * xyd[..., 0] + K[:, 0, 1] * xyd[..., 1] + K[:, 0, 2]
        v = K[:, 1, 1] * xyd[..., 1] + K[:, 1, 2]
        return np.stack([u, v], axis=-1)


def prepare_cameras(cameras) -> PreparedCameras:
    """Stack a calibration for matching and reconstruction (cheap; reuse it per frame).

    Parameters
    ----------
    cameras : CameraSet, sequence of Camera, or PreparedCameras
        A :class:`PreparedCameras` is returned unchanged.
    """
    if isinstance(cameras, PreparedCameras):
        return cameras
    if isinstance(cameras, Camera):
        cameras = [cameras]
    if not isinstance(cameras, CameraSet):
        cams = tuple(cameras)
        if not all(isinstance(c, Camera) for c in cams):
            raise InputError(
                "cameras must be a CameraSet (from core.load_calibration) or a list of Camera; "
                f"got {type(cameras).__name__}"
            )
        cameras = CameraSet(cams)
    K = np.array([c.K for c in cameras])
    R = np.array([c.R for c in cameras])
    centers = np.array([c.center for c in cameras])
    C = len(cameras)
    pairs = np.array([(i, j) for i in range(C) for j in range(i + 1, C)], dtype=np.int64)
    pairs = pairs.reshape(-1, 2)
    b = centers[pairs[:, 1]] - centers[pairs[:, 0]]
    length = np.linalg.norm(b, axis=1)
    if np.any(length < 1e-9):
        bad = pairs[np.argmin(length)]
        raise InputError(
            f"cameras {cameras.names[bad[0]]} and {cameras.names[bad[1]]} have the same "
            "projection centre; matching needs a baseline between every pair of cameras"
        )
    b = b / length[:, None]
    view = R[pairs[:, 0], 2] + R[pairs[:, 1], 2]  # sum of the optical axes (world)
    e1 = np.cross(b, view)
    weak = np.linalg.norm(e1, axis=1) < 1e-6  # looking along the baseline: any normal will do
    if np.any(weak):
        helper = np.where(np.abs(b[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
        e1[weak] = np.cross(b[weak], helper[weak])
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(b, e1)
    # pairs whose optical axes cross at a good angle (sin of it), disjoint, greedily
    sin_axes = np.linalg.norm(np.cross(R[pairs[:, 0], 2], R[pairs[:, 1], 2]), axis=1)
    covered, primary = set(), []
    for p in np.argsort(-sin_axes, kind="stable"):
        i, j = pairs[p]
        if i not in covered and j not in covered:
            covered |= {int(i), int(j)}
            primary.append(p)
    for c in sorted(set(range(C)) - covered) if C > 1 else ():  # the odd one out: best partner
        mine = np.flatnonzero((pairs == c).any(axis=1))
        primary.append(mine[np.argmax(sin_axes[mine])])
    return PreparedCameras(
        cameras=cameras,
        K=K,
        dist=np.array([c.dist for c in cameras]),
        R=R,
        t=np.array([c.t for c in cameras]),
        centers=centers,
        size=np.array([c.size for c in cameras], dtype=np.float64),
        focal=0.5 * (K[:, 0, 0] + K[:, 1, 1]),
        pairs=pairs,
        baseline=b,
        e1=e1,
        e2=e2,
        primary=np.array(sorted(primary), dtype=np.int64),
    )


@dataclass(eq=False)
class FrameObservations:
    """The usable 2-D points of one frame set, stacked over cameras (sorted by camera).

    Attributes
    ----------
    uv : (N, 2) float64
        Raw pixels.
    camera : (N,) int64
        Camera index of each point.
    local : (N,) int64
        Row of each point in its camera's input array.
    xy : (N, 2) float64
        Undistorted normalised coordinates.
    rays : (N, 3) float64
        Unit world directions from the camera centres.
    offsets : (C + 1,) int64
        Points of camera ``c`` are rows ``offsets[c]:offsets[c + 1]``.
    notes : list of str
        What was dropped and why.
    """

    uv: np.ndarray
    camera: np.ndarray
    local: np.ndarray
    xy: np.ndarray
    rays: np.ndarray
    offsets: np.ndarray
    notes: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.uv)

    def counts(self) -> np.ndarray:
        """Points per camera ``(C,)``."""
        return np.diff(self.offsets)

    def subset(self, index: np.ndarray) -> FrameObservations:
        """The points ``index`` (sorted global indices) as a frame of their own."""
        counts = np.bincount(self.camera[index], minlength=len(self.offsets) - 1)
        return FrameObservations(
            uv=self.uv[index], camera=self.camera[index], local=self.local[index],
            xy=self.xy[index], rays=self.rays[index],
            offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
            notes=self.notes)

    def undistorted_pixels(self, prepared: PreparedCameras) -> np.ndarray:
        """Ideal pinhole pixels ``(N, 2)`` (``K (x, y, 1)`` of :attr:`xy`)."""
        K = prepared.K[self.camera]
        return np.column_stack([
            K[:, 0, 0] * self.xy[:, 0] + K[:, 0, 1] * self.xy[:, 1] + K[:, 0, 2],
            K[:, 1, 1] * self.xy[:, 1] + K[:, 1, 2],
        ])


def observe_frame(prepared: PreparedCameras, points_by_camera) -> FrameObservations:
    """Validate, undistort and stack one frame set of raw pixel coordinates.

    Parameters
    ----------
    prepared : PreparedCameras
    points_by_camera : sequence of (N_i, 2) array_like
        One array per camera in calibration order (``None`` or empty: no points). Rows with
        NaN/inf or outside the image are dropped with a note, never an error.

    Returns
    -------
    FrameObservations
    """
    C = len(prepared)
    if isinstance(points_by_camera, np.ndarray) and points_by_camera.ndim == 2:
        raise InputError(
            "points_by_camera must be a list with one (N_i, 2) array per camera; got a single "
            f"array of shape {points_by_camera.shape}"
        )
    points = list(points_by_camera)
    if len(points) != C:
        raise InputError(
            f"points_by_camera has {len(points)} arrays but the calibration has {C} cameras "
            f"({', '.join(prepared.cameras.names)}); pass one array per camera, empty ones "
            "for cameras without points"
        )
    names = prepared.cameras.names
    arrays = []
    for c, pts in enumerate(points):
        arr = np.zeros((0, 2)) if pts is None else np.asarray(pts, dtype=np.float64)
        if arr.size == 0:
            arr = arr.reshape(0, 2)
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise InputError(
                f"points of camera {names[c]} must have shape (N, 2); got shape {arr.shape}"
            )
        arrays.append(arr)
    n_in = np.array([len(a) for a in arrays])
    uv = np.concatenate(arrays)
    cam_in = np.repeat(np.arange(C), n_in)
    local = np.arange(len(uv)) - np.repeat(np.cumsum(n_in) - n_in, n_in)
    finite = np.isfinite(uv).all(axis=1)
    w, h = prepared.size[cam_in].T
    with np.errstate(invalid="ignore"):
        inside = finite & (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5) & (
            uv[:, 1] <= h - 0.5)
    notes = []
    if not inside.all():
        for c in np.unique(cam_in[~inside]):
            nan = np.sum(~finite[cam_in == c])
            out = np.sum(finite[cam_in == c] & ~inside[cam_in == c])
            if nan:
                notes.append(f"camera {names[c]}: dropped {nan} points with NaN/inf")
            if out:
                wc, hc = prepared.size[c]
                notes.append(f"camera {names[c]}: dropped {out} points outside the "
                             f"{int(wc)}x{int(hc)} image")
        uv, cam_in, local = uv[inside], cam_in[inside], local[inside]
    counts = np.bincount(cam_in, minlength=C)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    xy = np.empty_like(uv)
    for c in np.flatnonzero(counts):
        s_ = slice(offsets[c], offsets[c + 1])
        xy[s_] = cv2.undistortPointsIter(
            uv[s_].reshape(-1, 1, 2), prepared.K[c], prepared.dist[c], None, None,
            _UNDISTORT_CRITERIA).reshape(-1, 2)
    camera = cam_in
    d = np.column_stack([xy, np.ones(len(xy))])
    d = np.einsum("nji,nj->ni", prepared.R[camera], d)  # R^T (x, y, 1)
    rays = d / np.linalg.norm(d, axis=1, keepdims=True)
    return FrameObservations(uv=uv, camera=camera, local=local, xy=xy, rays=rays,
                             offsets=offsets, notes=notes)


def intersect_rays(centers: np.ndarray, rays: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Points closest (least squares) to sets of rays: the linear forward intersection.

    Minimises ``Σ_c |(I − v_c v_cᵀ)(X − C_c)|²`` over the rays used, i.e. solves
    ``(n I − Σ v vᵀ) X = Σ (C − v (v · C))`` (by the adjugate, vectorised). For two rays
    this is the midpoint of their shortest common perpendicular.

    Parameters
    ----------
    centers : (C, 3)
        Ray origins (the camera centres).
    rays : (M, C, 3)
        Unit directions (any value where ``mask`` is False).
    mask : (M, C) bool
        Rays used; at least two non-parallel per point.

    Returns
    -------
    (M, 3) float64
        NaN where the rays are (nearly) parallel.
    """
    w = mask.astype(np.float64)
    vx, vy, vz = (np.where(mask, rays[..., k], 0.0) for k in range(3))
    n = w.sum(axis=1)
    a00 = n - (vx * vx).sum(axis=1)
    a11 = n - (vy * vy).sum(axis=1)
    a22 = n - (vz * vz).sum(axis=1)
    a01 = -(vx * vy).sum(axis=1)
    a02 = -(vx * vz).sum(axis=1)
    a12 = -(vy * vz).sum(axis=1)
    cx, cy, cz = centers[:, 0], centers[:, 1], centers[:, 2]
    vc = vx * cx + vy * cy + vz * cz
    r0 = w @ cx - (vc * vx).sum(axis=1)
    r1 = w @ cy - (vc * vy).sum(axis=1)
    r2 = w @ cz - (vc * vz).sum(axis=1)
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    ok = det > 1e-10 * np.maximum(n, 1.0) ** 3
    with np.errstate(invalid="ignore", divide="ignore"):
        X = np.column_stack([c00 * r0 + c01 * r1 + c02 * r2, c01 * r0 + c11 * r1 + c12 * r2,
                             c02 * r0 + c12 * r1 + c22 * r2]) / det[:, None]
    X[~ok] = np.nan
    return X


def points_within(frame: FrameObservations, cams: np.ndarray, uv: np.ndarray,
                  radius: float) -> np.ndarray:
    """Nearest point of camera ``cams[q]`` within ``radius`` px of ``uv[q]``, or ``-1``.

    The points are sorted once by ``x`` (offset per camera); each query looks at the
    ``x``-window by :func:`numpy.searchsorted` and keeps the nearest inside the circle.

    Parameters
    ----------
    frame : FrameObservations
    cams : (Q,) int
    uv : (Q, 2) float64
        Raw pixels (NaN: no match).

    Returns
    -------
    (Q,) int64
        Global point indices.
    """
    out = np.full(len(uv), -1, dtype=np.int64)
    if len(uv) == 0 or len(frame) == 0:
        return out
    key_pts = frame.uv[:, 0] + frame.camera * _CAMERA_SPACING
    key_q = np.where(np.isfinite(uv[:, 0]), uv[:, 0], -_CAMERA_SPACING) + cams * _CAMERA_SPACING
    iq, ip = candidates_in_window(key_q, key_pts, radius)
    d2 = np.sum((uv[iq] - frame.uv[ip]) ** 2, axis=1)
    ok = d2 <= radius * radius
    iq, ip, d2 = iq[ok], ip[ok], d2[ok]
    order = np.lexsort((d2, iq))
    iq, ip = iq[order], ip[order]
    first = np.ones(len(iq), bool)
    first[1:] = iq[1:] != iq[:-1]
    out[iq[first]] = ip[first]
    return out


def candidates_in_window(key_a: np.ndarray, key_b: np.ndarray, window: float):
    """All index pairs ``(ia, ib)`` with ``|key_a[ia] − key_b[ib]| <= window``.

    ``O((n_a + n_b) log n_b + k)`` for ``k`` results, by :func:`numpy.searchsorted` on the
    sorted ``key_b``.
    """
    order = np.argsort(key_b, kind="stable")
    sorted_b = key_b[order]
    lo = np.searchsorted(sorted_b, key_a - window, side="left")
    hi = np.searchsorted(sorted_b, key_a + window, side="right")
    counts = hi - lo
    total = int(counts.sum())
    ia = np.repeat(np.arange(len(key_a)), counts)
    start = np.cumsum(counts) - counts
    ib = order[lo[ia] + np.arange(total) - start[ia]]
    return ia, ib


def _unique_rows(rows: np.ndarray, frame: FrameObservations):
    """``np.unique(rows, axis=0, return_index=True)``, fast through one integer key."""
    key = _row_keys(rows, frame)
    if key is None:
        return np.unique(rows, axis=0, return_index=True)
    _, first = np.unique(key, return_index=True)
    return rows[first], first


def _rays_of(frame, rows):
    mask = rows >= 0
    return frame.rays[np.where(mask, rows, 0)], mask


def _reprojection(prepared, frame, rows, X):
    """Squared reprojection distance ``(K, C)`` of each used point (inf where unused) and
    the projections ``(K, C, 2)`` into every camera."""
    proj = prepared.project(X)
    mask = rows >= 0
    obs = frame.uv[np.where(mask, rows, 0)]
    d2 = np.sum((proj - obs) ** 2, axis=-1)
    return np.where(mask, np.nan_to_num(d2, nan=np.inf), np.inf), proj


def _drop_worst(rows, d2, gate_px):
    """Unset the worst ray of every row whose worst ray is beyond the gate."""
    used = rows >= 0
    worst = np.argmax(np.where(used, d2, -1.0), axis=1)
    hit = d2[np.arange(len(rows)), worst] > gate_px * gate_px
    if hit.any():
        rows = rows.copy()
        rows[np.flatnonzero(hit), worst[hit]] = -1
    return rows, hit.any()


def _pair_midpoints(prepared, frame, rows):
    """Midpoints ``(K, 3)`` of the common perpendicular of two-ray hypotheses (NaN where
    the rays are parallel or meet behind a camera)."""
    mask = rows >= 0
    C = rows.shape[1]
    k = np.arange(len(rows))
    c1 = mask.argmax(axis=1)
    c2 = C - 1 - mask[:, ::-1].argmax(axis=1)
    u, w = frame.rays[rows[k, c1]], frame.rays[rows[k, c2]]
    o1, o2 = prepared.centers[c1], prepared.centers[c2]
    d = o2 - o1
    a = (u * w).sum(axis=1)
    du, dw = (u * d).sum(axis=1), (w * d).sum(axis=1)
    den = 1.0 - a * a
    with np.errstate(invalid="ignore", divide="ignore"):
        s_, t_ = (du - a * dw) / den, (a * du - dw) / den
    X = 0.5 * (o1 + s_[:, None] * u + o2 + t_[:, None] * w)
    X[~((s_ > 0) & (t_ > 0) & (den > 1e-12))] = np.nan
    return X


def _confirm(prepared, frame, rows, gate_px):
    """Check the hypotheses' own rays, then add the nearest point within the gate in every
    other camera (the projection of the hypothesis' linear intersection)."""
    if np.all((rows >= 0).sum(axis=1) == 2):
        X = _pair_midpoints(prepared, frame, rows)
    else:
        rays, mask = _rays_of(frame, rows)
        X = intersect_rays(prepared.centers, rays, mask)
    d2, proj = _reprojection(prepared, frame, rows, X)
    rows, _ = _drop_worst(rows, d2, gate_px)
    keep = ((rows >= 0).sum(axis=1) >= 2) & np.isfinite(X).all(axis=1)
    rows, proj = rows[keep], proj[keep]
    free = rows < 0
    cams = np.broadcast_to(np.arange(rows.shape[1]), rows.shape)
    found = points_within(frame, cams[free], proj[free], gate_px)
    out = rows.copy()
    out[free] = found
    return out


def _settle(prepared, frame, rows, gate_px, rounds=2):
    """Intersect, drop rays beyond the gate (worst first); returns ``(rows, X, rms)``."""
    rays, mask = _rays_of(frame, rows)
    X = intersect_rays(prepared.centers, rays, mask)
    d2, _ = _reprojection(prepared, frame, rows, X)
    for _ in range(rounds):
        rows, changed = _drop_worst(rows, d2, gate_px)
        if not changed:
            break
        rays, mask = _rays_of(frame, rows)
        X = intersect_rays(prepared.centers, rays, mask)
        d2, _ = _reprojection(prepared, frame, rows, X)
    used = rows >= 0
    n = used.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt(np.where(used, d2, 0.0).sum(axis=1) / np.maximum(n, 1))
    ok = (n >= 2) & np.isfinite(X).all(axis=1) & np.all(~used | (d2 <= gate_px * gate_px), axis=1)
    return rows[ok], X[ok], rms[ok]


def _greedy(rows, rms, n_points, min_rays):
    """Assign hypotheses (sorted best first) so each point is used once.

    A hypothesis whose points were partly taken keeps its free points and is re-queued
    with its fewer rays. Returns the accepted rows and the two-ray leftovers.
    """
    K, C = rows.shape
    if K == 0:
        return rows, rows
    used_rows = rows >= 0
    flat_pts = rows[used_rows]
    flat_row = np.nonzero(used_rows)[0]
    first = np.full(n_points, K, dtype=np.int64)
    np.minimum.at(first, flat_pts, flat_row)
    owner_ok = first[flat_pts] == flat_row
    clean = np.ones(K, bool)
    np.logical_and.at(clean, flat_row, owner_ok)
    nrays = used_rows.sum(axis=1)
    clean &= nrays >= max(min_rays, 3)
    taken = np.zeros(n_points, bool)
    taken[rows[clean][rows[clean] >= 0]] = True
    accepted = [rows[clean]]
    rest = np.flatnonzero(~clean)
    if len(rest):
        sub = rows[rest]
        free = (sub >= 0) & ~taken[np.where(sub >= 0, sub, 0)]
        sub = np.where(free, sub, -1)
        n = free.sum(axis=1)
        keep = n >= 2
        sub, n, r = sub[keep], n[keep], rms[rest][keep]
        heap = [(-int(k), float(e), i) for i, (k, e) in enumerate(zip(n, r, strict=True))]
        heapq.heapify(heap)
        lists = sub.tolist()
        pairs = []
        while heap:
            neg_k, e, i = heapq.heappop(heap)
            pts = [p for p in lists[i] if p >= 0 and not taken[p]]
            if len(pts) < -neg_k:
                if len(pts) >= 2:
                    lists[i] = [p if p >= 0 and not taken[p] else -1 for p in lists[i]]
                    heapq.heappush(heap, (-len(pts), e, i))
                continue
            if len(pts) >= max(min_rays, 3):
                taken[pts] = True
                accepted.append(np.array(lists[i])[None])
            elif len(pts) == 2 and min_rays <= 2:
                pairs.append(lists[i])
        two = np.array(pairs, dtype=np.int64).reshape(-1, C)
        if len(two):
            free = (two >= 0) & ~taken[np.where(two >= 0, two, 0)]
            two = two[free.sum(axis=1) == 2]
    else:
        two = np.zeros((0, C), dtype=np.int64)
    return np.concatenate(accepted).reshape(-1, C), two


def _unambiguous(two: np.ndarray, n_points: int) -> np.ndarray:
    """Two-ray rows whose points have no other candidate partner ``(K2, C)``."""
    if len(two) == 0:
        return two
    two = np.unique(two, axis=0)
    pts = two[two >= 0].reshape(-1, 2)
    count = np.bincount(pts.ravel(), minlength=n_points)
    return two[(count[pts] == 1).all(axis=1)]


def _row_keys(rows: np.ndarray, frame: FrameObservations):
    """One integer per row (``None`` when the rows cannot be packed into int64)."""
    C = rows.shape[1]
    base = int(frame.counts().max(initial=0)) + 1
    if base ** C >= 2**62:
        return None
    local = np.where(rows >= 0, rows - frame.offsets[:-1], -1) + 1
    return local @ (base ** np.arange(C, dtype=np.int64))


def linear_refine(prepared, frame, rows, gate_px):
    """Default refinement for :func:`resolve`: linear intersection, rays beyond the gate
    dropped. Returns ``(rows, X, rms, None)``."""
    rows, X, rms = _settle(prepared, frame, rows, gate_px)
    return rows, X, rms, None


def resolve(prepared: PreparedCameras, frame: FrameObservations, hypotheses: np.ndarray, *,
            gate_px: float, min_rays: int = 2, refine=None):
    """The common stage: confirm, drop disagreeing rays, assign greedily, accept pairs.

    Parameters
    ----------
    prepared : PreparedCameras
    frame : FrameObservations
    hypotheses : (K, C) int
        Candidate correspondences from a matcher (global point indices, ``-1`` unused).
    gate_px : float
        Confirmation and reprojection gate (px).
    min_rays : int
        Minimum rays per point; two-ray points are accepted only where unambiguous.
    refine : callable, optional
        ``refine(frame, rows) -> (rows, X, rms, extra)``: intersects hypotheses ``(K, C)``,
        drops rays beyond the gate (returning the rows without them), gives the points
        ``(K, 3)`` (NaN: failed), their RMS reprojection error ``(K,)`` and optionally an
        ``extra`` per-row array (e.g. covariances). Default :func:`linear_refine`;
        :func:`core.reconstruct.reconstruct_frame` passes the image-space forward
        intersection, whose result for the accepted rows is then returned as it is.

    Returns
    -------
    rows : (M, C) int64
        Global point index used in each camera per reconstructed marker (``-1`` unused).
    X : (M, 3)
    rms : (M,)
    extra : (M, ...) or None
    """
    if refine is None:
        def refine(fr, r):
            return linear_refine(prepared, fr, r, gate_px)
    C = len(prepared)
    rows = np.asarray(hypotheses, dtype=np.int64).reshape(-1, C)
    rows = rows[(rows >= 0).sum(axis=1) >= 2]
    if len(rows) == 0:
        rows = np.zeros((0, C), np.int64)
        _, X, rms, extra = refine(frame, rows)
        return rows, X, rms, extra
    rows = _confirm(prepared, frame, rows, gate_px)
    rows, _ = _unique_rows(rows, frame)
    rows, X, rms, extra = refine(frame, rows)
    ok = ((rows >= 0).sum(axis=1) >= 2) & np.isfinite(X).all(axis=1)
    rows, first = _unique_rows(rows[ok], frame)
    sel = np.flatnonzero(ok)[first]
    X, rms = X[sel], rms[sel]
    extra = None if extra is None else extra[sel]
    nrays = (rows >= 0).sum(axis=1)
    order = np.lexsort((rms, -nrays))
    accepted, two = _greedy(rows[order], rms[order], len(frame), min_rays)
    if min_rays <= 2:
        accepted = np.concatenate([accepted, _unambiguous(two, len(frame))])
    # reuse the refinement of the rows accepted unchanged; refine the stripped ones again
    where = np.full(len(accepted), -1, dtype=np.int64)
    keys, acc_keys = _row_keys(rows, frame), _row_keys(accepted, frame)
    if len(rows) and len(accepted) and keys is not None:
        srt = np.argsort(keys)
        pos = np.minimum(np.searchsorted(keys[srt], acc_keys), len(keys) - 1)
        hit = keys[srt][pos] == acc_keys
        where[hit] = srt[pos[hit]]
    elif len(rows) and len(accepted):
        lookup = {k: i for i, k in enumerate(map(tuple, rows.tolist()))}
        where[:] = [lookup.get(tuple(r), -1) for r in accepted.tolist()]
    again = where < 0
    out_X = np.zeros((len(accepted), 3))
    out_rms = np.zeros(len(accepted))
    out_extra = None if extra is None else np.zeros((len(accepted),) + extra.shape[1:])
    known = ~again
    out_X[known], out_rms[known] = X[where[known]], rms[where[known]]
    if extra is not None:
        out_extra[known] = extra[where[known]]
    if again.any():
        r2, X2, rms2, extra2 = refine(frame, accepted[again])
        accepted[again] = r2
        out_X[again], out_rms[again] = X2, rms2
        if extra is not None:
            out_extra[again] = extra2
    good = ((accepted >= 0).sum(axis=1) >= min(min_rays, 2)) & np.isfinite(out_X).all(axis=1)
    return (accepted[good], out_X[good], out_rms[good],
            None if out_extra is None else out_extra[good])


def match_frame(prepared: PreparedCameras, frame: FrameObservations, matcher: str = "plane",
                *, gate_px: float, min_rays: int = 2, two_pass: bool = True, refine=None,
                **options):
    """Match one frame set with the named matcher and the common stage, in two passes.

    The first pass matches only the disjoint :attr:`PreparedCameras.primary` pairs and
    keeps the markers confirmed by at least four cameras (with many cameras almost all;
    no ghost gathers four rays by chance). The second pass matches all camera pairs among
    the points left over. Both passes use :func:`resolve`, so the rules are those of a
    single pass over all pairs — at a fraction of the cost. ``two_pass=False`` runs the
    single pass over all pairs instead.

    Returns
    -------
    rows : (M, C) int64
        Global point indices of each marker's images (``-1`` where unused).
    X, rms, extra
        As :func:`resolve` (``refine``'s results for the accepted rows).
    """
    match = get_matcher(matcher)
    C = len(prepared)
    parts = []
    rest = np.arange(len(frame))
    if two_pass and C >= 5:
        hyp = match(prepared, frame, gate_px=gate_px, pairs=prepared.primary, **options)
        part = resolve(prepared, frame, hyp, gate_px=gate_px, min_rays=max(min_rays, 4),
                       refine=refine)
        parts.append(part)
        used = np.zeros(len(frame), bool)
        used[part[0][part[0] >= 0]] = True
        rest = np.flatnonzero(~used)
    sub = frame.subset(rest)
    if np.count_nonzero(sub.counts()) >= 2:
        hyp = match(prepared, sub, gate_px=gate_px, **options)
        rows, X, rms, extra = resolve(prepared, sub, hyp, gate_px=gate_px, min_rays=min_rays,
                                      refine=refine)
        parts.append((np.where(rows >= 0, rest[np.maximum(rows, 0)], -1), X, rms, extra))
    if not parts:
        return np.zeros((0, C), np.int64), np.zeros((0, 3)), np.zeros(0), None
    extras = [p[3] for p in parts]
    return (np.concatenate([p[0] for p in parts]).reshape(-1, C),
            np.concatenate([p[1] for p in parts]).reshape(-1, 3),
            np.concatenate([p[2] for p in parts]),
            None if any(e is None for e in extras) else np.concatenate(extras))
