"""The windows and pixel statistics the ``model`` estimator fits from
(:mod:`core.detect.estimators.model`): the selected pixels' owners (:func:`pixel_owners`),
each blob's signal and moments (:func:`signal_moments`, its fitting order and cheap
centre) and a batch's windows (:func:`fit_windows`); compiled where numba is installed
(:mod:`core.detect.kernels.model`), the array code otherwise, with the same numbers.
"""

from __future__ import annotations

import numpy as np

__all__ = ["fit_windows", "pixel_owners", "signal_moments"]


def fit_windows(data, idx, shape, limits, owners):
    """The ``shape`` windows of the blobs ``idx`` ``(G,)``: values and mask ``(G, h·w)``
    (0 outside the blob's box grown by the margin, cut by the image, and on pixels another
    blob selected) and the cells' image columns and rows ``(G, h, w)``."""
    from ..kernels import model as compiled

    img_h, img_w = data.shape
    x_lo, y_lo, x_hi, y_hi = limits
    owner_key, owner = owners
    h, w = shape
    gy = y_lo[idx, None, None] + np.arange(h)[None, :, None]
    gx = x_lo[idx, None, None] + np.arange(w)[None, None, :]
    if compiled.AVAILABLE:
        values, mask = np.empty((len(idx), h, w)), np.empty((len(idx), h, w))
        compiled.cut_windows(data, idx, x_lo, y_lo, x_hi, y_hi, owner_key, owner, values,
                             mask)
        return values.reshape(len(idx), h * w), mask.reshape(len(idx), h * w), gx, gy
    valid = (gy <= y_hi[idx, None, None]) & (gx <= x_hi[idx, None, None])
    values = data[np.minimum(gy, img_h - 1), np.minimum(gx, img_w - 1)].astype(np.float64)
    k = np.broadcast_to((gy * np.int64(img_w) + gx).astype(owner_key.dtype), valid.shape)
    pos = np.clip(np.searchsorted(owner_key, k), 0, max(len(owner_key) - 1, 0))
    if len(owner_key):
        taken = (owner_key[pos] == k) & (owner[pos] != idx[:, None, None])
        valid &= ~taken
    mask = valid.reshape(len(idx), h * w).astype(np.float64)
    values = np.where(valid, values, 0.0).reshape(len(idx), h * w)
    return values, mask, gx, gy


def pixel_owners(pix, img_h, img_w):
    """The raster keys ``y W + x`` of every selected pixel, sorted, and the blob owning
    each: ``(P,), (P,)``, int32 where the frame allows (half the memory; then sorted as
    one int64 key and owner pair, in place, without a permutation of the pixels' size)."""
    if img_h * img_w >= 1 << 31 or len(pix.blob) and pix.blob[-1] >= 1 << 31:
        key = pix.y * np.int64(img_w) + pix.x
        order = np.argsort(key, kind="stable")
        return key[order], pix.blob[order]
    pair = pix.y * np.int64(img_w)
    pair += pix.x
    pair <<= 32
    pair |= pix.blob  # blobs in increasing order: a pixel two blobs share sorts as before
    pair.sort()
    owner = (pair & 0xFFFFFFFF).astype(np.int32)
    pair >>= 32
    return pair.astype(np.int32), owner


def signal_moments(pix, n):
    """Each blob's signal, the sum of its selected values above its background ``(n,)``,
    and their first moments ``(2, n)`` (x, y): in one compiled pass where numba is (the
    array code holds three arrays of the pixels' size)."""
    from ..kernels import model as compiled

    if compiled.AVAILABLE:
        signal, moments = np.empty(n), np.empty((2, n))
        compiled.blob_signal(pix.value, pix.background, pix.blob, pix.x, pix.y, signal,
                             moments)
        return signal, moments
    above = pix.value - pix.background[pix.blob]
    np.maximum(above, 0.0, out=above)
    return np.bincount(pix.blob, above, n), np.stack(
        [np.bincount(pix.blob, above * pix.x, n), np.bincount(pix.blob, above * pix.y, n)])
