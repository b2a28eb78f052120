"""Direct linear transformation (DLT) from identified 3-D control points.

The classical 11-parameter DLT (Abdel-Aziz & Karara 1971) writes the projection as

    u = (L1 X + L2 Y + L3 Z + L4) / (L9 X + L10 Y + L11 Z + 1)
    v = (L5 X + L6 Y + L7 Z + L8) / (L9 X + L10 Y + L11 Z + 1)

i.e. ``P = [[L1..L4], [L5..L8], [L9, L10, L11, 1]]`` up to scale, solved linearly from
``≥ 6`` non-coplanar control points. Here it is solved as the homogeneous system
``A p = 0`` (``‖p‖ = 1``, smallest right singular vector) after Hartley's normalisation:
image points translated to their centroid and scaled to mean distance √2, world points to
mean distance √3 (Hartley, "In defense of the eight-point algorithm", PAMI 1997; Hartley &
Zisserman, *Multiple View Geometry*, 2nd ed., alg. 7.1).

The 11 parameters have one more degree of freedom than a camera with zero skew (10).
Hatze's modified DLT (MDLT, J. Biomech. 21(7):533, 1988) enforces the orthogonality
condition that removes it: with ``m_i`` the rows of the left 3 × 3 block of ``P``,
``(m1 × m3) · (m2 × m3) = 0`` (zero skew). It is imposed iteratively: at each step the
constraint is linearised about the current solution and the constrained linear least
squares problem ``min ‖A p‖² s.t. ‖p‖ = 1, g(p₀) + ∇g·(p − p₀) = 0`` is solved, until
``|g|`` vanishes. Isotropic normalisation keeps the zero-skew condition unchanged.

:func:`decompose_projection` splits ``P`` into ``K, R, t`` (RQ decomposition, positive
focal lengths, proper rotation); :func:`calibrate_dlt` does all of it per camera and then,
optionally, a bundle adjustment of each camera with distortion against the fixed control
points.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from ..camera.model import Camera, CameraSet
from ..errors import CalibrationError, InputError
from .bundle import Bundle, BundleResult
from .report import quality_metadata, rigid_length_errors

__all__ = [
    "normalization",
    "dlt",
    "modified_dlt",
    "decompose_projection",
    "check_control_points",
    "calibrate_dlt",
]

DEFAULT_REFINE = ("focal", "aspect", "principal_point", "k1", "k2", "tangential", "extrinsics")


def normalization(points) -> np.ndarray:
    """Hartley's similarity ``T`` ``(d+1, d+1)`` for points ``(N, d)``: centroid → 0, mean norm √d."""
    p = np.asarray(points, float)
    c = p.mean(axis=0)
    s = np.sqrt(p.shape[1]) / np.mean(np.linalg.norm(p - c, axis=1))
    T = np.eye(p.shape[1] + 1)
    T[:-1, :-1] *= s
    T[:-1, -1] = -s * c
    return T


def check_control_points(X, *, min_points: int = 6, what: str = "control points") -> None:
    """Raise :class:`CalibrationError` unless ``X (N, 3)`` has ≥ ``min_points`` non-coplanar points."""
    X = np.asarray(X, float)
    if X.ndim != 2 or X.shape[1] != 3:
        raise InputError(f"{what} must have shape (N, 3); got shape {X.shape}")
    if len(X) < min_points:
        raise CalibrationError(
            f"DLT needs at least {min_points} identified {what}; got {len(X)} — record a "
            "control object with more markers in view of every camera"
        )
    sv = np.linalg.svd(X - X.mean(axis=0), compute_uv=False)
    if sv[2] < 1e-3 * sv[0]:
        raise CalibrationError(
            f"the {len(X)} {what} are coplanar (or nearly: thickness {sv[2] / sv[0]:.1e} of "
            "their extent), so the DLT is undetermined; use `primas calibrate plate` for a "
            "planar target, or a 3-D control object whose markers span a volume"
        )


def _design(Xn, un):
    n = len(Xn)
    Xh = np.hstack([Xn, np.ones((n, 1))])
    A = np.zeros((2 * n, 12))
    A[0::2, 0:4] = Xh
    A[0::2, 8:12] = -un[:, :1] * Xh
    A[1::2, 4:8] = Xh
    A[1::2, 8:12] = -un[:, 1:2] * Xh
    return A


