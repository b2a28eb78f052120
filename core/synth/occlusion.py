"""Geometric self-occlusion of the figure's markers by its own body.

The occluding body is the figure's segments as tapered capsules: segment ``s`` runs from
its head to its tail (in the current pose), with radius interpolated linearly from
``radius[0]`` at the head to ``radius[1]`` at the tail and a sphere of that radius at each
end. A camera sees a marker when the segment from the camera's centre to the marker comes
no closer to any capsule's axis than the capsule's radius there, ignoring the last
``clearance`` metres before the marker (the marker sits on the skin; rays leaving it
tangentially graze its own segment).
"""

from __future__ import annotations

import numpy as np

__all__ = ["capsules", "visible"]


def capsules(figure, transforms) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World capsule axes of every segment in every frame.

    Parameters
    ----------
    figure : core.rig.figure.Figure
    transforms : (F, S, 4, 4)
        Segment world transforms (Blender bone frames: local Y runs head → tail).

    Returns
    -------
    heads, tails : (F, S, 3)
    radii : (S, 2)
        Radius at head and tail.
    """
    lengths = np.array([s.length for s in figure.segments])
    heads = transforms[:, :, :3, 3]
    tails = heads + transforms[:, :, :3, 1] * lengths[None, :, None]
    radii = np.array([s.radius for s in figure.segments], dtype=np.float64)
    return heads, tails, radii


def visible(figure, transforms, markers, centers, *, clearance: float = 0.03) -> np.ndarray:
    """Which camera sees which marker in which frame.

    Parameters
    ----------
    figure : core.rig.figure.Figure
    transforms : (F, S, 4, 4)
    markers : (F, M, 3)
        Marker world positions.
    centers : (C, 3)
        Camera projection centres.
    clearance : float
        Length of line of sight next to the marker that is not tested (metres).

    Returns
    -------
    (F, C, M) bool
    """
    heads, tails, radii = capsules(figure, transforms)
    f, m = markers.shape[:2]
    out = np.ones((f, len(centers), m), dtype=bool)
    axis = tails - heads  # (F, S, 3)
    for c, centre in enumerate(np.asarray(centers, dtype=np.float64)):
        d = markers - centre  # (F, M, 3) camera -> marker
        dist = np.linalg.norm(d, axis=2, keepdims=True)
        end = centre + d * np.maximum(1.0 - clearance / dist, 0.0)  # stop short of the marker
        seg = end - centre
        # closest points between the line of sight [centre, end] and each capsule axis
        p, q = _closest_params(centre, seg, heads, axis)
        gap = (centre + p[..., None] * seg[:, :, None, :]) - (
            heads[:, None] + q[..., None] * axis[:, None]
        )  # (F, M, S, 3)
        r = radii[None, None, :, 0] + q * (radii[None, None, :, 1] - radii[None, None, :, 0])
        blocked = np.einsum("fmsk,fmsk->fms", gap, gap) < r * r
        out[:, c] = ~blocked.any(axis=2)
    return out


def _closest_params(origin, seg, heads, axis):
    """Parameters in [0, 1] of the closest points of segments ``origin + p·seg`` (F, M)
    and ``heads + q·axis`` (F, S); returns ``p, q`` of shape (F, M, S)."""
    u = seg[:, :, None, :]  # (F, M, 1, 3)
    v = axis[:, None, :, :]  # (F, 1, S, 3)
    w = origin - heads[:, None, :, :]  # (F, 1, S, 3)
    a = np.einsum("fmsk,fmsk->fms", u, u)
    b = np.einsum("fmsk,fmsk->fms", u, v)
    cc = np.einsum("fmsk,fmsk->fms", v, v)
    d = np.einsum("fmsk,fmsk->fms", u, w)
    e = np.einsum("fmsk,fmsk->fms", v, w)
    denom = a * cc - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        p = np.where(denom > 1e-12, (b * e - cc * d) / denom, 0.0)
    p = np.clip(p, 0.0, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.clip(np.where(cc > 1e-12, (b * p + e) / cc, 0.0), 0.0, 1.0)
        p = np.clip(np.where(a > 1e-12, (b * q - d) / a, 0.0), 0.0, 1.0)
    return p, q
