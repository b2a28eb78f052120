"""The calibration plate's marker grid, and ordering unidentified blobs into it.

The plate (paper section 4.1: 48 markers, 6 rows × 8 columns) has its markers at

    marker m = r · cols + c  at  (c · s, r · s, 0)      r = 0 … rows−1, c = 0 … cols−1

in plate coordinates (metres; ``s`` the spacing): origin at the first marker of the first
row, X along the rows, Y along the columns, Z = X × Y out of the marker side. To make the
orientation unique, the **last marker of the first row** (``m = cols − 1``) sits
``offset · s`` further out along the row, at ``((cols − 1 + offset) s, 0, 0)``
(default ``offset = 0.3``): no rotation or mirror of the grid maps it onto itself.

Ordering (:func:`order_grid`) of the ``rows · cols`` blobs of one camera image:

1. the convex hull of the blobs; its four vertices spanning the largest quadrilateral are
   the grid corners;
2. for each of the 8 ways to match them to the grid's corners (4 rotations × 2
   directions), a homography from the ideal grid to the corners predicts every marker;
   blobs are assigned to their nearest prediction (one-to-one, within half the nearest-neighbour
   distance); the model (homography + quadratic correction, which absorbs lens distortion)
   is refitted to the assigned blobs and the assignment repeated;
3. orientation: for each grid corner a local homography from its 3 × 3 neighbourhood
   (the corner excluded) predicts where the corner marker must be; the error, relative to
   the local spacing, is small for the right orientation only (the offset marker is
   where it is expected). The labelling is accepted when its worst corner error is below
   0.12 and every other candidate's is at least twice as large; otherwise
   :class:`GridOrderError` says why, and the caller skips that image rather than guess.
"""

from __future__ import annotations

from itertools import combinations

import cv2
import numpy as np
from scipy.spatial import cKDTree

from ..errors import CalibrationError, InputError

__all__ = ["GridOrderError", "plate_coordinates", "fit_homography", "apply_homography",
           "order_grid"]


class GridOrderError(CalibrationError):
    """The blobs of one image cannot be ordered into the plate's grid."""


def plate_coordinates(rows: int = 6, cols: int = 8, spacing: float = 0.1, *,
                      offset: float = 0.3) -> np.ndarray:
    """Marker coordinates ``(rows · cols, 3)`` of the plate, in plate coordinates (metres)."""
    if rows < 3 or cols < 3:
        raise InputError(f"the plate grid needs at least 3 × 3 markers; got {rows} × {cols}")
    if not spacing > 0:
        raise InputError(f"the grid spacing must be positive (metres); got {spacing}")
    r, c = np.divmod(np.arange(rows * cols), cols)
    xyz = np.column_stack([c * spacing, r * spacing, np.zeros(rows * cols)]).astype(float)
    xyz[cols - 1, 0] += offset * spacing
    return xyz


def fit_homography(src, dst) -> np.ndarray:
    """Homography ``(3, 3)`` mapping ``src (N, 2)`` to ``dst (N, 2)`` (normalised DLT, N ≥ 4)."""
    from .dlt import normalization

    src, dst = np.asarray(src, float), np.asarray(dst, float)
    if len(src) < 4 or src.shape != dst.shape or src.shape[1:] != (2,):
        raise InputError(f"need ≥ 4 point pairs of shape (N, 2); got {src.shape}, {dst.shape}")
    Ts, Td = normalization(src), normalization(dst)
    s = src @ Ts[:2, :2].T + Ts[:2, 2]
    d = dst @ Td[:2, :2].T + Td[:2, 2]
    n = len(s)
    A = np.zeros((2 * n, 9))
    A[0::2, 0:2], A[0::2, 2] = s, 1.0
    A[0::2, 6:8], A[0::2, 8] = -d[:, :1] * s, -d[:, 0]
    A[1::2, 3:5], A[1::2, 5] = s, 1.0
    A[1::2, 6:8], A[1::2, 8] = -d[:, 1:] * s, -d[:, 1]
    H = np.linalg.svd(A)[2][-1].reshape(3, 3)
    H = np.linalg.solve(Td, H @ Ts)
    return H / H[2, 2]


def apply_homography(H, pts) -> np.ndarray:
    """Map ``pts (N, 2)`` by ``H (3, 3)``."""
    p = np.asarray(pts, float) @ H[:, :2].T + H[:, 2]
    return p[:, :2] / p[:, 2:3]


def _quadratic_terms(p):
    x, y = p[:, 0], p[:, 1]
    return np.column_stack([np.ones_like(x), x, y, x * x, x * y, y * y])


class _Model:
    """Homography plus a quadratic correction (absorbs lens distortion) from plate to image."""

    def __init__(self, plate2d, img):
        self.H = fit_homography(plate2d, img)
        scale = np.ptp(plate2d, axis=0).max()
        self.scale = scale if scale > 0 else 1.0
        base = apply_homography(self.H, plate2d)
        self.coef = np.linalg.lstsq(_quadratic_terms(plate2d / self.scale), img - base,
                                    rcond=None)[0]

    def __call__(self, plate2d):
        return apply_homography(self.H, plate2d) + _quadratic_terms(plate2d / self.scale) @ self.coef


