"""The exact centre of a sphere's perspective image, the ground truth of rendered markers.

A sphere of radius ``r`` whose centre is at ``X_c = (X, Y, Z)`` in camera coordinates
(``Z > r``) is seen under the cone of half-angle ``α``, ``sin α = r / d``, ``d = |X_c|``,
around the ray to its centre. On the normalised image plane ``z = 1`` the cone cuts the
conic ``pᵀ C p = 0``, ``p = (x, y, 1)``::

    C = X_c X_cᵀ − (d² − r²) I

an ellipse whose major axis points radially, away from the principal point. Its centre,
``−A⁻¹ b`` with ``A = C[:2, :2]`` and ``b = C[:2, 2] = Z (X, Y)``, is (using
``A (X, Y) = (r² − Z²) (X, Y)``)::

    c = (X / Z, Y / Z) · Z² / (Z² − r²)

that is, the projected sphere centre pushed outward by the factor ``Z² / (Z² − r²)``.
Along the radial direction this is ``(tan(θ + α) + tan(θ − α)) / 2``, ``θ`` the angle
between the optical axis and the ray to the centre (the midpoint of the two tangent rays in
the plane through the optical axis). Its semi-axes, with ``k = bᵀ A⁻¹ b − C[2, 2]``, are
``sqrt(k / (r² − Z²))`` radially and ``sqrt(k / (r² − d²))`` tangentially; in closed form::

    a_radial = r sqrt(d² − r²) / (Z² − r²),     a_tangential = r / sqrt(Z² − r²)

(normalised units). On the axis (``θ = 0``) both equal ``tan α``.

Pixels: ``u = K (c, 1)`` maps ellipses to ellipses and centres to centres, so in an ideal
(distortion-free) camera the pixel centre is exact. With Brown–Conrady distortion the image
is no longer exactly an ellipse; we define its centre as the distorted ellipse centre
``K D(c)`` (:func:`core.camera.distort_normalized`). The centroid of the distorted shape
differs from it by a second-order term, about ``½ Σ ∂²D · cov``, with ``cov ≈ a² / 4`` the
blob's second moments: below 1e-3 px for blobs of a few pixels and the lenses of
:func:`core.synth.rigs.ring_rig`.

References
----------
R. Hartley and A. Zisserman, *Multiple View Geometry*, 2nd ed. (2004), section 8.3 (the
image of a quadric's outline is a conic); C. Matsuoka and others have noted that the
centroid of a sphere's image is not the projection of its centre (the "eccentricity error"
of spherical targets).
"""

from __future__ import annotations

import numpy as np

from ..camera.model import Camera, distort_normalized
from ..errors import InputError

__all__ = ["sphere_image_centers", "sphere_image_axes", "sphere_image_offset", "isolated_images",
           "sphere_images_box"]


def _camera_points(camera: Camera, centers, radius):
    X = np.asarray(centers, dtype=np.float64)
    if X.ndim == 1 and X.shape == (3,):
        X = X[None]
    if X.ndim != 2 or X.shape[1] != 3:
        raise InputError(f"sphere centres must have shape (N, 3); got shape {np.shape(centers)}")
    r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (len(X),))
    if np.any(~np.isfinite(r)) or np.any(r < 0):
        raise InputError(f"sphere radii must be finite and >= 0 (metres); got {radius!r}")
    Xc = X @ camera.R.T + camera.t
    return Xc, r


def _normalised_centers(Xc, r):
    Z = Xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        c = Xc[:, :2] * (Z / (Z * Z - r * r))[:, None]
    c[Z <= r] = np.nan  # the sphere reaches the plane Z = 0: its image is not an ellipse
    return c


def sphere_image_centers(camera: Camera, centers, radius) -> np.ndarray:
    """Pixel centres of the images of spheres (the ground truth of a rendered marker).

    Parameters
    ----------
    camera : Camera
        Pinhole + Brown–Conrady camera (:mod:`core.camera`).
    centers : (N, 3) array_like
        Sphere centres in world coordinates (metres).
    radius : float or (N,) array_like
        Sphere radii (metres); 0 gives :meth:`Camera.project` of the centres.

    Returns
    -------
    (N, 2) float64
        ``K D(c)`` with ``c = (X/Z, Y/Z) Z² / (Z² − r²)`` (module docstring); NaN where
        ``Z <= r`` (the sphere reaches the camera's plane).
    """
    Xc, r = _camera_points(camera, centers, radius)
    c = distort_normalized(_normalised_centers(Xc, r), camera.dist)
    K = camera.K
    return np.column_stack(
        [K[0, 0] * c[:, 0] + K[0, 1] * c[:, 1] + K[0, 2], K[1, 1] * c[:, 1] + K[1, 2]]
    )