def _normalized_system(X, uv):
    X = np.asarray(X, float)
    uv = np.asarray(uv, float)
    if X.shape[0] != uv.shape[0] or X.shape[1:] != (3,) or uv.shape[1:] != (2,):
        raise InputError(f"X must be (N, 3) and uv (N, 2) of equal N; got {X.shape}, {uv.shape}")
    check_control_points(X)
    T, U = normalization(uv), normalization(X)
    Xn = X @ U[:3, :3].T + U[:3, 3]
    un = uv @ T[:2, :2].T + T[:2, 2]
    return _design(Xn, un), T, U


def _denormalize(p, T, U):
    P = np.linalg.solve(T, p.reshape(3, 4)) @ U
    return P / np.linalg.norm(P[2, :3])


def dlt(X, uv) -> np.ndarray:
    """Classical DLT: projection matrix ``(3, 4)`` from control points ``(N, 3)`` and pixels ``(N, 2)``.

    Hartley-normalised homogeneous least squares; ``P`` is scaled so ``‖P[2, :3]‖ = 1``
    (then ``P[2] · (X, 1)`` is the depth). Distortion is ignored (pass undistorted pixels
    for an exact result).
    """
    A, T, U = _normalized_system(X, uv)
    p = np.linalg.svd(A)[2][-1]
    return _denormalize(p, T, U)


def _skew_constraint(p):
    """Hatze's orthogonality residual ``g = (m1 × m3)·(m2 × m3)`` and its gradient ``(12,)``."""
    M = p.reshape(3, 4)[:, :3]
    m1, m2, m3 = M
    a, b = np.cross(m1, m3), np.cross(m2, m3)
    g = a @ b
    grad = np.zeros((3, 4))
    grad[0, :3] = np.cross(m3, b)          # d(a·b)/dm1 = m3 × b
    grad[1, :3] = np.cross(m3, a)          # d(a·b)/dm2 = m3 × a
    grad[2, :3] = np.cross(b, m1) + np.cross(a, m2)
    return g, grad.ravel()


def modified_dlt(X, uv, *, max_iter: int = 50, tol: float = 1e-12) -> np.ndarray:
    """Hatze's modified DLT: as :func:`dlt` with zero skew enforced iteratively.

    Returns
    -------
    (3, 4) ndarray
        Projection matrix whose left 3 × 3 block has exactly orthogonal-compatible rows
        (``K`` from :func:`decompose_projection` has zero skew to ``tol``).
    """
    A, T, U = _normalized_system(X, uv)
    AtA = A.T @ A
    p = np.linalg.svd(A)[2][-1]
    for _ in range(max_iter):
        g, grad = _skew_constraint(p)
        m1, m2, m3 = p.reshape(3, 4)[:, :3]
        if abs(g) <= tol * np.linalg.norm(np.cross(m1, m3)) * np.linalg.norm(np.cross(m2, m3)):
            break  # the cosine of the angle between m1 × m3 and m2 × m3 (the skew) vanishes
        # min pᵀAᵀAp  s.t. grad·p = grad·p0 − g (linearised), pᵀp = 1, with
        # p = p_part + N y (N: orthonormal basis of the complement of grad)
        c = grad @ p - g
        gn = grad / np.linalg.norm(grad)
        p_part = gn * c / np.linalg.norm(grad)
        Nb = scipy.linalg.null_space(gn[None, :])
        # unit-norm minimiser of ‖A p‖ in the affine plane: p_part is tiny (g → 0), so the
        # component in the plane is the smallest eigenvector of the restricted AᵀA
        y = np.linalg.eigh(Nb.T @ AtA @ Nb)[1][:, 0]
        p_new = p_part + np.sqrt(max(0.0, 1.0 - p_part @ p_part)) * (Nb @ y)
        p = p_new if p_new @ p >= 0 else 2 * p_part - p_new
    return _denormalize(p, T, U)


