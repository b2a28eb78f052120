"""Rigid geometry of a marker set's segments: the Kabsch fit of nominal marker positions onto
measured ones, the segments that can be fitted, and the joints between them on a figure
(used by the labeller, :mod:`core.track.labelling`, and the gap filler, :mod:`core.track.gaps`).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

__all__ = ["rigid_fit", "segment_groups", "joint_links"]


def rigid_fit(local, world, weights=None):
    """Least-squares rigid transform (Kabsch) taking ``local`` points onto ``world`` points.

    Parameters
    ----------
    local, world : (..., K, 3) array_like
        Corresponding points; leading dimensions are a batch.
    weights : (..., K) array_like, optional
        Non-negative weights (0 drops a point, e.g. a missing marker). NaN points must have
        weight 0; they are ignored.

    Returns
    -------
    R : (..., 3, 3) float64
        Proper rotation (det +1).
    t : (..., 3) float64
        Translation, ``world ≈ R @ local + t``.
    rms : (...,) float64
        Weighted RMS distance of the fit (metres).

    Notes
    -----
    With centroids ``a``, ``b`` and ``H = Σ w (l - a)(x - b)ᵀ = U S Vᵀ``,
    ``R = V diag(1, 1, det(V Uᵀ)) Uᵀ`` (Kabsch 1976, Umeyama 1991), ``t = b - R a``. At least
    three non-collinear points with weight are needed for a unique rotation.
    """
    local = np.asarray(local, dtype=np.float64)
    world = np.asarray(world, dtype=np.float64)
    if local.shape != world.shape or local.shape[-1] != 3 or local.ndim < 2:
        raise InputError(f"local and world must both be (..., K, 3); got shapes {local.shape} "
                         f"and {world.shape}")
    if weights is None and local.ndim == 2 and np.isfinite(local).all() \
            and np.isfinite(world).all():
        return _fit_one(local, world)
    w = np.ones(local.shape[:-1]) if weights is None else np.asarray(weights, np.float64)
    w = np.where(np.isfinite(world).all(-1) & np.isfinite(local).all(-1), w, 0.0)
    lz, wz = np.nan_to_num(local), np.nan_to_num(world)
    total = np.maximum(w.sum(-1, keepdims=True), 1e-300)
    a = (w[..., None] * lz).sum(-2) / total
    b = (w[..., None] * wz).sum(-2) / total
    h = np.einsum("...k,...ki,...kj->...ij", w, lz - a[..., None, :], wz - b[..., None, :])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.swapaxes(-1, -2) @ u.swapaxes(-1, -2)))
    d = np.where(d == 0, 1.0, d)
    fix = np.ones(h.shape[:-2] + (3,))
    fix[..., 2] = d
    r = vt.swapaxes(-1, -2) @ (fix[..., :, None] * u.swapaxes(-1, -2))
    t = b - np.einsum("...ij,...j->...i", r, a)
    fitted = np.einsum("...ij,...kj->...ki", r, lz) + t[..., None, :]
    err = ((fitted - wz) ** 2).sum(-1)
    rms = np.sqrt((w * err).sum(-1) / total[..., 0])
    return r, t, rms


def _fit_one(local, world):
    """:func:`rigid_fit` of one set of finite, equally weighted points (the labeller's case,
    a few markers per call): the same arithmetic without the batch and weight machinery."""
    a, b = local.mean(axis=0), world.mean(axis=0)
    u, _, vt = np.linalg.svd((local - a).T @ (world - b))
    r = vt.T @ u.T
    if np.linalg.det(r) < 0:
        vt[2] = -vt[2]
        r = vt.T @ u.T
    t = b - r @ a
    err = ((local @ r.T + t - world) ** 2).sum(axis=1)
    return r, t, np.sqrt(err.mean())


def segment_groups(markerset) -> list[tuple[str, np.ndarray]]:
    """Segments whose markers can be fitted rigidly: ``(name, marker indices)`` for every
    segment with at least three markers, all with nominal positions."""
    groups = []
    for seg in markerset.segments:
        idx = markerset.markers_of(seg)
        if len(idx) >= 3 and np.isfinite(markerset.positions[idx]).all():
            groups.append((seg, idx))
    return groups


def joint_links(markerset, figure, groups=None) -> dict:
    """Joints between the rigid groups of a marker set on a figure.

    Returns, per group index of ``groups`` (default :func:`segment_groups`), a list of
    ``(other group, point in own frame, point in other's frame, distance)``, the points in
    the segments' rest frames (those of the nominal positions).

    Two groups joined directly or through ``fixed`` segments share the joint point
    (distance 0); through one moving marker-less segment (e.g. the neck) the two joint
    points are that segment's length apart.
    """
    groups = segment_groups(markerset) if groups is None else groups
    links = {g: [] for g in range(len(groups))}
    if figure is None:
        return links
    group_of = {name: g for g, (name, _) in enumerate(groups)}
    parent_of = dict(zip(markerset.segments, markerset.parents, strict=True))
    mode_of = dict(zip(markerset.segments, markerset.solve, strict=True))
    for h, (name, _) in enumerate(groups):
        point = figure.offsets[figure.index(name)][:3, 3].copy()  # in the parent's frame
        length, seg = 0.0, parent_of[name]
        while seg is not None and seg not in group_of:
            offset = figure.offsets[figure.index(seg)]
            if mode_of[seg] == "fixed":
                point = offset[:3, :3] @ point + offset[:3, 3]
            elif length == 0.0:
                length, point = float(np.linalg.norm(point)), offset[:3, 3].copy()
            else:
                seg = None
                break
            seg = parent_of[seg]
        if seg is None:
            continue
        g = group_of[seg]
        links[g].append((h, point, np.zeros(3), length))
        links[h].append((g, np.zeros(3), point, length))
    return links
