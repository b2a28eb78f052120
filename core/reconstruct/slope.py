"""Matching by classification of epipolar line slopes (paper section 5.3, fig. 7).

All epipolar lines of camera ``i`` with respect to camera ``j`` pass through the virtual
image ``x_{j in i}`` of camera ``j``'s projection centre — the epipole
``ẽ_ij = K_i (R_i C_j + t_i)``, computed in advance from the calibration (generally
outside the image). The line through a marker image ``x_i`` and ``x_{j in i}`` is
classified by its slope, here as the orientation ``ψ_i ∈ [0, π)`` of its normal (a slope
without the infinity of vertical lines). Lines of the two pencils correspond by a 1-D
projective map, ``(cos ψ_j, sin ψ_j) ∝ H_ij (cos ψ_i, sin ψ_i)``, which is estimated in
advance per camera pair from the calibration (the images of sampled epipolar planes in
both cameras, linear least squares); classification values of camera ``i`` are converted
with it and matched against those of camera ``j`` after a sort, ``O(n log n)``.

Working space: undistorted pixels. Tolerance: ``gate_px / |x − x_{j in i}|`` in each image
(the angular threshold depends on the distance to the epipole, the limitation noted in
section 5.4); the method fails where the epipole is at infinity (parallel optical axes).
"""

from __future__ import annotations

import numpy as np

from .geometry import candidates_in_window

__all__ = ["epipoles", "pencil_maps", "match_slope"]

#: Largest angular window (rad), for images very close to the epipole.
MAX_WINDOW = 0.05
_PAIR_SPACING = 8.0


def epipoles(prepared) -> np.ndarray:
    """Homogeneous epipoles ``(P, 2, 3)``: ``[p, 0]`` = image of ``C_j`` in camera ``i``,
    ``[p, 1]`` = image of ``C_i`` in camera ``j`` (undistorted pixels, unit norm)."""
    i, j = prepared.pairs.T
    in_i = np.einsum("pab,pb->pa", prepared.K[i],
                     np.einsum("pab,pb->pa", prepared.R[i], prepared.centers[j]) + prepared.t[i])
    in_j = np.einsum("pab,pb->pa", prepared.K[j],
                     np.einsum("pab,pb->pa", prepared.R[j], prepared.centers[i]) + prepared.t[j])
    e = np.stack([in_i, in_j], axis=1)
    return e / np.linalg.norm(e, axis=-1, keepdims=True)


def _pencil_normals(points_h, e):
    """Unit normals ``(…, 2)`` of the lines through homogeneous points and the epipole."""
    line = np.cross(points_h, e)
    n = line[..., :2]
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def pencil_maps(prepared, n_planes: int = 24) -> np.ndarray:
    """The slope conversion ``H`` ``(P, 2, 2)`` from camera ``i``'s pencil to ``j``'s.

    Sampled epipolar planes through the baseline at ``n_planes`` angles are imaged in both
    cameras (pinhole, undistorted pixels); ``H`` solves ``n_j × (H n_i) = 0`` in the least
    squares sense (SVD), ``n`` the unit normals of the image lines.
    """
    cached = prepared.cache.get("pencil_maps")
    if cached is not None:
        return cached
    e = epipoles(prepared)
    mid = 0.5 * (prepared.centers[prepared.pairs[:, 0]] + prepared.centers[prepared.pairs[:, 1]])
    phi = np.linspace(0.0, np.pi, n_planes, endpoint=False)
    H = np.full((len(prepared.pairs), 2, 2), np.nan)
    for p, (i, j) in enumerate(prepared.pairs):
        if not np.all(_finite_epipole(e[p])):
            continue  # parallel image planes: the pencil is a set of parallel lines
        X = mid[p] + np.outer(np.cos(phi), prepared.e1[p]) + np.outer(np.sin(phi), prepared.e2[p])
        img = []
        for c in (i, j):
            x = (X @ prepared.R[c].T + prepared.t[c]) @ prepared.K[c].T
            img.append(x)
        ni = _pencil_normals(img[0], e[p, 0])
        nj = _pencil_normals(img[1], e[p, 1])
        # n_j × (H n_i) = 0:  nj0 (h10 ni0 + h11 ni1) − nj1 (h00 ni0 + h01 ni1) = 0
        A = np.column_stack([-nj[:, 1] * ni[:, 0], -nj[:, 1] * ni[:, 1],
                             nj[:, 0] * ni[:, 0], nj[:, 0] * ni[:, 1]])
        H[p] = np.linalg.svd(A)[2][-1].reshape(2, 2)
    prepared.cache["pencil_maps"] = H
    return H


def _finite_epipole(e, far_px: float = 1e6):
    """Whether homogeneous epipoles ``(…, 3)`` lie within ``far_px`` of the origin."""
    return np.abs(e[..., 2]) * far_px > np.linalg.norm(e[..., :2], axis=-1)


