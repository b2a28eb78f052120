"""Whole marker images: reject blobs cut by an occluder or merged with a neighbour.

A marker partly hidden behind the body, or whose image touches another's, gives a centre
pulled off the true one by up to a radius, which no centre estimator can undo. Such blobs are
recognised from the image alone by the shape of their grey values. For every connected
component of the pixels above ``low`` (8-connected), with grey values ``v`` as weights:

* the covariance ``C`` of the pixel positions, less ``1/12`` px² per axis (the box pixel's
  own spread); a uniform ellipse of semi-axes ``a ≥ b`` has eigenvalues ``a²/4, b²/4``;
* ``roundness = sqrt(λ_min / λ_max)`` = ``b / a``: 1 for a disk, ~0.5 for a half-hidden one
  or two touching disks;
* ``fill = Σ v / (full · π a b)`` with ``π a b = 4 π sqrt(det C)``: the grey sum against a
  uniformly lit ellipse of the same moments at the full-coverage value ``full``; 1 for a
  whole disk.

A detection is *whole* when its component holds no other detection, ``roundness ≥
min_roundness`` and ``fill`` is within ``fill_range``. The image of a sphere off the optical
axis is an ellipse of axis ratio ~``cos θ`` (θ the angle off the axis), so ``min_roundness``
must stay below that of the views' edges (0.92: about 23° off the axis).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

__all__ = ["blob_shapes", "whole_blobs"]


def blob_shapes(image, xy, *, low: float, full: float) -> dict:
    """Shape figures of the component under each detected centre.

    Parameters
    ----------
    image : (H, W) array_like
        Grey image (raw counts, black background).
    xy : (N, 2) array_like
        Detected centres (pixels, x right, y down, OpenCV convention).
    low : float
        Level (raw counts) above which pixels belong to a component.
    full : float
        Grey value of a fully covered pixel (raw counts).

    Returns
    -------
    dict
        ``roundness``, ``fill`` — ``(N,)`` float64 (module docstring); ``shared`` — ``(N,)``
        bool, True where another centre lies on the same component; ``radius`` — ``(N,)``
        the major semi-axis ``a`` (px).
    """
    import cv2

    image = np.asarray(image)
    xy = np.asarray(xy, float).reshape(-1, 2)
    if image.ndim != 2:
        raise InputError(f"image must be (H, W) grey; got shape {image.shape}")
    if not full > 0:
        raise InputError(f"full must be the positive grey value of a covered pixel; got {full}")
    n = len(xy)
    out = {"roundness": np.zeros(n), "fill": np.zeros(n), "shared": np.zeros(n, bool),
           "radius": np.zeros(n)}
    if n == 0:
        return out
    count, labels, stats, _ = cv2.connectedComponentsWithStats(
        (image > low).astype(np.uint8), connectivity=8)
    h, w = image.shape
    ij = np.rint(xy).astype(np.int64)
    ij[:, 0] = np.clip(ij[:, 0], 0, w - 1)
    ij[:, 1] = np.clip(ij[:, 1], 0, h - 1)
    comp = labels[ij[:, 1], ij[:, 0]]
    per = np.bincount(comp, minlength=count)
    out["shared"] = (per[comp] > 1) | (comp == 0)
    for k, c in enumerate(comp):
        if c == 0:
            continue
        x0, y0, cw, ch, _ = stats[c]
        v = image[y0:y0 + ch, x0:x0 + cw].astype(np.float64)
        v = v * (labels[y0:y0 + ch, x0:x0 + cw] == c)
        s = v.sum()
        yy, xx = np.mgrid[0:ch, 0:cw]
        mx, my = (v * xx).sum() / s, (v * yy).sum() / s
        cxx = (v * (xx - mx) ** 2).sum() / s - 1 / 12
        cyy = (v * (yy - my) ** 2).sum() / s - 1 / 12
        cxy = (v * (xx - mx) * (yy - my)).sum() / s
        lo, hi = np.maximum(np.linalg.eigvalsh([[cxx, cxy], [cxy, cyy]]), 1e-9)
        out["roundness"][k] = np.sqrt(lo / hi)
        out["fill"][k] = s / (full * 4 * np.pi * np.sqrt(lo * hi))
        out["radius"][k] = 2 * np.sqrt(hi)
    return out


def whole_blobs(image, xy, *, low: float, full: float, min_roundness: float = 0.92,
                fill_range=(0.9, 1.1)) -> np.ndarray:
    """``(N,)`` bool: which detections at ``xy`` are whole marker images (module docstring).

    Parameters as :func:`blob_shapes`; ``min_roundness`` and ``fill_range`` the limits.
    """
    s = blob_shapes(image, xy, low=low, full=full)
    lo, hi = fill_range
    return (~s["shared"]) & (s["roundness"] >= min_roundness) & (s["fill"] >= lo) & (s["fill"] <= hi)
