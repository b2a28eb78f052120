"""Centre estimators for binary (above-threshold) marker images (paper section 2.2).

They see only the comparator's run-length segments ``(Y, X2, dX)`` of each blob.
"""

from __future__ import annotations

import numpy as np

__all__ = ["centroid"]


def centroid(ctx):
    """1-bit geometric centroid, equation (1) of the paper.

    ``X0 = Σ (X2_i − dX_i/2) dX_i / Σ dX_i`` and ``Y0 = Σ Y_i dX_i / Σ dX_i`` over the
    blob's segments, with the mid-segment in pixel-centre coordinates
    ``(X1 + X2)/2 = X2 + 1/2 − dX/2`` (see :mod:`core.segments`).

    Returns
    -------
    xy : (B, 2) float64
    quality : dict
        Empty: the common figures (area, radius) are added by the caller.
    """
    seg = ctx.segments
    n = seg.n_blobs
    w = seg.dx.astype(np.float64)
    xm = seg.x2 + 0.5 - 0.5 * w
    area = np.bincount(seg.blob, weights=w, minlength=n)
    x0 = np.bincount(seg.blob, weights=xm * w, minlength=n) / area
    y0 = np.bincount(seg.blob, weights=seg.y * w, minlength=n) / area
    return np.column_stack([x0, y0]), {}
