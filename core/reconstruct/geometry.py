"""Stacked camera geometry and per-frame observations for matching and reconstruction.

:class:`PreparedCameras` holds a calibration's parameters as arrays (vectorised projection
into every camera, per-pair baselines and epipolar-plane axes); :func:`observe_frame`
turns one frame set of raw pixels into validated, undistorted observation rays
(:class:`FrameObservations`), which :func:`core.reconstruct.triangulation.intersect_rays`
intersects; :func:`points_within` and :func:`candidates_in_window` are the sorted-array
searches used by the matchers and the common stage.

Conventions: raw pixels (OpenCV), world metres, rays unit world directions from the camera
centres (:meth:`core.camera.Camera.rays`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..camera.distortion import distort
from ..camera.model import Camera, CameraSet
from ..errors import InputError

__all__ = [
    "PreparedCameras",
    "FrameObservations",
    "prepare_cameras",
    "observe_frame",
    "points_within",
    "candidates_in_window",
]

#: Fixed-point iterations of :func:`cv2.undistortPointsIter`: 12 leave < 1e-5 px for the
#: lenses of :func:`core.synth.rigs.ring_rig` (k1 down to −0.2, image corners). Only the
#: rays (matching, the linear start) use them; the image-space refinement works on the raw
#: pixels with the exact forward model.
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT, 12, 0.0)
#: Offset between cameras in the stacked 2-D search tree (px); far beyond any image.
_CAMERA_SPACING = 1.0e7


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

    def project(self, X: np.ndarray, *, jacobian: bool = False):
        """Raw pixels of world points in every camera, as :meth:`Camera.project`.

        The Brown–Conrady model of :func:`core.camera.distortion.distort` with per-camera
        ``(C,)`` coefficients broadcast over ``(M, C)`` (one pass for all cameras), and
        optionally its derivatives: ``u = K · distort(x, y)`` with
        ``(x, y) = (R X + t)[:2] / z`` and ``∂(x, y)/∂X = (R_{0,1} − (x, y) R_2) / z``.

        Parameters
        ----------
        X : (M, 3) float64
        jacobian : bool
            Also return ``∂uv/∂X`` and the in-front mask.

        Returns
        -------
        uv : (M, C, 2) float64
            NaN where a point is at or behind a camera.
        J : (M, C, 2, 3) float64, only with ``jacobian``
        front : (M, C) bool, only with ``jacobian``
            ``z > 0``.
        """
        R, K = self.R, self.K
        C = len(R)
        Xc = (X @ R.reshape(3 * C, 3).T).reshape(-1, C, 3) + self.t
        z = Xc[..., 2]
        front = z > 0
        zs = np.where(front, z, np.nan)
        x, y = Xc[..., 0] / zs, Xc[..., 1] / zs
        xd, yd, *dxy = distort(x, y, *self.dist.T, jacobian=jacobian)
        fx, s, cx, fy, cy = K[:, 0, 0], K[:, 0, 1], K[:, 0, 2], K[:, 1, 1], K[:, 1, 2]
        uv = np.stack([fx * xd + s * yd + cx, fy * yd + cy], axis=-1)
        if not jacobian:
            return uv
        a11, cross, a22 = dxy  # the symmetric ∂(x', y')/∂(x, y)
        # rows of ∂(x, y)/∂X, then the 2 × 2 distortion-and-K Jacobian applied to them
        dx = (R[:, 0] - x[..., None] * R[:, 2]) / zs[..., None]
        dy = (R[:, 1] - y[..., None] * R[:, 2]) / zs[..., None]
        ju = (fx * a11 + s * cross)[..., None] * dx + (fx * cross + s * a22)[..., None] * dy
        jv = (fy * cross)[..., None] * dx + (fy * a22)[..., None] * dy
        return uv, np.stack([ju, jv], axis=-2), front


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
        """Points per camera ``(C,)`` (computed once)."""
        c = self.__dict__.get("_counts")
        if c is None:
            c = self.__dict__["_counts"] = np.diff(self.offsets)
        return c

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
    finite = np.isfinite(uv @ np.ones(2))
    w, h = prepared.size[cam_in].T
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
    Rg = prepared.R[camera]  # rows: the camera axes in world coordinates
    d = xy[:, :1] * Rg[:, 0] + xy[:, 1:] * Rg[:, 1] + Rg[:, 2]  # R^T (x, y, 1)
    rays = d / np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]
    return FrameObservations(uv=uv, camera=camera, local=local, xy=xy, rays=rays,
                             offsets=offsets, notes=notes)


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
    diff = uv[iq] - frame.uv[ip]
    d2 = np.einsum("ij,ij->i", diff, diff)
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
