"""Brown–Conrady lens distortion: the one implementation every stage calls.

The model of :func:`cv2.projectPoints` with ``dist = (k1, k2, p1, p2, k3)``, applied to
undistorted normalised coordinates ``(x, y) = (X_c / Z_c, Y_c / Z_c)``::

    r² = x² + y²,   q = 1 + k1 r² + k2 r⁴ + k3 r⁶
    x' = x q + 2 p1 x y + p2 (r² + 2 x²)
    y' = y q + p1 (r² + 2 y²) + 2 p2 x y

Its Jacobian with respect to ``(x, y)`` is symmetric, with ``q' = dq/d(r²) =
k1 + 2 k2 r² + 3 k3 r⁴``::

    ∂x'/∂x = q + 2 x² q' + 2 p1 y + 6 p2 x
    ∂x'/∂y = ∂y'/∂x = 2 x y q' + 2 p1 x + 2 p2 y
    ∂y'/∂y = q + 2 y² q' + 6 p1 y + 2 p2 x

and with respect to the coefficients ``(k1, k2, p1, p2, k3)``::

    ∂(x', y')/∂k1 = (x r², y r²)          ∂(x', y')/∂k2 = (x r⁴, y r⁴)
    ∂(x', y')/∂p1 = (2 x y, r² + 2 y²)    ∂(x', y')/∂p2 = (r² + 2 x², 2 x y)
    ∂(x', y')/∂k3 = (x r⁶, y r⁶)

:func:`distort` and :func:`distortion_coefficient_jacobian` work on coordinate arrays and
coefficients of any broadcasting shapes (one camera's scalars, per-camera ``(C,)`` over
``(M, C)`` points, per-observation ``(N,)``); :func:`distort_normalized` and
:func:`undistort_normalized` are the ``(N, 2)`` forms of one camera (the inverse by
Newton's method). The expressions are written once, here, so that every caller — the
camera model, the stacked projection of reconstruction, the bundle adjustment — computes
bit-identical values.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "distort",
    "distortion_coefficient_jacobian",
    "distort_normalized",
    "undistort_normalized",
]


def distort(x, y, k1, k2, p1, p2, k3, *, jacobian: bool = False):
    """Brown–Conrady distortion of normalised coordinates (see the module docstring).

    Parameters
    ----------
    x, y : float64 arrays (broadcasting)
        Undistorted normalised coordinates ``X_c / Z_c``, ``Y_c / Z_c`` (dimensionless).
    k1, k2, p1, p2, k3 : float or float64 arrays (broadcasting with ``x``, ``y``)
        Distortion coefficients (dimensionless).
    jacobian : bool
        Also return the Jacobian with respect to ``(x, y)``.

    Returns
    -------
    xd, yd : float64 arrays
        Distorted normalised coordinates, of the broadcast shape.
    jxx, jxy, jyy : float64 arrays, only with ``jacobian``
        ``∂x'/∂x``, ``∂x'/∂y = ∂y'/∂x`` and ``∂y'/∂y`` (the symmetric 2 × 2 Jacobian).
    """
    r2 = x * x + y * y
    q = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * q + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * q + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    if not jacobian:
        return xd, yd
    dq = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # dq/d(r²)
    jxx = q + 2.0 * x * x * dq + 2.0 * p1 * y + 6.0 * p2 * x
    jxy = 2.0 * x * y * dq + 2.0 * p1 * x + 2.0 * p2 * y
    jyy = q + 2.0 * y * y * dq + 6.0 * p1 * y + 2.0 * p2 * x
    return xd, yd, jxx, jxy, jyy


def distortion_coefficient_jacobian(x, y) -> np.ndarray:
    """Jacobian of :func:`distort` with respect to ``(k1, k2, p1, p2, k3)``.

    The model is linear in the coefficients, so the Jacobian depends on ``(x, y)`` only.

    Parameters
    ----------
    x, y : float64 arrays (broadcasting)
        Undistorted normalised coordinates (dimensionless).

    Returns
    -------
    (..., 2, 5) float64
        ``J[..., i, j] = ∂(x', y')_i / ∂(k1, k2, p1, p2, k3)_j``.
    """
    r2 = x * x + y * y
    r4 = r2 * r2
    J = np.empty(np.broadcast_shapes(np.shape(x), np.shape(y)) + (2, 5))
    J[..., 0, 0] = x * r2
    J[..., 1, 0] = y * r2
    J[..., 0, 1] = x * r4
    J[..., 1, 1] = y * r4
    J[..., 0, 2] = J[..., 1, 3] = 2.0 * x * y
    J[..., 1, 2] = r2 + 2.0 * y * y
    J[..., 0, 3] = r2 + 2.0 * x * x
    J[..., 0, 4] = x * r4 * r2
    J[..., 1, 4] = y * r4 * r2
    return J


def distort_normalized(xy: np.ndarray, dist) -> np.ndarray:
    """Apply Brown–Conrady distortion to normalised coordinates (:func:`distort`).

    Parameters
    ----------
    xy : (N, 2) float64
        Undistorted normalised coordinates ``(X_c/Z_c, Y_c/Z_c)``.
    dist : (5,) float64
        ``(k1, k2, p1, p2, k3)`` (or five ``(N,)`` arrays, one value per point).

    Returns
    -------
    (N, 2) float64
        Distorted normalised coordinates.
    """
    xd, yd = distort(xy[:, 0], xy[:, 1], *dist)
    return np.column_stack([xd, yd])


def undistort_normalized(xyd: np.ndarray, dist: np.ndarray, iterations: int = 12) -> np.ndarray:
    """Invert :func:`distort_normalized` by Newton's method (to ~1e-14).

    Parameters
    ----------
    xyd : (N, 2) float64
        Distorted normalised coordinates.
    dist : (5,) float64
        ``(k1, k2, p1, p2, k3)``.
    iterations : int
        Newton steps, each with the Jacobian of :func:`distort`.

    Returns
    -------
    (N, 2) float64
        Undistorted normalised coordinates. Points outside the region where the
        distortion is invertible (strongly negative ``k1`` far off axis) are NaN.
    """
    k1, k2, p1, p2, k3 = dist
    if not np.any(dist):
        return xyd.copy()
    x = xyd[:, 0].copy()
    y = xyd[:, 1].copy()
    # Far outside the invertible region Newton may overflow; such points end up NaN below.
    with np.errstate(all="ignore"):
        for _ in range(iterations):
            xd, yd, jxx, jxy, jyy = distort(x, y, k1, k2, p1, p2, k3, jacobian=True)
            fx = xd - xyd[:, 0]
            fy = yd - xyd[:, 1]
            det = jxx * jyy - jxy * jxy
            x = x - (jyy * fx - jxy * fy) / det
            y = y - (jxx * fy - jxy * fx) / det
        out = np.column_stack([x, y])
        back = distort_normalized(out, np.asarray(dist))
        bad = ~np.all(np.abs(back - xyd) < 1e-9 * (1.0 + np.abs(xyd)), axis=1)
    out[bad] = np.nan
    return out
