"""3-D reconstruction of one frame set: matching plus forward intersection.

:func:`reconstruct_frame` is the per-frame function of the offline ``primas reconstruct``
and of the live host: raw pixel centres per camera in, :class:`Points3D` out. It

1. undistorts the points into observation rays (:func:`core.reconstruct.matching.observe_frame`);
2. matches them with the matcher chosen by name (:data:`core.reconstruct.matching.MATCHERS`) and the
   common stage :func:`core.reconstruct.matching.resolve` (each image used once, confirmation by the
   other cameras, disagreeing rays dropped, two-ray points only where unambiguous);
3. intersects each marker's rays (:func:`forward_intersection`): the linear least-squares
   point closest to all rays, refined in image space by Gauss–Newton on the reprojection
   error with the full distortion model, vectorised over points.

Conventions: raw pixels (OpenCV), world metres, cameras in calibration order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from .geometry import PreparedCameras, observe_frame, prepare_cameras
from .matching import get_matcher, match_frame
from .triangulation import intersect_rays, symmetric_cofactors

__all__ = ["Points3D", "forward_intersection", "projection_jacobian", "reconstruct_frame",
           "frame_refiner", "points_from_rows"]


@dataclass(eq=False)
class Points3D:
    """Reconstructed (unlabelled) markers of one frame set.

    Attributes
    ----------
    xyz : (M, 3) float64
        Positions in metres (world).
    residual : (M,) float64
        RMS reprojection error over the cameras used (px).
    cameras : (M, C) bool
        Cameras whose image contributed.
    indices : (M, C) int64
        Row of the 2-D point used in each camera's input array, ``-1`` where unused.
    covariance : (M, 3, 3) float64
        ``σ² (JᵀJ)⁻¹`` of the image-space fit (m²), ``σ`` the given centre noise or the
        residual's estimate.
    notes : list of str
        Why the result is empty or partial (dropped points, missing cameras).
    """

    xyz: np.ndarray
    residual: np.ndarray
    cameras: np.ndarray
    indices: np.ndarray
    covariance: np.ndarray
    notes: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.xyz)

    @classmethod
    def empty(cls, n_cameras: int, notes=()) -> Points3D:
        return cls(np.zeros((0, 3)), np.zeros(0), np.zeros((0, n_cameras), bool),
                   np.zeros((0, n_cameras), np.int64), np.zeros((0, 3, 3)), list(notes))


def projection_jacobian(prepared: PreparedCameras, X: np.ndarray):
    """Raw-pixel projections and their derivatives for every point in every camera.

    See :meth:`core.reconstruct.matching.PreparedCameras.project`.

    Parameters
    ----------
    X : (M, 3)

    Returns
    -------
    uv : (M, C, 2)
    J : (M, C, 2, 3)
        ``∂uv/∂X``.
    front : (M, C) bool
        Point in front of the camera (``z > 0``); elsewhere ``uv`` and ``J`` are NaN.
    """
    return prepare_cameras(prepared).project(np.asarray(X, dtype=np.float64), jacobian=True)


def forward_intersection(prepared, uv: np.ndarray, mask: np.ndarray, *, rays=None,
                         iterations: int = 1, gate_px: float | None = None,
                         sigma_px: float | None = None):
    """Forward intersection of ``M`` points from ``N >= 2`` rays each.

    The linear least-squares point closest to all rays
    (:func:`core.reconstruct.triangulation.intersect_rays`) is refined in image space:
    ``iterations`` Gauss–Newton steps on
    ``Σ_c |uv_c − project_c(X)|²`` with the distortion model. With ``gate_px`` a ray whose
    reprojection exceeds it is dropped (the worst of a point first) and the point refined
    again.

    Parameters
    ----------
    prepared : PreparedCameras (or CameraSet)
    uv : (M, C, 2)
        Observed raw pixels (any value where ``mask`` is False).
    mask : (M, C) bool
        Observations used.
    rays : (M, C, 3), optional
        Their unit world directions (computed from ``uv`` if not given).
    iterations : int
        Gauss–Newton steps (0: the linear point, with its residuals and covariance).
    gate_px : float, optional
    sigma_px : float, optional
        Centre noise per axis for the covariance; default the residual's estimate
        ``Σ r² / (2 N − 3)``.

    Returns
    -------
    X : (M, 3)
        NaN where fewer than two usable rays remain.
    residual : (M,)
        RMS reprojection error over the rays used (px).
    mask : (M, C) bool
        Rays used in the end.
    covariance : (M, 3, 3)
    """
    prepared = prepare_cameras(prepared)
    mask = np.array(mask, dtype=bool)
    uv = np.asarray(uv, dtype=np.float64)
    if uv.ndim != 3 or uv.shape[1:] != (len(prepared), 2) or mask.shape != uv.shape[:2]:
        raise InputError(
            f"uv must have shape (M, {len(prepared)}, 2) and mask (M, {len(prepared)}); got "
            f"{uv.shape} and {mask.shape}"
        )
    if rays is None:
        rays = np.zeros(uv.shape[:2] + (3,))
        for c, cam in enumerate(prepared.cameras):
            if mask[:, c].any():
                rays[mask[:, c], c] = cam.rays(uv[mask[:, c], c])
        mask &= np.isfinite(rays).all(axis=-1)
    X = intersect_rays(prepared.centers, rays, mask)
    obs = np.where(mask[..., None], uv, 0.0)
    for rounds in range(3):
        for _ in range(max(int(iterations), 1)):
            X, mask, r, N_inv = _gauss_newton_step(prepared, X, obs, mask,
                                                   apply=iterations > 0)
        d2 = np.einsum("...i,...i->...", r, r)  # linearised residual after the step (exact to O(δ²))
        if gate_px is None or rounds == 2:
            break
        worst = np.argmax(d2, axis=1)
        hit = d2[np.arange(len(X)), worst] > gate_px * gate_px
        if not hit.any():
            break
        mask[np.flatnonzero(hit), worst[hit]] = False
    n = mask.sum(axis=1)
    bad = (n < 2) | ~np.isfinite(X @ np.ones(3))
    sq = d2 @ np.ones(d2.shape[1])
    residual = np.sqrt(sq / np.maximum(n, 1))
    if sigma_px is None:
        var = sq / np.maximum(2 * n - 3, 1)
    else:
        var = np.full(len(X), float(sigma_px) ** 2)
    cov = N_inv * var[:, None, None]
    X[bad] = np.nan
    residual[bad] = np.nan
    cov[bad] = np.nan
    mask[bad] = False
    return X, residual, mask, cov


def _inverse_sym3(N: np.ndarray):
    """Inverses ``(M, 3, 3)`` of symmetric 3 × 3 matrices by cofactors (NaN if singular)."""
    a00, a01, a02 = N[:, 0, 0], N[:, 0, 1], N[:, 0, 2]
    a11, a12, a22 = N[:, 1, 1], N[:, 1, 2], N[:, 2, 2]
    c00, c01, c02, c11, c12, c22, det = symmetric_cofactors(a00, a01, a02, a11, a12, a22)
    adj = np.stack([c00, c01, c02, c01, c11, c12, c02, c12, c22], axis=-1).reshape(-1, 3, 3)
    scale = np.abs(a00 * a11 * a22) + 1e-300
    ok = np.isfinite(det) & (np.abs(det) > 1e-12 * scale)
    return adj / np.where(ok, det, np.nan)[:, None, None]  # NaN: no warning


def _gauss_newton_step(prepared, X, obs, mask, apply=True):
    """One vectorised Gauss–Newton step; rays behind their camera are dropped.

    With ``apply=False`` the point stays (residuals and ``(JᵀJ)⁻¹`` at ``X``).

    Returns the new points, the mask, the linearised residuals ``r − J δ`` ``(M, C, 2)``
    and ``(JᵀJ)⁻¹`` ``(M, 3, 3)``.
    """
    proj, J, front = projection_jacobian(prepared, X)
    mask = mask & front
    r = np.where(mask[..., None], obs - proj, 0.0)
    Jm = np.where(mask[..., None, None], J, 0.0)
    M, C = mask.shape
    Jf = Jm.reshape(M, 2 * C, 3)
    Jt = Jf.transpose(0, 2, 1)
    N_inv = _inverse_sym3(Jt @ Jf)
    delta = (N_inv @ (Jt @ r.reshape(M, 2 * C, 1)))[..., 0]
    ok = (mask.sum(axis=1) >= 2) & np.isfinite(delta @ np.ones(3))
    delta[~ok | (not apply)] = 0.0
    r = r - (Jm @ delta[:, None, :, None])[..., 0]
    return X + delta, mask, r, N_inv


def reconstruct_frame(cameras, points_by_camera, *, matcher: str = "plane", min_rays: int = 2,
                      gate_px: float = 1.0, sigma_px: float | None = None,
                      iterations: int = 1, two_pass: bool = True, **options) -> Points3D:
    """Match and reconstruct the markers of one frame set.

    Parameters
    ----------
    cameras : CameraSet, list of Camera, or PreparedCameras
        The calibration; pass :func:`core.reconstruct.matching.prepare_cameras` of it when calling
        per frame (the live host does) to skip the per-call preparation.
    points_by_camera : sequence of (N_i, 2) array_like
        Raw pixel centres per camera, in calibration order (empty or ``None``: no points).
    matcher : str
        ``"plane"`` (default), ``"slope"``, ``"epipolar"`` or ``"rays"``.
    min_rays : int
        Minimum rays per marker (>= 2); two-ray markers only where unambiguous.
    gate_px : float
        Epipolar band half-width, confirmation and reprojection gate (px).
    sigma_px : float, optional
        Centre noise for the covariance (default: estimated from the residuals).
    iterations : int
        Gauss–Newton steps of the image-space refinement.
    two_pass : bool
        Match the primary camera pairs first, then all pairs on the rest
        (:func:`core.reconstruct.matching.match_frame`); False: one pass over all pairs.
    **options
        Passed to the matcher (e.g. ``tolerance_mm`` for ``rays``).

    Returns
    -------
    Points3D
        Empty (with a note) for frames without markers or with fewer than two cameras
        seeing any; points with NaN coordinates or outside the image are dropped with a note.
    """
    if int(min_rays) != min_rays or min_rays < 2:
        raise InputError(f"min_rays must be an integer >= 2 (two rays meet in a point); "
                         f"got {min_rays!r}")
    if not np.isfinite(gate_px) or gate_px <= 0:
        raise InputError(f"gate_px must be a positive number of pixels; got {gate_px!r}")
    match = get_matcher(matcher)  # an unknown name fails before any work
    prepared = prepare_cameras(cameras)
    C = len(prepared)
    frame = observe_frame(prepared, points_by_camera)
    notes = list(frame.notes)
    counts = frame.counts()
    if counts.sum() == 0:
        return Points3D.empty(C, notes + ["no marker images in this frame set"])
    if np.count_nonzero(counts) < max(2, min_rays):
        seeing = [prepared.cameras.names[c] for c in np.flatnonzero(counts)]
        return Points3D.empty(C, notes + [
            f"only {', '.join(seeing)} saw markers; at least {max(2, min_rays)} cameras "
            "must see a marker to reconstruct it"])
    refine = frame_refiner(prepared, iterations=iterations, gate_px=gate_px,
                           sigma_px=sigma_px)
    rows, X, residual, cov = match_frame(prepared, frame, match, gate_px=gate_px,
                                         min_rays=min_rays, two_pass=two_pass, refine=refine,
                                         **options)
    return points_from_rows(frame, rows, X, residual, cov, min_rays=min_rays)


def frame_refiner(prepared: PreparedCameras, *, iterations: int = 1, gate_px: float = 1.0,
                  sigma_px: float | None = None):
    """The ``refine`` of :func:`core.reconstruct.matching.resolve` that :func:`reconstruct_frame` uses:
    :func:`forward_intersection` of hypothesis rows ``(K, C)`` (global point indices of a
    :class:`~core.reconstruct.matching.FrameObservations`, ``-1`` unused), rays beyond ``gate_px``
    dropped. ``refine(frame, rows) -> (rows, X (K, 3), residual (K,), covariance (K, 3, 3))``.
    """
    def refine(fr, rows):
        mask = rows >= 0
        safe = np.where(mask, rows, 0)
        X, residual, mask, cov = forward_intersection(
            prepared, fr.uv[safe], mask, rays=fr.rays[safe], iterations=iterations,
            gate_px=gate_px, sigma_px=sigma_px)
        return np.where(mask, rows, -1), X, residual, cov

    return refine


def points_from_rows(frame, rows, X, residual, cov, *, min_rays: int = 2) -> Points3D:
    """:class:`Points3D` of matched rows ``(M, C)`` (global point indices of ``frame``) with
    their points ``(M, 3)``, residuals ``(M,)`` and covariances ``(M, 3, 3)``; rows with
    fewer than ``min_rays`` rays are left out, indices turned into rows of the input arrays.
    """
    C = len(frame.offsets) - 1
    notes = list(dict.fromkeys(frame.notes))  # the matcher may have added some
    if len(rows) == 0:
        return Points3D.empty(C, notes + ["no correspondences were confirmed"])
    mask = rows >= 0
    keep = mask.sum(axis=1) >= min_rays
    mask = mask[keep]
    indices = np.where(mask, frame.local[np.maximum(rows[keep], 0)], -1)
    return Points3D(X[keep], residual[keep], mask, indices, cov[keep], notes)
