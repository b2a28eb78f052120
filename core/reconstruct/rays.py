"""Inverse ray tracing in observation space (paper section 5.1, fig. 5).

Every pair of observation rays from two cameras is tested: the marker is assumed at the
midpoint of their shortest common perpendicular, and the pair is a candidate when that
perpendicular is shorter than ``tolerance_mm`` and the midpoint lies in front of both
cameras. For rays ``C_i + s u`` and ``C_j + t w`` with ``d = C_j − C_i``::

    n = u × w,   distance = |d · n| / |n|,
    s = ((d · u) − (u · w)(d · w)) / (1 − (u · w)²),   t = ((u · w)(d · u) − (d · w)) / (1 − (u · w)²)

Two cameras seeing two markers that are (nearly) coplanar with their projection centres
give four such intersections, two of them ghosts (fig. 5); the confirmation by the other
cameras in :func:`core.reconstruct.matching.resolve` tells them apart. The search is exhaustive,
``O(n²)`` per camera pair, as in the paper.
"""

from __future__ import annotations

import numpy as np

__all__ = ["match_rays", "ray_distances"]


def ray_distances(ci, u, cj, w):
    """Shortest distance ``(Ni, Nj)`` between rays ``ci + s u`` and ``cj + t w`` and the
    ray parameters ``s, t`` ``(Ni, Nj)`` of the common perpendicular's feet.

    Parameters
    ----------
    ci, cj : (3,)
        Ray origins.
    u : (Ni, 3), w : (Nj, 3)
        Unit directions.
    """
    d = cj - ci
    a = u @ w.T
    du = (u @ d)[:, None]
    dw = (w @ d)[None, :]
    den = 1.0 - a * a
    with np.errstate(invalid="ignore", divide="ignore"):
        s = (du - a * dw) / den
        t = (a * du - dw) / den
    # |d − s u + t w| is the length of the perpendicular (exact, also for near-parallel rays)
    gap = d[None, None, :] + t[..., None] * w[None, :, :] - s[..., None] * u[:, None, :]
    return np.linalg.norm(gap, axis=-1), s, t


def match_rays(prepared, frame, *, gate_px: float, tolerance_mm: float = 5.0, pairs=None,
               **_options) -> np.ndarray:
    """Candidate pairs whose rays pass within ``tolerance_mm`` of each other.

    Parameters
    ----------
    prepared : PreparedCameras
    frame : FrameObservations
    gate_px : float
        Unused here (the common stage gates in pixels).
    tolerance_mm : float
        Largest shortest distance between the two rays (millimetres).
    pairs : (Q,) int, optional
        Camera pairs to search (indices into ``prepared.pairs``); default all.

    Returns
    -------
    (K, C) int64
    """
    C = len(prepared)
    tol = tolerance_mm / 1000.0
    sel = np.arange(len(prepared.pairs)) if pairs is None else np.asarray(pairs)
    off = frame.offsets
    out = []
    for p in sel:
        i, j = prepared.pairs[p]
        if off[i] == off[i + 1] or off[j] == off[j + 1]:
            continue
        u = frame.rays[off[i]:off[i + 1]]
        w = frame.rays[off[j]:off[j + 1]]
        dist, s, t = ray_distances(prepared.centers[i], u, prepared.centers[j], w)
        a, b = np.nonzero((dist <= tol) & (s > 0) & (t > 0))
        rows = np.full((len(a), C), -1, dtype=np.int64)
        rows[:, i] = off[i] + a
        rows[:, j] = off[j] + b
        out.append(rows)
    return np.concatenate(out) if out else np.zeros((0, C), np.int64)
