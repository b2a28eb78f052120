"""The nacelle's pose per frame from its markers (step 1 of :mod:`.analysis`).

Points that stay put from one frame to the next are the nacelle's markers
(:func:`static_mask`); every frame's pose ``X = R_f Q + T_f`` is their rigid least-squares
fit to a reference shape ``Q`` (Kabsch), markers off the fit dropped (:func:`nacelle_poses`).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["static_mask", "nacelle_poses"]


def _kabsch(P, Q):
    """``R, T`` minimising ``Σ ‖R Q_i + T − P_i‖²``."""
    pc, qc = P.mean(0), Q.mean(0)
    U, _, Vt = np.linalg.svd((P - pc).T @ (Q - qc))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    return R, pc - R @ qc


def static_mask(frames, tol):
    """Per frame, the points with a point of the previous or next frame within ``tol``
    (m): the markers that stay put (the nacelle's)."""
    trees = [cKDTree(f) if len(f) else None for f in frames]
    out = []
    for i, f in enumerate(frames):
        m = np.zeros(len(f), bool)
        for j in (i - 1, i + 1):
            if 0 <= j < len(frames) and trees[j] is not None and len(f):
                m |= trees[j].query(f, distance_upper_bound=tol)[0] < tol
        out.append(m)
    return out


def _robust_kabsch(P, Q, tol):
    """Kabsch fit of ``P ≈ R Q + T`` dropping the worst point while a residual exceeds
    ``tol`` and more than 3 remain; ``(R, T, kept mask)``, or None when the fit of the
    last 3 still leaves a residual above ``tol``."""
    keep = np.ones(len(P), bool)
    while True:
        R, T = _kabsch(P[keep], Q[keep])
        res = np.linalg.norm(P - (Q @ R.T + T), axis=1)
        worst = np.argmax(np.where(keep, res, -1.0))
        if res[worst] <= tol:
            return R, T, keep
        if keep.sum() <= 3:
            return None
        keep[worst] = False


def nacelle_poses(frames, static, *, match_tol: float = 0.05, fit_tol: float = 0.003):
    """Nacelle poses ``R (F, 3, 3)``, ``T (F, 3)``, ``ok (F,)`` and the reference markers
    ``Q (K, 3)`` from the static points of each frame (``static`` masks).

    Each frame's pose is the least-squares rigid fit of its static points to ``Q`` (Kabsch),
    with points more than ``fit_tol`` (m) off the fit dropped one by one (a marker partly
    hidden or merged with another image is biased, not noisy); frames with fewer than 3
    consistent markers get the pose interpolated from their neighbours (``ok`` False).
    ``Q`` starts as the static points of the frame with the most of them and is then each
    marker's median position in the nacelle frame over the fitted frames, dropped or not
    (one refit: a marker biased in that first frame but not in most is put right).
    """
    F = len(frames)
    counts = np.array([m.sum() for m in static])
    R = np.repeat(np.eye(3)[None], F, axis=0)
    T = np.zeros((F, 3))
    ok = np.zeros(F, bool)
    if counts.max(initial=0) < 3:
        return R, T, ok, np.zeros((0, 3))
    ref = int(np.argmax(counts))
    Q = frames[ref][static[ref]]
    for final in (False, True):
        tree = cKDTree(Q)
        seen = [[] for _ in Q]
        rv = np.zeros((F, 3))
        ok[:] = False
        for f in range(F):
            P = frames[f][static[f]]
            if len(P) < 3:
                continue
            d, k = tree.query(P, distance_upper_bound=match_tol)
            good = np.isfinite(d)
            if good.sum() < 3 or len(np.unique(k[good])) < good.sum():
                continue
            fit = _robust_kabsch(P[good], Q[k[good]], fit_tol)
            if fit is None:
                continue
            R[f], T[f], kept = fit
            ok[f] = True
            for j, x in zip(k[good], P[good], strict=True):  # dropped ones too
                seen[j].append((x - T[f]) @ R[f])
            w = np.array([R[f][2, 1] - R[f][1, 2], R[f][0, 2] - R[f][2, 0],
                          R[f][1, 0] - R[f][0, 1]])
            rv[f] = 0.5 * w  # small rotations: the rotation vector
        if final or not ok.any():
            break
        Q = np.array([np.median(x, axis=0) if x else q for x, q in zip(seen, Q, strict=True)])
    if ok.sum() and not ok.all():
        from .model import rotation_vectors

        idx = np.flatnonzero(ok)
        for k in range(3):
            T[:, k] = np.interp(np.arange(F), idx, T[idx, k])
            rv[:, k] = np.interp(np.arange(F), idx, rv[idx, k])
        R[~ok] = rotation_vectors(rv[~ok])
    return R, T, ok, Q