def _max_area_quad(hull_pts):
    h = len(hull_pts)
    idx = np.array(list(combinations(range(h), 4)))
    q = hull_pts[idx]  # (K, 4, 2), in hull order since combinations keep order
    x, y = q[..., 0], q[..., 1]
    area = 0.5 * np.abs(np.sum(x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y, axis=1))
    return idx[np.argmax(area)]


def order_grid(xy, rows: int = 6, cols: int = 8, *, offset: float = 0.3) -> np.ndarray:
    """Marker index of each blob of one image of the plate.

    Parameters
    ----------
    xy : (rows · cols, 2) array_like
        Blob centres (raw pixels) of one camera image showing the whole plate.
    rows, cols, offset
        The plate (see :func:`plate_coordinates`; ``spacing`` does not matter here).

    Returns
    -------
    (rows · cols,) int64
        ``marker[i]`` is the plate marker of blob ``i`` (a permutation).

    Raises
    ------
    GridOrderError
        Wrong number of blobs, no consistent assignment, or an ambiguous orientation.
    """
    xy = np.asarray(xy, float)
    M = rows * cols
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise InputError(f"blob centres must have shape (N, 2); got shape {xy.shape}")
    if len(xy) != M:
        raise GridOrderError(
            f"found {len(xy)} blobs where the {rows} × {cols} plate has {M} markers; only "
            "images showing the whole plate (and nothing else) can be ordered"
        )
    true = plate_coordinates(rows, cols, 1.0, offset=offset)[:, :2]
    hull = cv2.convexHull(xy.astype(np.float32), returnPoints=False).ravel()
    if len(hull) < 4:
        raise GridOrderError("the blobs are collinear; the plate is seen edge-on")
    corners = hull[_max_area_quad(xy[hull])]
    grid_corners = np.array([0, cols - 1, M - 1, M - cols])
    tree = cKDTree(xy)
    nn = tree.query(xy, k=2)[0][:, 1]
    candidates = []
    for direction in (1, -1):
        for rot in range(4):
            order = np.roll(corners[::direction], rot)
            assign = _assign(true, xy, tree, nn, fit_homography(true[grid_corners], xy[order]))
            if assign is None:
                continue
            candidates.append((_corner_error(true, xy, assign, rows, cols), assign))
    if not candidates:
        raise GridOrderError(
            "the blobs do not form a regular grid (no one-to-one assignment); check that "
            "only the plate's markers are in view and that the grid size is right"
        )
    candidates.sort(key=lambda c: c[0])
    best_err, best = candidates[0]
    other = [e for e, a in candidates[1:] if not np.array_equal(a, best)]
    if best_err > 0.12:
        raise GridOrderError(
            f"the grid's orientation marker was not found (worst corner misfit "
            f"{best_err:.2f} of the spacing); check --grid and that marker {cols - 1} (last "
            "of the first row) is offset along its row"
        )
    if other and other[0] < 2.0 * best_err:
        raise GridOrderError(
            f"the grid's orientation is ambiguous (corner misfits {best_err:.3f} and "
            f"{other[0]:.3f} of the spacing); record the plate closer or less oblique"
        )
    marker = np.empty(M, np.int64)
    marker[best] = np.arange(M)
    return marker


def _assign(true, xy, tree, nn, H):
    """Blob index ``(M,)`` of each marker, or None when no one-to-one assignment fits."""
    pred = apply_homography(H, true)
    for _ in range(3):
        dist, idx = tree.query(pred)
        if len(np.unique(idx)) != len(idx) or np.any(dist > 0.5 * nn[idx]):
            return None
        model = _Model(true, xy[idx])
        new = model(true)
        if np.allclose(new, pred, atol=1e-6):
            break
        pred = new
    return idx


def _corner_error(true, xy, assign, rows, cols):
    """Worst misfit of the 4 corner markers from their 3 × 3 neighbourhoods (in spacings)."""
    worst = 0.0
    for r0, c0 in ((0, 0), (0, cols - 1), (rows - 1, cols - 1), (rows - 1, 0)):
        rs = range(r0, r0 + 3) if r0 == 0 else range(r0 - 2, r0 + 1)
        cs = range(c0, c0 + 3) if c0 == 0 else range(c0 - 2, c0 + 1)
        nb = [r * cols + c for r in rs for c in cs if (r, c) != (r0, c0)]
        corner = r0 * cols + c0
        H = fit_homography(true[nb], xy[assign[nb]])
        pred = apply_homography(H, true[[corner]])[0]
        local = np.linalg.norm(apply_homography(H, true[[corner]] + [[1.0, 0.0]])[0] - pred)
        local = min(local, np.linalg.norm(apply_homography(H, true[[corner]] + [[0.0, 1.0]])[0]
                                          - pred))
        worst = max(worst, np.linalg.norm(xy[assign[corner]] - pred) / max(local, 1e-12))
    return worst