def _orientation(n):
    """Line orientation ``ψ ∈ [0, π)`` of normals ``(…, 2)``."""
    return np.mod(np.arctan2(n[..., 1], n[..., 0]), np.pi)


def match_slope(prepared, frame, *, gate_px: float, pairs=None, **_options) -> np.ndarray:
    """Candidate pairs of all camera pairs by (converted) epipolar line slope.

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
    """
    C = len(prepared)
    H = pencil_maps(prepared)
    e = prepared.cache.get("epipoles")
    if e is None:
        e = prepared.cache["epipoles"] = epipoles(prepared)
    sel = np.arange(len(prepared.pairs)) if pairs is None else np.asarray(pairs)
    px = frame.undistorted_pixels(prepared)
    hom = np.column_stack([px, np.ones(len(px))])
    usable = np.isfinite(H[sel]).all(axis=(1, 2))
    if not usable.all():
        names = prepared.cameras.names
        frame.notes.append("slope matcher: skipped camera pairs with parallel image planes "
                           "(epipole at infinity; use the plane matcher): " + ", ".join(
                               f"{names[prepared.pairs[p][0]]}-{names[prepared.pairs[p][1]]}"
                               for p in sel[~usable]))
        sel = sel[usable]
    keys_a, keys_b, idx_a, idx_b, tol_a, tol_b, pair_a, pair_b = ([] for _ in range(8))
    for q, p in enumerate(sel):
        i, j = prepared.pairs[p]
        si = slice(frame.offsets[i], frame.offsets[i + 1])
        sj = slice(frame.offsets[j], frame.offsets[j + 1])
        for side, s, Hm in ((0, si, H[p]), (1, sj, None)):
            n = _pencil_normals(hom[s], e[p, side])
            if Hm is not None:  # convert camera i's slopes into camera j's pencil
                n = n @ Hm.T
                n /= np.linalg.norm(n, axis=-1, keepdims=True)
            ew = e[p, side]
            with np.errstate(invalid="ignore", divide="ignore"):
                dist = np.hypot(px[s, 0] * ew[2] - ew[0], px[s, 1] * ew[2] - ew[1]) / abs(ew[2])
            psi = _orientation(n)
            tol = np.minimum(gate_px / dist, MAX_WINDOW)
            if side == 0:
                # the band in image i maps to a band in j scaled by the map's derivative
                tol = tol * _map_gain(Hm, psi)
            key = psi + _PAIR_SPACING * q
            (keys_a if side == 0 else keys_b).append(key)
            (idx_a if side == 0 else idx_b).append(np.arange(s.start, s.stop))
            (tol_a if side == 0 else tol_b).append(np.nan_to_num(tol, nan=0.0))
            (pair_a if side == 0 else pair_b).append(np.full(s.stop - s.start, p))
    if not keys_a:
        return np.zeros((0, C), np.int64)
    ka, kb = np.concatenate(keys_a), np.concatenate(keys_b)
    ia_all, ib_all = np.concatenate(idx_a), np.concatenate(idx_b)
    ta, tb = np.concatenate(tol_a), np.concatenate(tol_b)
    pa = np.concatenate(pair_a)
    window = float(max(ta.max(initial=0.0), tb.max(initial=0.0)))
    # orientation wraps at 0/π
    psi_b = np.mod(kb, _PAIR_SPACING)
    hi, lo = psi_b > np.pi - 2 * window, psi_b < 2 * window
    kb_ext = np.concatenate([kb, kb[hi] - np.pi, kb[lo] + np.pi])
    src = np.concatenate([np.arange(len(kb)), np.flatnonzero(hi), np.flatnonzero(lo)])
    a, b = candidates_in_window(ka, kb_ext, window)
    gap = np.abs(ka[a] - kb_ext[b])
    b = src[b]
    ok = gap <= np.minimum(ta[a], tb[b])
    a, b = a[ok], b[ok]
    rows = np.full((len(a), C), -1, dtype=np.int64)
    pairs_ab = prepared.pairs[pa[a]]
    rows[np.arange(len(a)), pairs_ab[:, 0]] = ia_all[a]
    rows[np.arange(len(a)), pairs_ab[:, 1]] = ib_all[b]
    return rows


def _map_gain(Hm, psi_j):
    """``dψ_j/dψ_i`` of the pencil map at the converted orientations ``psi_j``."""
    # ψ_i = map⁻¹(ψ_j); for n_j ∝ H n_i, dψ_j/dψ_i = det H / |H n_i|² (n_i unit)
    Hinv = np.linalg.inv(Hm)
    nj = np.column_stack([np.cos(psi_j), np.sin(psi_j)])
    ni = nj @ Hinv.T
    ni /= np.linalg.norm(ni, axis=1, keepdims=True)
    return np.abs(np.linalg.det(Hm)) / np.sum((ni @ Hm.T) ** 2, axis=1)