def sphere_image_offset(camera: Camera, centers, radius) -> np.ndarray:
    """``sphere_image_centers − camera.project(centers)`` ``(N, 2)`` px: the outward offset
    of the image centre from the projected sphere centre."""
    return sphere_image_centers(camera, centers, radius) - camera.project(centers)


def sphere_image_axes(camera: Camera, centers, radius) -> np.ndarray:
    """Semi-axes ``(N, 2)`` (radial, tangential) of the sphere images, in pixels.

    The closed forms of the module docstring times ``sqrt(fx fy)`` (exact for square
    pixels and no distortion; distortion scales them by its local magnification, ignored
    here). The tangential semi-axis is the minor one; blob radii are about their mean.
    NaN where ``Z <= r``.
    """
    Xc, r = _camera_points(camera, centers, radius)
    Z = Xc[:, 2]
    d = np.linalg.norm(Xc, axis=1)
    f = np.sqrt(camera.K[0, 0] * camera.K[1, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        den = Z * Z - r * r
        axes = np.column_stack([r * np.sqrt(d * d - r * r) / den, r / np.sqrt(den)]) * f
    axes[Z <= r] = np.nan
    return axes


def isolated_images(xy, radius_px, *, gap: float = 2.0, size=None) -> np.ndarray:
    """Mask ``(N,)`` of sphere images no other image comes within ``gap`` px of (and, with
    ``size = (w, h)``, at least ``radius + gap`` px inside the image): the ones a blob
    detector sees whole and alone.

    Parameters
    ----------
    xy : (N, 2) array_like
        Image centres (NaN for spheres not imaged).
    radius_px : (N,) array_like
        Their (largest) radii in pixels.
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    r = np.broadcast_to(np.asarray(radius_px, dtype=np.float64), (len(xy),))
    ok = np.all(np.isfinite(xy), axis=1) & np.isfinite(r)
    if size is not None:
        w, h = size
        m = r + gap + 0.5
        ok &= (xy[:, 0] >= m - 0.5) & (xy[:, 0] <= w - 0.5 - m)
        ok &= (xy[:, 1] >= m - 0.5) & (xy[:, 1] <= h - 0.5 - m)
    good = np.flatnonzero(np.all(np.isfinite(xy), axis=1))
    if len(good) > 1:
        d = np.linalg.norm(xy[good, None] - xy[None, good], axis=2)
        np.fill_diagonal(d, np.inf)
        reach = r[good, None] + r[None, good] + gap
        ok[good] &= ~np.any(d < reach, axis=1)
    return ok


def sphere_images_box(camera: Camera, centers, radius, *, margin: float = 2.0):
    """The pixel box ``(x0, y0, x1, y1)`` (ints, ``x0 <= x < x1``) holding every sphere's
    image in ``camera``'s frame, or None when no image reaches the frame.

    Each image is covered by the square of its major semi-axis around its centre plus
    ``margin`` px (the pixel footprint). Spheres reaching the camera's plane (``Z <= r``)
    that are not wholly behind it give the whole frame. Meant for distortion-free cameras
    (the ideal renders); with distortion the box is only approximate.
    """
    Xc, r = _camera_points(camera, centers, radius)
    w, h = camera.size
    if np.any((Xc[:, 2] <= r) & (Xc[:, 2] > -r)):
        return 0, 0, w, h
    front = Xc[:, 2] > r
    if not front.any():
        return None
    X = np.asarray(centers, dtype=np.float64).reshape(-1, 3)[front]
    xy = sphere_image_centers(camera, X, r[front])
    reach = sphere_image_axes(camera, X, r[front])[:, 0] + margin
    lo = np.floor(xy - reach[:, None] + 0.5)  # pixel i spans [i - 0.5, i + 0.5)
    hi = np.ceil(xy + reach[:, None] + 0.5)
    inside = (hi[:, 0] > 0) & (hi[:, 1] > 0) & (lo[:, 0] < w) & (lo[:, 1] < h)
    if not inside.any():
        return None
    x0, y0 = np.maximum(lo[inside].min(axis=0), 0).astype(int)
    x1, y1 = np.minimum(hi[inside].max(axis=0), (w, h)).astype(int)
    return int(x0), int(y0), int(x1), int(y1)
