"""Batched rotation helpers of the bundle adjustment (Rodrigues vectors, their derivatives)."""

from __future__ import annotations

import numpy as np

__all__ = ["rodrigues_batch", "rot", "drot", "skew", "axis_rvec"]


def rodrigues_batch(r: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(N, 3, 3)`` of Rodrigues vectors ``(N, 3)``.

    ``R = I + A [r]× + B [r]ײ`` with ``A = sin θ / θ``, ``B = (1 − cos θ) / θ²``,
    ``θ = ‖r‖`` (Taylor series below θ = 1e-4, so it is smooth for finite differences).
    """
    r = np.asarray(r, dtype=np.float64).reshape(-1, 3)
    th2 = np.einsum("ij,ij->i", r, r)
    th = np.sqrt(th2)
    small = th < 1e-4
    with np.errstate(invalid="ignore", divide="ignore"):
        A = np.where(small, 1.0 - th2 / 6.0, np.sin(th) / np.where(small, 1.0, th))
        B = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(th)) / np.where(small, 1.0, th2))
    Kx = skew(r)
    return np.eye(3) + A[:, None, None] * Kx + B[:, None, None] * (Kx @ Kx)


def rot(R: np.ndarray, X: np.ndarray) -> np.ndarray:
    """``R_n X_n`` for stacks ``(n, 3, 3)`` and ``(n, 3)``."""
    return np.einsum("nij,nj->ni", R, X)


def drot(R: np.ndarray, X: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``∂(R(ω) X)/∂ω = −R [X]× J_r(ω)`` ``(n, 3, 3)``, ``J_r`` the right Jacobian of SO(3).

    ``J_r(ω) = I − B [ω]× + C [ω]ײ``, ``B = (1 − cos θ)/θ²``, ``C = (θ − sin θ)/θ³``.
    """
    th2 = np.einsum("ij,ij->i", w, w)
    th = np.sqrt(th2)
    small = th < 1e-4
    with np.errstate(invalid="ignore", divide="ignore"):
        B = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(th)) / np.where(small, 1.0, th2))
        C = np.where(small, 1.0 / 6.0 - th2 / 120.0,
                     (th - np.sin(th)) / np.where(small, 1.0, th2 * th))
    W = skew(w)
    Jr = np.eye(3) - B[:, None, None] * W + C[:, None, None] * (W @ W)
    return -R @ skew(X) @ Jr


def skew(v: np.ndarray) -> np.ndarray:
    S = np.zeros((len(v), 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    S[:, 1, 0], S[:, 2, 0], S[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return S


def axis_rvec(d: np.ndarray) -> np.ndarray:
    """Rotation vector with zero x component that turns the x axis into unit ``d``."""
    x = np.array([1.0, 0.0, 0.0])
    axis = np.cross(x, d)
    s = np.linalg.norm(axis)
    ang = np.arctan2(s, float(d @ x))
    if s < 1e-15:
        return np.zeros(3) if d[0] > 0 else np.array([0.0, 0.0, np.pi])
    return axis / s * ang
