"""Matching by classification of epipolar plane angles (paper section 5.4).

For cameras ``i, j`` with centres ``C_i, C_j`` let ``b = (C_j − C_i)/|C_j − C_i|`` and
``e1, e2`` a fixed orthonormal pair perpendicular to ``b`` (precomputed per pair in
:class:`~core.reconstruct.matching.PreparedCameras`). An observation ray ``v`` from either camera lies
in the epipolar plane with normal ``n = b × v``, whose angle

    θ = atan2(n · e2, n · e1) = atan2(v · (e2 × b), v · (e1 × b))

is the same for both images of one marker. Sorting the angles of camera ``j`` and looking
up those of camera ``i`` with :func:`numpy.searchsorted` matches a pair in
``O(n log n)``; the equations are symmetric in ``i`` and ``j``, need no conversion between
cameras and do not care whether the optical axes are parallel.

Tolerance: a pixel offset ``δ`` across the epipolar line turns the plane by
``δ / (f sin α)``, where ``α`` is the angle between the ray and the baseline. A pair is a
candidate when ``|θ_i − θ_j|`` is below that angle for ``gate_px`` in *both* images, i.e.
both points lie in each other's epipolar band of half-width ``gate_px``. All camera pairs
are classified in one sort (the pair number is added to the angles as an offset).
"""

from __future__ import annotations

import numpy as np

from .geometry import candidates_in_window

__all__ = ["plane_angles", "match_plane"]

#: Largest angular window (rad): rays within ~3° of the baseline carry no plane information.
MAX_WINDOW = 0.05
#: Spacing of the pair offsets added to the angles (must exceed 2π plus two windows).
_PAIR_SPACING = 8.0


def plane_angles(prepared, frame, gate_px: float, pairs=None):
    """Epipolar plane angle and its tolerance of every ray for every camera pair.

    Returns
    -------
    theta : (P, N) float64
        ``θ`` of ray ``n`` for pair ``p`` (meaningful where camera of ``n`` is in ``p``), for
        ``pairs`` (indices into ``prepared.pairs``; default all).
    tol : (P, N) float64
        Angle matching ``gate_px`` in the ray's own image, capped at :data:`MAX_WINDOW`.
    """
    sel = slice(None) if pairs is None else pairs
    axes = prepared.cache.get("plane_axes")
    if axes is None:  # n · e = v · (e × b): one matrix product gives both components
        axes = prepared.cache["plane_axes"] = np.stack(
            [np.cross(prepared.e1, prepared.baseline), np.cross(prepared.e2, prepared.baseline),
             prepared.baseline], axis=1)  # (P, 3, 3)
    A = axes[sel]
    v = frame.rays
    proj = A.reshape(-1, 3) @ v.T  # (3P, N)
    proj = proj.reshape(len(A), 3, -1)
    theta = np.arctan2(proj[:, 1], proj[:, 0])
    cos_ab = proj[:, 2]
    sin_ab = np.sqrt(np.maximum(1.0 - cos_ab * cos_ab, 1e-12))
    tol = np.minimum(gate_px / (prepared.focal[frame.camera] * sin_ab), MAX_WINDOW)
    return theta, tol


def match_plane(prepared, frame, *, gate_px: float, pairs=None, **_options) -> np.ndarray:
    """Candidate pairs of all camera pairs by epipolar plane angle.

    Parameters
    ----------
    prepared : PreparedCameras
    frame : FrameObservations
    gate_px : float
        Half-width of the epipolar band (px) in both images.
    pairs : (Q,) int, optional
        Camera pairs to match (indices into ``prepared.pairs``); default all.

    Returns
    -------
    (K, C) int64
        One row per candidate pair, global point indices in the two cameras, −1 elsewhere.
    """
    C = len(prepared)
    theta, tol = plane_angles(prepared, frame, gate_px, pairs)
    pairs = prepared.pairs if pairs is None else prepared.pairs[pairs]
    side_a = frame.camera[None, :] == pairs[:, :1]  # (P, N)
    side_b = frame.camera[None, :] == pairs[:, 1:]
    pa, na = np.nonzero(side_a)
    pb, nb = np.nonzero(side_b)
    key_a = theta[pa, na] + _PAIR_SPACING * pa
    key_b = theta[pb, nb] + _PAIR_SPACING * pb
    window = float(max(tol[pa, na].max(initial=0.0), tol[pb, nb].max(initial=0.0)))
    # the angle wraps at ±π: repeat camera j's rays near the ends on the other side
    th_b = theta[pb, nb]
    wrap_hi = th_b > np.pi - 2 * window
    wrap_lo = th_b < -np.pi + 2 * window
    key_b = np.concatenate([key_b, key_b[wrap_hi] - 2 * np.pi, key_b[wrap_lo] + 2 * np.pi])
    src_b = np.concatenate([np.arange(len(nb)), np.flatnonzero(wrap_hi), np.flatnonzero(wrap_lo)])
    ia, ib = candidates_in_window(key_a, key_b, window)
    ib = src_b[ib]
    gap = np.abs(theta[pa[ia], na[ia]] - th_b[ib])
    gap = np.minimum(gap, 2 * np.pi - gap)
    ok = gap <= np.minimum(tol[pa[ia], na[ia]], tol[pb[ib], nb[ib]])
    ia, ib = ia[ok], ib[ok]
    rows = np.full((len(ia), C), -1, dtype=np.int64)
    p = pa[ia]
    rows[np.arange(len(ia)), pairs[p, 0]] = na[ia]
    rows[np.arange(len(ia)), pairs[p, 1]] = nb[ib]
    return rows
