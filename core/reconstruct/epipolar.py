"""Matching by search along epipolar lines (paper section 5.2, fig. 6).

For a marker image ``x_i`` in camera ``i`` its epipolar line in camera ``j`` is
``l = F_ji x̃_i`` (undistorted pixels, homogeneous), with the fundamental matrix
``F_ji = K_j⁻ᵀ [t_ji]× R_ji K_i⁻¹``, ``R_ji = R_j R_iᵀ``, ``t_ji = t_j − R_ji t_i``.
The corresponding image is searched in a band of ``gate_px`` on both sides of it (and,
symmetrically, ``x_i`` must lie in the band around the epipolar line of ``x_j``):
``O(n²)`` per camera pair.

To abate ghosts a third camera ``k`` is used: the epipolar lines of ``x_i`` and ``x_j`` in
image ``k`` intersect at ``x_k ≈ l_ki × l_kj``; an image within ``gate_px`` of that point
joins the candidate (wherever the two lines cross at more than ``min_angle_deg``).
"""

from __future__ import annotations

import numpy as np

from .geometry import points_within

__all__ = ["fundamental_matrices", "match_epipolar"]


def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def fundamental_matrices(prepared) -> np.ndarray:
    """``F[j, i]`` ``(C, C, 3, 3)`` with ``x̃_jᵀ F[j, i] x̃_i = 0`` in undistorted pixels."""
    cached = prepared.cache.get("fundamental")
    if cached is not None:
        return cached
    C = len(prepared)
    F = np.zeros((C, C, 3, 3))
    Kinv = np.linalg.inv(prepared.K)
    for i in range(C):
        for j in range(C):
            if i == j:
                continue
            R = prepared.R[j] @ prepared.R[i].T
            t = prepared.t[j] - R @ prepared.t[i]
            F[j, i] = Kinv[j].T @ _skew(t) @ R @ Kinv[i]
    prepared.cache["fundamental"] = F
    return F


def _line_distance(lines, pts):
    """Distance ``(A, B)`` of points ``pts (B, 2)`` to lines ``lines (A, 3)``."""
    num = lines[:, :1] * pts[None, :, 0] + lines[:, 1:2] * pts[None, :, 1] + lines[:, 2:]
    return np.abs(num) / np.hypot(lines[:, 0], lines[:, 1])[:, None]


def match_epipolar(prepared, frame, *, gate_px: float, min_angle_deg: float = 10.0,
                   pairs=None, **_options) -> np.ndarray:
    """Candidates in the epipolar bands of every camera pair, extended by third cameras.

    Parameters
    ----------
    prepared : PreparedCameras
    frame : FrameObservations
    gate_px : float
        Half-width of the band (px), in both images; also the third-camera radius.
    min_angle_deg : float
        Third-camera lines crossing at a smaller angle are not intersected.
    pairs : (Q,) int, optional
        Camera pairs to search (indices into ``prepared.pairs``); default all.

    Returns
    -------
    (K, C) int64
    """
    C = len(prepared)
    F = fundamental_matrices(prepared)
    px = frame.undistorted_pixels(prepared)
    hom = np.column_stack([px, np.ones(len(px))])
    off = frame.offsets
    sel = np.arange(len(prepared.pairs)) if pairs is None else np.asarray(pairs)
    found = []
    for p in sel:
        i, j = prepared.pairs[p]
        if off[i] == off[i + 1] or off[j] == off[j + 1]:
            continue
        si, sj = slice(off[i], off[i + 1]), slice(off[j], off[j + 1])
        d_in_j = _line_distance(hom[si] @ F[j, i].T, px[sj])        # (Ni, Nj)
        d_in_i = _line_distance(hom[sj] @ F[i, j].T, px[si]).T      # (Ni, Nj)
        a, b = np.nonzero((d_in_j <= gate_px) & (d_in_i <= gate_px))
        rows = np.full((len(a), C), -1, dtype=np.int64)
        rows[:, i] = off[i] + a
        rows[:, j] = off[j] + b
        found.append(rows)
    if not found:
        return np.zeros((0, C), np.int64)
    rows = np.concatenate(found)
    if C < 3 or len(rows) == 0:
        return rows
    # third cameras: intersect the two epipolar lines in every other image
    K = len(rows)
    cam_a = np.argmax(rows >= 0, axis=1)
    cam_b = C - 1 - np.argmax((rows >= 0)[:, ::-1], axis=1)
    ia, ib = rows[np.arange(K), cam_a], rows[np.arange(K), cam_b]
    la = np.einsum("kcij,kj->kci", F[:, cam_a].transpose(1, 0, 2, 3), hom[ia])   # (K, C, 3)
    lb = np.einsum("kcij,kj->kci", F[:, cam_b].transpose(1, 0, 2, 3), hom[ib])
    x = np.cross(la, lb)
    na = np.hypot(la[..., 0], la[..., 1])
    nb = np.hypot(lb[..., 0], lb[..., 1])
    sin = np.abs(la[..., 0] * lb[..., 1] - la[..., 1] * lb[..., 0]) / (na * nb + 1e-300)
    with np.errstate(invalid="ignore", divide="ignore"):
        xk = x[..., :2] / x[..., 2:]
    other = rows < 0
    usable = other & (sin > np.sin(np.deg2rad(min_angle_deg))) & np.isfinite(xk).all(axis=-1)
    # search among the undistorted points of camera k (points_within works on frame.uv)
    probe = _UndistortedView(frame, px)
    hit = points_within(probe, np.broadcast_to(np.arange(C), rows.shape)[usable], xk[usable],
                        gate_px)
    out = rows.copy()
    out[usable] = hit
    return out


class _UndistortedView:
    """A frame whose ``uv`` are the undistorted pixels (for :func:`points_within`)."""

    def __init__(self, frame, px):
        self.uv = px
        self.camera = frame.camera

    def __len__(self):
        return len(self.uv)
