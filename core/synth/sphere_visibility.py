"""Which marker spheres a camera sees whole: probe rays against a rendered scene's occluders.

A marker (sphere of radius ``r`` at ``X``) seen from the camera centre ``C`` is probed by rays
from ``C`` to points on its visible cap: the centre of the cap and rings at 0.5, 0.85 and 1.0
of the way to the outline (the tangent circle, centre ``C + (X − C)(1 − r²/d²)``, radius
``r √(1 − r²/d²)``, ``d = |X − C|``). A probe is hidden when any occluder meets the segment
from ``C`` to its point. Occluders (``core.synth.scene.ObjectMotion.parts`` and the other markers):

* spheres — exact segment–sphere test;
* capsules ``(length, r_head, r_tail)`` along local +Y — a chain of spheres of interpolated
  radius spaced at most a quarter of the smaller radius apart (the scallops between them are
  under 1 % of the radius), which is the union Blender renders (end spheres and a frustum)
  up to that;
* boxes ``(sx, sy, sz)`` centred at the local origin — exact slab test.

Every occluder is grown by ``margin`` (default 1 mm) so that a marker flagged whole is whole.
"""

from __future__ import annotations

import numpy as np

__all__ = ["occluder_geometry", "hidden_fraction"]

_RINGS = ((0.5, 6), (0.85, 10), (1.0, 16))


def occluder_geometry(parts: dict, index: int, *, margin: float = 0.001):
    """Spheres ``(centres (S, 3), radii (S,))`` and boxes ``[(T (4, 4), half sizes (3,)), ...]``
    of the occluders ``parts`` (``ObjectMotion.parts``) at frame ``index`` of their object."""
    centres, radii, boxes = [np.zeros((0, 3))], [np.zeros(0)], []
    for (shape, dims), T in parts.values():
        M = T[index]
        if shape == "capsule":
            length, r0, r1 = dims
            n = max(2, int(np.ceil(length / (0.25 * max(min(r0, r1), 1e-6)))) + 1)
            s = np.linspace(0.0, 1.0, n)
            centres.append(M[:3, 3] + np.outer(s * length, M[:3, 1]))
            radii.append(r0 + (r1 - r0) * s + margin)
        else:
            boxes.append((M, 0.5 * np.asarray(dims, dtype=float) + margin))
    return np.concatenate(centres), np.concatenate(radii), boxes


def _probe_points(C, X, r):
    """Probe points ``(M, K, 3)`` on the visible cap of each sphere."""
    v = X - C
    d = np.linalg.norm(v, axis=1, keepdims=True)
    axis = v / d
    helper = np.where(np.abs(axis[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    w = np.cross(axis, u)
    k2 = (r[:, None] / d) ** 2
    circle_centre = C + v * (1.0 - k2)
    rho = r[:, None] * np.sqrt(1.0 - k2)
    points = [X - axis * r[:, None]]  # the point facing the camera
    for frac, count in _RINGS:
        phi = 2 * np.pi * (np.arange(count) + 0.5 * (frac < 1)) / count
        ring = np.cos(phi)[None, :, None] * u[:, None] + np.sin(phi)[None, :, None] * w[:, None]
        # a point of the cap seen at fraction `frac` of the outline's angular radius
        target = circle_centre[:, None] + frac * rho[:, :, None] * ring
        dirn = target - C
        dirn /= np.linalg.norm(dirn, axis=2, keepdims=True)
        # first intersection of the ray C + t dirn with the sphere (the visible surface)
        b = np.einsum("mkj,mj->mk", dirn, v)
        disc = np.maximum(b * b - (d * d - r[:, None] ** 2), 0.0)
        points.append(C + dirn * (b - np.sqrt(disc))[..., None])
    return np.concatenate([points[0][:, None]] + points[1:], axis=1)


def _segments_hit_spheres(C, P, centres, radii, skip=None):
    """(M, K) bool: the segment C → P[m, k] meets a sphere (other than ``skip[m]``)."""
    D = P - C  # (M, K, 3)
    a = np.einsum("mki,mki->mk", D, D)[..., None]
    oc = C - centres  # (S, 3)
    b = np.einsum("mki,si->mks", D, oc)
    c = np.einsum("si,si->s", oc, oc) - radii**2
    disc = b * b - a * c
    hit = disc > 0
    sq = np.sqrt(np.maximum(disc, 0.0))
    t1, t2 = (-b - sq) / a, (-b + sq) / a
    end = 1.0 - 1e-9
    hit &= (t2 > 1e-9) & (t1 < end)
    if skip is not None:
        hit[np.arange(len(P)), :, skip] = False
    return hit.any(axis=2)


def _segments_hit_box(C, P, T, half):
    R, o = T[:3, :3], T[:3, 3]
    c = R.T @ (C - o)
    D = (P - C) @ R  # local directions (M, K, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_a = (-half - c) / D
        t_b = (half - c) / D
    lo = np.where(np.isnan(t_a), -np.inf, np.minimum(t_a, t_b))
    hi = np.where(np.isnan(t_b), np.inf, np.maximum(t_a, t_b))
    parallel = D == 0
    outside = parallel & (np.abs(c) > half)
    lo = np.where(parallel, -np.inf, lo)
    hi = np.where(parallel, np.inf, hi)
    t_in, t_out = lo.max(axis=2), hi.min(axis=2)
    return (t_in < t_out) & (t_out > 1e-9) & (t_in < 1.0 - 1e-9) & ~outside.any(axis=2)


def hidden_fraction(center, markers, radius, occluders) -> np.ndarray:
    """Fraction ``(M,)`` of each marker's probe rays that something blocks.

    Parameters
    ----------
    center : (3,) array_like
        Camera centre (world).
    markers : (M, 3) array_like
        Marker centres; every other marker is an occluder too.
    radius : float or (M,) array_like
    occluders : tuple
        ``(centres, radii, boxes)`` of :func:`occluder_geometry` (several objects'
        geometries concatenated).

    Returns
    -------
    (M,) float64
        0 for a marker seen whole, 1 for one hidden entirely (or with the camera inside it).
    """
    C = np.asarray(center, dtype=np.float64)
    X = np.asarray(markers, dtype=np.float64).reshape(-1, 3)
    r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (len(X),)).copy()
    if len(X) == 0:
        return np.zeros(0)
    inside = np.linalg.norm(X - C, axis=1) <= r
    P = _probe_points(C, np.where(inside[:, None], X + 2 * r[:, None], X), r)
    centres, radii, boxes = occluders
    blocked = _segments_hit_spheres(C, P, centres, radii) if len(radii) else np.zeros(P.shape[:2], bool)
    blocked |= _segments_hit_spheres(C, P, X, r, skip=np.arange(len(X)))
    for T, half in boxes:
        blocked |= _segments_hit_box(C, P, T, half)
    out = blocked.mean(axis=1)
    out[inside] = 1.0
    return out
