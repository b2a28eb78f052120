"""Selection of grey values around each blob (paper section 3, the camera's data selector).

The comparator ``threshold`` finds the blobs. The grey-scale estimators then work on the
pixels the camera stores around them, chosen by a configurable data selector:

``"above"``
    the pixels above a low *selection level* that are connected to a blob;
``"neighbours"``
    those plus their nearest below-level neighbours (a 3 × 3 dilation: the pixel before
    and after each run on its line, and the lines above and below, which the camera's
    one-line FIFO makes available) — the default, since background and sub-pixel edges
    need them;
``"boundary"``
    only the boundary pixels of the above-level region (those with a 4-neighbour below
    the level) and their outer neighbours: the opposite in data reduction.

Each blob's background is a trimmed mean of the below-level pixels of its 3 × 3 ring
(:func:`ring_background`), or given; its plateau is its brightest selected value.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .segments import (
    _SMALL_AREA,
    Segments,
    dilate_segments,
    label_segments,
    segment_pixels,
    segments_from_mask,
)

__all__ = ["SELECTION_MODES", "FLOOR_SIGMAS", "BlobPixels", "select_pixels", "bytes_per_frame", "merge_pixels",
           "frame_background", "default_level"]

SELECTION_MODES = ("above", "neighbours", "boundary")

#: Noise sigmas above the local background at which the selection level of a blob whose
#: selection would flood past its surroundings is held (see :mod:`core.detect.crops`).
FLOOR_SIGMAS = 3.0


@dataclass(frozen=True, eq=False)
class BlobPixels:
    """Selected grey pixels of all blobs of one image, grouped by blob.

    Pixels are sorted by blob, then in raster order; blob ``k`` owns the slice
    ``ptr[k]:ptr[k+1]``.

    Attributes
    ----------
    y, x : (P,) int64
        Pixel coordinates (row, column).
    value : (P,) float64
        Raw grey values.
    blob : (P,) int64
        Blob index of each pixel (indices of the comparator :class:`~core.detect.segments.Segments`).
    ptr : (n_blobs + 1,) int64
        Offsets of each blob's pixels.
    above : (P,) bool
        Pixel is above the selection level (False: a stored neighbour).
    background : (n_blobs,) float64
        Background level of each blob.
    plateau : (n_blobs,) float64
        Brightest selected value of each blob.
    shared : (n_blobs,) bool
        The blob's above-level region also holds another blob (touching markers); its
        pixels were split between them by distance.
    mode : str
    level : float
        Selection level (raw counts).
    """

    y: np.ndarray
    x: np.ndarray
    value: np.ndarray
    blob: np.ndarray
    ptr: np.ndarray
    above: np.ndarray
    background: np.ndarray
    plateau: np.ndarray
    shared: np.ndarray
    mode: str
    level: float

    @property
    def n_blobs(self) -> int:
        return len(self.ptr) - 1

    def __len__(self) -> int:
        return len(self.y)

    def select(self, keep_blobs: np.ndarray) -> BlobPixels:
        """The pixels of the blobs where ``keep_blobs`` (``(n_blobs,)`` bool) is true, relabelled."""
        keep_blobs = np.asarray(keep_blobs, dtype=bool)
        new_label = np.cumsum(keep_blobs) - 1
        m = keep_blobs[self.blob]
        blob = new_label[self.blob[m]]
        n = int(keep_blobs.sum())
        return BlobPixels(
            self.y[m], self.x[m], self.value[m], blob, np.searchsorted(blob, np.arange(n + 1)),
            self.above[m], self.background[keep_blobs], self.plateau[keep_blobs],
            self.shared[keep_blobs], self.mode, self.level,
        )


def frame_background(data: np.ndarray) -> tuple[float, float]:
    """The frame's background level and read noise (raw counts) from a sparse sample: the
    median of every 8th pixel of every 16th row, and the noise σ from the median absolute
    difference of horizontally adjacent pixels on those rows (``σ = median / (0.6745 √2)``;
    the differences cancel a smooth background, a gradient or vignetting). Markers cover
    a small part of a marker image, so both ignore them.

    Parameters
    ----------
    data : (H, W) ndarray
        Grey image, raw counts.

    Returns
    -------
    background, noise : float
    """
    rows = data[::16]
    sample = rows[:, ::8].ravel()
    pairs = rows[:, : 2 * (rows.shape[1] // 2)]
    if data.dtype.kind == "u":
        a = pairs[:, 0::2].astype(np.int32)
        a -= pairs[:, 1::2]
        diff = np.abs(a).ravel()
        return _integer_median(sample), _integer_median(diff) / (0.6745 * np.sqrt(2.0))
    diff = np.abs(pairs[:, 0::2].astype(np.float64) - pairs[:, 1::2]).ravel()
    noise = float(np.median(diff)) / (0.6745 * np.sqrt(2.0)) if len(diff) else 0.0
    return float(np.median(sample)), noise


def _integer_median(values: np.ndarray) -> float:
    """Median of non-negative integers by counting (faster than sorting here)."""
    if len(values) == 0:
        return 0.0
    counts = np.cumsum(np.bincount(values))
    n = int(counts[-1])
    lo = int(np.searchsorted(counts, (n - 1) // 2 + 1))
    hi = int(np.searchsorted(counts, n // 2 + 1))
    return 0.5 * (lo + hi)


def default_level(data: np.ndarray, threshold: float, background: float | None = None) -> float:
    """The default selection level (raw counts): a quarter of the way from the background
    to the threshold, and at least 3 noise σ above the background, so that partly covered
    edge pixels are kept and the background's noise is not (:func:`frame_background`; a
    given ``background`` replaces its level); at most the threshold. On a frame whose floor
    is lit the level so stays above the floor, which the image minimum would not."""
    base, noise = frame_background(data)
    if background is not None:
        base = float(background)
    return min(base + max(0.25 * (threshold - base), 3.0 * noise), float(threshold))


def select_pixels(
    image: np.ndarray,
    segments: Segments,
    *,
    level: float,
    mode: str = "neighbours",
    background: float | None = None,
) -> BlobPixels:
    """Gather the grey values the data selector stores for each blob.

    Parameters
    ----------
    image : (H, W) ndarray
        Grey image in raw counts.
    segments : Segments
        Comparator segments (``value > threshold``) grouped into blobs.
    level : float
        Selection level in raw counts (``<=`` the comparator threshold).
    mode : {"above", "neighbours", "boundary"}
    background : float, optional
        Known background level; default: estimated per blob from the below-level pixels of
        its 3 × 3 ring (:func:`ring_background`; read from the image where the mode does
        not store them).

    Returns
    -------
    BlobPixels
    """
    if mode not in SELECTION_MODES:
        raise InputError(f"selection mode must be one of {SELECTION_MODES}; got {mode!r}")
    h, w = image.shape
    n_blobs = segments.n_blobs
    # low-level segments and their blobs
    ly, lx1, lx2 = segments_from_mask(image > level)
    llab, n_low = label_segments(ly, lx1, lx2, w)
    # which low blob holds each comparator blob (a comparator run lies inside one low run)
    stride = np.int64(w) + 3
    lkey = ly.astype(np.int64) * stride + lx1
    ckey = segments.y.astype(np.int64) * stride + segments.x1
    host = llab[np.searchsorted(lkey, ckey, side="right") - 1] if n_blobs else np.zeros(0, int)
    owners = np.full(n_low, -1, dtype=np.int64)
    owners[host] = segments.blob  # some owner per low blob
    count = np.zeros(n_low, dtype=np.int64)
    # the distinct (low blob, blob) pairs, sorted
    pair_key = np.unique(host * np.int64(max(n_blobs, 1)) + segments.blob)
    pairs = np.column_stack(np.divmod(pair_key, max(n_blobs, 1)))
    count += np.bincount(pairs[:, 0], minlength=n_low)
    keep_low = owners >= 0
    m = keep_low[llab]
    ly, lx1, lx2, llab = ly[m], lx1[m], lx2[m], llab[m]

    if mode == "neighbours":
        sy, sx1, sx2 = dilate_segments(ly, lx1, lx2, (h, w))
    else:
        sy, sx1, sx2 = ly, lx1, lx2
    seg, px = segment_pixels(sx1, sx2)
    py = sy[seg].astype(np.int64)
    val = image[py, px].astype(np.float64)
    above = val > level
    if mode == "boundary":
        keep = _boundary_and_outer(image, py, px, level)
        ring_y, ring_x = _outer_ring(ly, lx1, lx2, (h, w))
        outer = image[ring_y, ring_x] <= level
        ring_y, ring_x = ring_y[outer], ring_x[outer]
        py = np.concatenate([py[keep], ring_y])
        px = np.concatenate([px[keep], ring_x])
        val = image[py, px].astype(np.float64)
        above = val > level

    # assign each pixel to a blob: the single owner, or the nearest blob where shared
    pix_low = _low_blob_of(py, px, ly, lx1, lx2, llab, stride)
    blob = np.where(pix_low >= 0, owners[np.maximum(pix_low, 0)], -1)
    shared_low = count > 1
    shared = np.zeros(n_blobs, dtype=bool)
    if np.any(shared_low):
        shared[pairs[shared_low[pairs[:, 0]], 1]] = True
        amb = (pix_low >= 0) & shared_low[np.maximum(pix_low, 0)]
        blob[amb] = _nearest_blob(py[amb], px[amb], segments, pairs, pix_low[amb])
    ok = blob >= 0
    py, px, val, above, blob = py[ok], px[ok], val[ok], above[ok], blob[ok]
    order = np.lexsort((px, py, blob))
    py, px, val, above, blob = py[order], px[order], val[order], above[order], blob[order]
    ptr = np.searchsorted(blob, np.arange(n_blobs + 1))

    plateau = np.zeros(n_blobs)
    has = ptr[1:] > ptr[:-1]
    if np.any(has):  # the pixels are grouped by blob
        plateau[has] = np.maximum(np.maximum.reduceat(val, ptr[:-1][has]), 0.0)
    if background is not None:
        bg = np.full(n_blobs, float(background))
    else:
        bg = _ring_background(
            image, ly, lx1, lx2, llab, owners, n_blobs, val, blob, above, mode, level
        )
    return BlobPixels(
        py, px, val, blob, ptr, above, bg, plateau, shared, mode, float(level)
    )


def _low_blob_of(py, px, ly, lx1, lx2, llab, stride):
    """Low-level blob of each pixel: inside a low run, or (a dilated pixel) next to one
    (the first found of the 3 × 3 neighbours, in the order below)."""
    h = int(ly.max()) + 2 if len(ly) else 0
    if h * (stride - 1) <= _SMALL_AREA:  # a small image: look the neighbours up in a grid
        grid = np.zeros((h + 2, stride - 1), dtype=np.int64)  # a zero margin all round
        seg, xs = segment_pixels(lx1, lx2)
        grid[ly[seg] + 1, xs + 1] = llab[seg] + 1
        out = np.zeros(len(py), dtype=np.int64)
        for dy in (0, -1, 1):
            for dxo in (0, -1, 1):
                np.copyto(out, grid[py + 1 + dy, px + 1 + dxo], where=out == 0)
        return out - 1
    key = ly.astype(np.int64) * stride + lx1
    out = np.full(len(py), -1, dtype=np.int64)
    for dy in (0, -1, 1):
        for dxo in (0, -1, 1):
            todo = out < 0
            if not np.any(todo):
                return out
            qy = py[todo] + dy
            qx = px[todo] + dxo
            i = np.searchsorted(key, qy * stride + qx, side="right") - 1
            valid = (i >= 0) & (ly[np.maximum(i, 0)] == qy) & (lx2[np.maximum(i, 0)] >= qx)
            idx = np.flatnonzero(todo)
            out[idx[valid]] = llab[i[valid]]
    return out


#: Most pixel-run distances :func:`_nearest_blob` holds at once (bounded memory).
_DISTANCES = 1 << 18


def _nearest_blob(py, px, segments, pairs, pix_low):
    """Blob (among those sharing the pixel's low region) whose nearest run is closest (ties
    to the lower blob number), the distances taken for a bounded number of pixels at a
    time."""
    seg_xm = 0.5 * (segments.x1 + segments.x2)
    seg_half = 0.5 * segments.dx
    best = np.full(len(py), -1, dtype=np.int64)
    best_d = np.full(len(py), np.inf)
    for low, b in pairs:
        idx = np.flatnonzero(pix_low == low)
        if not len(idx):
            continue
        s = segments.blob == b
        ry, rm, rh = segments.y[s], seg_xm[s], seg_half[s]
        step = max(1, _DISTANCES // max(len(ry), 1))
        for start in range(0, len(idx), step):
            part = idx[start:start + step]
            dy = py[part, None] - ry[None, :]
            dxs = np.maximum(np.abs(px[part, None] - rm[None, :]) - rh[None, :], 0)
            d = np.min(dy * dy + dxs * dxs, axis=1)
            better = d < best_d[part]
            best[part[better]] = b
            best_d[part[better]] = d[better]
    return best


def _boundary_and_outer(image, py, px, level):
    h, w = image.shape
    keep = np.zeros(len(py), dtype=bool)
    for dy, dxo in ((0, -1), (0, 1), (-1, 0), (1, 0)):
        qy = np.clip(py + dy, 0, h - 1)
        qx = np.clip(px + dxo, 0, w - 1)
        outside = (py + dy < 0) | (py + dy >= h) | (px + dxo < 0) | (px + dxo >= w)
        keep |= outside | (image[qy, qx] <= level)
    return keep


def _outer_ring(ly, lx1, lx2, shape):
    dy, dx1, dx2 = dilate_segments(ly, lx1, lx2, shape)
    seg, x = segment_pixels(dx1, dx2)
    y = dy[seg].astype(np.int64)
    return y, x


def _ring_background(image, ly, lx1, lx2, llab, owners, n_blobs, val, blob, above, mode, level):
    if mode != "above":
        below = ~above
        ring_vals, ring_blob = val[below], blob[below]
    else:
        ry, rx = _outer_ring(ly, lx1, lx2, image.shape)
        v = image[ry, rx].astype(np.float64)
        stride = np.int64(image.shape[1]) + 3
        low = _low_blob_of(ry, rx, ly, lx1, lx2, llab, stride)
        outer = (v <= level) & (low >= 0)
        ring_vals, ring_blob = v[outer], owners[low[outer]]
    return ring_background(ring_vals, ring_blob, n_blobs, level)


def ring_background(values: np.ndarray, groups: np.ndarray, n: int, level: float) -> np.ndarray:
    """Background of each blob from its ring of below-level pixels: a trimmed mean.

    The mean ``m`` of the ring is taken first; then the mean of the ring pixels at or
    below ``m + (level − m) / 4``, which drops the faint tails of the marker image that reach
    into the ring (partly covered pixels below the level) while keeping the read noise,
    so the estimate is unbiased on a noisy flat background (a median of noise clipped at
    zero is not). Costs a few array passes, unlike a median.

    Parameters
    ----------
    values : (P,) float
        Ring pixel values.
    groups : (P,) int
        Blob of each pixel.
    n : int
        Number of blobs.
    level : float
        Selection level.

    Returns
    -------
    (n,) float64
        0 for a blob without ring pixels.
    """
    values = np.asarray(values, dtype=np.float64)
    count = np.bincount(groups, minlength=n)
    first = np.bincount(groups, weights=values, minlength=n) / np.maximum(count, 1)
    keep = values <= first[groups] + 0.25 * (level - first[groups])
    count2 = np.bincount(groups[keep], minlength=n)
    second = np.bincount(groups[keep], weights=values[keep], minlength=n)
    return np.where(count2 > 0, second / np.maximum(count2, 1), first)


def group_median(values: np.ndarray, groups: np.ndarray, n: int) -> np.ndarray:
    """Median of ``values`` ``(P,)`` in each of ``n`` groups ``(P,)`` int (0 where empty).

    Small non-negative integer values (grey levels) are counted in one histogram per group,
    which is much faster here than sorting; other values are sorted.
    """
    out = np.zeros(n)
    if len(values) == 0:
        return out
    groups = np.asarray(groups, dtype=np.int64)
    counts = np.bincount(groups, minlength=n)
    top = int(values.max()) if values.dtype.kind in "ui" else 1 << 30
    if top < 4096 and n * (top + 1) < 4_000_000:
        span = top + 1
        hist = np.bincount(groups * span + values.astype(np.int64), minlength=n * span)
        cum = np.cumsum(hist.reshape(n, span), axis=1)
        lo_rank = (counts - 1) // 2 + 1  # 1-based ranks of the two middle values
        hi_rank = counts // 2 + 1
        lo = np.argmax(cum >= lo_rank[:, None], axis=1)
        hi = np.argmax(cum >= hi_rank[:, None], axis=1)
        out = 0.5 * (lo + hi)
    else:
        order = np.lexsort((values, groups))
        v = values[order]
        starts = np.cumsum(counts) - counts
        idx_lo = starts + (counts - 1) // 2
        idx_hi = starts + counts // 2
        has = counts > 0
        # in float64: the sum of two middle grey levels overflows their own integer type
        out[has] = 0.5 * (v[idx_lo[has]].astype(np.float64) + v[idx_hi[has]])
    out[counts == 0] = 0.0
    return out


def bytes_per_frame(segments: Segments, pixels: BlobPixels | None = None, *, value_bytes: int = 1) -> int:
    """Data volume the camera sends for one frame under a selection mode.

    Each stored run costs 6 bytes (``Y``, ``X2``, ``dX`` as 16-bit words); each stored grey
    value ``value_bytes`` (1 for 8-bit, 2 for deeper video). Without ``pixels`` this is the
    1-bit (segments only) volume.
    """
    n_runs = len(segments)
    if pixels is None:
        return 6 * n_runs
    # runs of the stored pixels: consecutive columns on one row within one blob
    y, x, b = pixels.y, pixels.x, pixels.blob
    if len(y) == 0:
        return 0
    new = np.ones(len(y), dtype=bool)
    new[1:] = (x[1:] != x[:-1] + 1) | (y[1:] != y[:-1]) | (b[1:] != b[:-1])
    return 6 * int(new.sum()) + value_bytes * len(y)


def merge_pixels(parts: list[BlobPixels], labels: list, n_blobs: int) -> BlobPixels:
    """One :class:`BlobPixels` of several parts holding disjoint blobs (image coordinates),
    the blobs of part ``i`` renumbered ``labels[i]`` (see
    :func:`core.detect.segments.merge_segments`); pixels sorted by blob, then in raster order.
    Each part holds its pixels so, and a blob lies in one part: a stable sort by the new
    blob numbers keeps raster order (the parts' numbers increase: sorted runs, merged in
    linear time)."""
    blob = np.concatenate([lab[p.blob] for p, lab in zip(parts, labels, strict=True)])
    order = np.argsort(blob, kind="stable")
    if len(order) < 1 << 31:  # half the memory for the permutation every field goes through
        order = order.astype(np.int32)
    blob = blob[order]
    per_blob = {}
    for name in ("background", "plateau", "shared"):
        out = np.zeros(n_blobs, dtype=getattr(parts[0], name).dtype)
        for p, lab in zip(parts, labels, strict=True):
            out[lab] = getattr(p, name)
        per_blob[name] = out

    def merged(name):  # one field at a time: its concatenation is freed at once
        return np.concatenate([getattr(p, name) for p in parts])[order]

    return BlobPixels(
        merged("y"), merged("x"), merged("value"), blob,
        np.searchsorted(blob, np.arange(n_blobs + 1)), merged("above"),
        per_blob["background"], per_blob["plateau"], per_blob["shared"], parts[0].mode,
        parts[0].level,
    )