def decompose_projection(P) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split ``P (3, 4)`` into ``K (3, 3)``, ``R (3, 3)``, ``t (3,)`` with ``P ∝ K [R | t]``.

    RQ decomposition of the left block; signs chosen so ``fx, fy > 0``, ``det R = +1`` and
    the points with ``P[2]·(X, 1) > 0`` lie in front of the camera. ``K[2, 2] = 1``.
    """
    P = np.asarray(P, float)
    if P.shape != (3, 4):
        raise InputError(f"P must have shape (3, 4); got shape {P.shape}")
    M = P[:, :3]
    if np.linalg.det(M) < 0:
        P = -P
        M = -M
    K, R = scipy.linalg.rq(M)
    S = np.diag(np.sign(np.diag(K)))
    K, R = K @ S, S @ R
    if np.linalg.det(R) < 0:  # cannot happen when det M > 0, kept for safety
        raise CalibrationError("the DLT solution is degenerate (improper rotation)")
    t = np.linalg.solve(K, P[:, 3])
    K = K / K[2, 2]
    K[1, 0] = K[2, 0] = K[2, 1] = 0.0
    return K, R, t


def calibrate_dlt(
    names,
    observations,
    control,
    *,
    size=None,
    modified: bool = True,
    refine=DEFAULT_REFINE,
    loss: str = "soft_l1",
    f_scale: float = 1.0,
    reject_k: float | None = 5.0,
) -> tuple[CameraSet, BundleResult]:
    """Calibrate each camera from identified images of 3-D control points.

    Parameters
    ----------
    names : list of str
        Camera names; ``observations`` index into it.
    observations : sequence of (camera (N,) int, marker (N,) int, xy (N, 2))
        Identified raw pixel observations; ``marker`` indexes ``control``.
    control : (M, 3) array_like
        Control point coordinates (metres, world frame).
    size : (w, h) or dict name → (w, h), optional
        Image sizes; default: the smallest even size containing all observations.
    modified : bool
        Hatze's modified DLT (zero skew) instead of the classical 11 parameters.
    refine : iterable of str or None
        Parameter groups freed in the per-camera bundle adjustment against the fixed
        control points (``None``: linear result only, no distortion).

    Returns
    -------
    CameraSet
        With the quality figures in ``metadata`` (lengths: control-point distances
        re-measured by triangulation with all cameras).
    BundleResult
        Residuals, rejected observations (none are rejected without ``refine``).
    """
    camera, marker, xy = (np.asarray(a) for a in observations)
    control = np.asarray(control, float)
    xy = xy.astype(float)
    cams = []
    for ci, name in enumerate(names):
        m = camera == ci
        if m.sum() == 0:
            raise CalibrationError(
                f"camera {name} saw none of the control points; record the control object "
                f"in view of {name} or remove {name} from the observations"
            )
        Xc = control[marker[m]]
        try:
            check_control_points(Xc, what=f"control points seen by camera {name}")
        except CalibrationError as exc:
            raise CalibrationError(str(exc)) from None
        P = modified_dlt(Xc, xy[m]) if modified else dlt(Xc, xy[m])
        K, R, t = decompose_projection(P)
        if modified:
            K[0, 1] = 0.0
        wh = _size_for(name, size, xy[m])
        cams.append(Camera(name, wh, K, np.zeros(5), R, t))
    b = Bundle(cams, free=tuple(refine or ()))
    blk = b.add_rigid(control, np.zeros((1, 3)), np.zeros((1, 3)), fixed=True)
    b.observe_rigid(blk, camera, 0, marker, xy, frame=0, marker=marker)
    result = b.solve(loss=loss, f_scale=f_scale, reject_k=reject_k if refine else None)
    method = "modified dlt" if modified else "dlt"
    err, center = rigid_length_errors(result.cameras, result, control,
                                      np.zeros(len(result.xy), np.int64), 1)
    md = quality_metadata(result.cameras, result, method=method, length_err_m=err,
                          center=center)
    md["units"] = "m"
    return CameraSet(tuple(result.cameras), md), result


def _size_for(name, size, xy):
    if size is None:
        w, h = np.ceil(xy.max(axis=0) + 1).astype(int)
        return (int(w + (w % 2)), int(h + (h % 2)))
    if isinstance(size, dict):
        if name not in size:
            raise InputError(f"no image size given for camera {name}; sizes are for {list(size)}")
        return tuple(int(v) for v in size[name])
    return (int(size[0]), int(size[1]))
