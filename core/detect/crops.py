"""The general path on crops: every blob that is not cut out as a window in one pass
(touching markers, markers whose neighbourhoods meet, blobs whose selection floods past
their surroundings, components too large for a window) is run through the comparator's
segments (:mod:`.segments`) and the data selector (:mod:`.selection`) on a crop of its own:
its *reach box*.

The bounded data selector
-------------------------
A blob's reach box is its comparator box grown by ``r = REACH + extent // 4`` pixels
(``extent`` its box's larger side), its *inner box* the comparator box grown by ``r − 1``.
The data selector works in the reach box only, so a blob's selection never holds more than
that box, whatever the frame holds (a lit floor, a lamp's halo, a gradient):

1. at the selection level, the blob's component above the level in the crop; where it is
   *contained* — it lies in the inner box and holds no other comparator pixel — it is the
   blob's whole component in the image, and the selection is the one of
   :func:`core.detect.selection.select_pixels` on the image (the one-pass windows of
   :mod:`.windows` give the same);
2. otherwise (the component reaches past the inner box: the level lies below the
   background around the blob, or the blob touches another), the *local background*
   ``b`` and noise ``σ`` are measured on the reach box's border (median and 1.4826 × the
   median absolute deviation of its pixels, the sides on the image edge left out), and
   the selection is made again in the crop at the blob's own level
   ``min(threshold, max(level, b + 3 σ))``: the selection level never falls below the
   local background. Where the blob touches others, pixels go to the nearest blob as in
   :func:`core.detect.selection.select_pixels`.

All the crops of a frame go through one compiled pass where numba is installed
(:func:`core.detect.kernels.crops.group_blobs`), else a crop at a time through the array
code (:func:`crops_by_arrays`); both give the same segments and pixels. Without numba the
front end finds the set-aside blobs by :func:`group_boxes` (groups of meeting component
boxes) and :func:`blobs_in_groups`.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .segments import Segments, find_segments, merge_segments
from .selection import FLOOR_SIGMAS, BlobPixels, group_median, merge_pixels, select_pixels

__all__ = ["REACH", "FLOOR_SIGMAS", "reach_boxes", "reach_blobs", "local_floor", "group_boxes",
           "blobs_in_groups", "crops_by_arrays"]

#: Pixels a blob's selection may reach beyond its comparator box, plus a quarter of the
#: box's larger side (see the module docstring): 4 px holds the partly covered pixels and
#: the blur of a sharp or moderately blurred marker at the default selection level (a
#: quarter of the way from the background to the threshold is about 0.7 blur σ outside the
#: comparator edge), and keeps the crop of a radius-4 marker at 17 × 17 pixels.
REACH = 4


def reach_boxes(boxes: np.ndarray, shape) -> tuple[np.ndarray, np.ndarray]:
    """The reach boxes and inner boxes ``(K, 4)`` int64 ``[x0, y0, x1, y1]`` (inclusive,
    inside the image of ``shape`` ``(H, W)``) of comparator boxes ``(K, 4)``."""
    h, w = shape
    boxes = np.asarray(boxes, np.int64).reshape(-1, 4)
    extent = np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]) + 1
    r = (REACH + extent // 4)[:, None]
    lo, hi = np.zeros(4, np.int64), np.array([w - 1, h - 1, w - 1, h - 1])
    sign = np.array([-1, -1, 1, 1])
    outer = np.clip(boxes + sign * r, lo, hi)
    inner = np.clip(boxes + sign * (r - 1), lo, hi)
    return outer, inner


def local_floor(image: np.ndarray, outer: np.ndarray) -> np.ndarray:
    """``(K,)`` float64 lowest selection level for each reach box ``outer`` ``(K, 4)``:
    ``b + FLOOR_SIGMAS σ``, ``b`` the median of the box's border pixels, ``σ`` 1.4826 × their
    median absolute deviation; sides on the image edge are left out (the blob may reach
    them), unless every side is."""
    h, w = image.shape
    k = len(outer)
    if k == 0:
        return np.zeros(0)
    x0, y0, x1, y1 = (outer[:, i] for i in range(4))
    use = np.column_stack([y0 > 0, y1 < h - 1, x0 > 0, x1 < w - 1])
    use[~use.any(axis=1)] = True
    # each side's pixels: top and bottom rows whole, left and right columns without corners
    length = np.column_stack([x1 - x0 + 1, x1 - x0 + 1, y1 - y0 - 1, y1 - y0 - 1])
    length = np.where(use & (length > 0) & ~((np.arange(4) == 1) & (y1 == y0)[:, None])
                      & ~((np.arange(4) == 3) & (x1 == x0)[:, None]), length, 0)
    n = length.ravel()
    box = np.repeat(np.repeat(np.arange(k), 4), n)
    side = np.repeat(np.tile(np.arange(4), k), n)
    step = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    ys = np.select([side == 0, side == 1], [y0[box], y1[box]], y0[box] + 1 + step)
    xs = np.select([side == 2, side == 3], [x0[box], x1[box]], x0[box] + step)
    values = image[ys, xs]
    median = group_median(values, box, k)
    spread = group_median(np.abs(values - median[box]), box, k)
    return median + FLOOR_SIGMAS * 1.4826 * spread


def reach_blobs(image, boxes, first, *, threshold: float, level: float, mode: str,
                background, grey: bool, loose=None) -> tuple[Segments, BlobPixels | None]:
    """The comparator blobs given by their boxes and first pixels, each on its reach box
    (see the module docstring).

    Parameters
    ----------
    image : (H, W) ndarray
        Raw counts.
    boxes : (K, 4) int
        Each blob's comparator box ``[x0, y0, x1, y1]`` (inclusive).
    first : (K,) int
        Flat image index ``y W + x`` of each blob's first comparator pixel (raster order).
    threshold, level : float
        Comparator threshold and selection level (raw counts).
    mode : {"neighbours", "above", "boundary"}
    background : float, optional
        Known background (else each blob's ring, :func:`core.detect.selection.ring_background`).
    grey : bool
        Whether the selected pixels are wanted.
    loose : (K,) bool, optional
        Which blobs are not contained, where the caller knows it (the compiled scan's exact
        components): each blob then takes one pass, at its own level. Else the blobs take
        one pass at ``level`` and those found loose a second one.

    Returns
    -------
    Segments, BlobPixels or None
        The blobs numbered in raster order of their first pixels.
    """
    h, w = image.shape
    boxes = np.asarray(boxes, np.int64).reshape(-1, 4)
    first = np.asarray(first, np.int64).ravel()
    order = np.argsort(first, kind="stable")
    boxes, first = boxes[order], first[order]
    if loose is not None:
        loose = np.asarray(loose, bool)[order]
    k = len(first)
    if k == 0:
        return _nothing((h, w), mode, level, grey)
    outer, inner = reach_boxes(boxes, (h, w))
    fy, fx = np.divmod(first, w)
    members = np.column_stack([fx, fy, fx, fy])  # each crop keeps its blob only
    ptr = np.arange(k + 1)
    tight = np.clip(boxes + np.array([-2, -2, 2, 2]), 0, [w - 1, h - 1, w - 1, h - 1])
    # without grey values a blob's segments lie in its box: its pixels and their paths
    rects = outer if grey else boxes
    segments, pixels = _crops(image, rects, members, ptr, threshold, level, mode, background,
                              grey, loose if grey else None, tight)
    if not grey or loose is not None:
        return segments, pixels
    redo = np.flatnonzero(~_contained(pixels, inner))
    if len(redo):  # made again at the blobs' own levels
        again = _crops(image, outer[redo], members[redo], np.arange(len(redo) + 1), threshold,
                       level, mode, background, True, np.ones(len(redo), bool), tight[redo])[1]
        kept = np.ones(k, dtype=bool)
        kept[redo] = False
        pixels = merge_pixels([pixels.select(kept), again], [np.flatnonzero(kept), redo], k)
        pixels = replace(pixels, level=float(level))
    return segments, pixels


def _contained(pixels: BlobPixels, inner: np.ndarray) -> np.ndarray:
    """``(K,)`` bool: blob ``k``'s pixels above the level lie in its inner box and share their
    component with no other blob."""
    b = pixels.blob
    box = inner[b]
    out = pixels.above & ((pixels.x < box[:, 0]) | (pixels.y < box[:, 1]) | (
        pixels.x > box[:, 2]) | (pixels.y > box[:, 3]))
    return (np.bincount(b[out], minlength=pixels.n_blobs) == 0) & ~pixels.shared


def _crops(image, rects, members, box_ptr, threshold, level, mode, background, grey,
           loose=None, tight=None):
    """Segments and pixels of the blobs of crops ``rects`` that start in the crops' member
    boxes, numbered in raster order of their first pixels; the ``loose`` crops at their
    border's floor where it is higher than ``level`` (on the ``tight`` boxes where that
    reaches the threshold: :func:`core.detect.kernels.crops.group_blobs`)."""
    from .kernels import crops  # imports numba

    found = crops.group_blobs(image, rects, members, box_ptr, threshold, level, mode,
                              background, grey, loose, tight)
    if found is not None:  # all crops in one compiled pass
        segments, pixels = [found[0]], [found[1]]
    else:
        segments, pixels = crops_by_arrays(image, rects, members, box_ptr, threshold, level,
                                           mode, background, grey, loose)
    if not segments:
        return _nothing(image.shape, mode, level, grey)
    merged, labels = merge_segments(segments, image.shape)
    if not grey:
        return merged, None
    if len(pixels) == 1 and np.array_equal(labels[0], np.arange(merged.n_blobs)):
        out = pixels[0]  # in blob order, raster order within each, already
    else:
        out = merge_pixels(pixels, labels, merged.n_blobs)
    lowest = float(np.min(level)) if np.size(level) else 0.0
    return merged, out if out.level == lowest else replace(out, level=lowest)


def _nothing(shape, mode, level, grey):
    """No blobs: empty segments and (if ``grey``) empty pixels."""
    e32, e64 = np.zeros(0, np.int32), np.zeros(0, np.int64)
    segments = Segments(e32, e32, e32, e32, 0, tuple(shape))
    if not grey:
        return segments, None
    level = float(np.min(level)) if np.size(level) else 0.0
    return segments, BlobPixels(e64, e64, np.zeros(0), e64, np.zeros(1, np.int64),
                                np.zeros(0, bool), np.zeros(0), np.zeros(0), np.zeros(0, bool),
                                mode, level)


def group_boxes(boxes: np.ndarray):
    """Groups of meeting ``boxes`` (``(K, 4)`` inclusive): the closure of "meets" (a sweep
    over the boxes sorted by their left edges, then connected components).

    Returns
    -------
    rects : (G, 4) int64
        Each group's bounding rectangle.
    members : (K, 4) int64
        The boxes in group order.
    box_ptr : (G + 1,) int64
        ``members[box_ptr[g]:box_ptr[g + 1]]`` are group ``g``'s boxes.
    """
    g = np.asarray(boxes, np.int64).reshape(-1, 4)
    k = len(g)
    order = np.argsort(g[:, 0], kind="stable")
    start = g[order, 0]
    reach = np.searchsorted(start, g[order, 2], side="right")
    counts = reach - np.arange(k) - 1
    a = np.repeat(np.arange(k), counts)
    b = a + 1 + np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    a, b = order[a], order[b]
    meet = (g[a, 1] <= g[b, 3]) & (g[b, 1] <= g[a, 3])
    graph = coo_matrix((np.ones(int(meet.sum()), np.int8), (a[meet], b[meet])), shape=(k, k))
    n_groups, group = connected_components(graph, directed=False)
    order = np.argsort(group, kind="stable")
    members = g[order]
    box_ptr = np.searchsorted(group[order], np.arange(n_groups + 1))
    rects = np.column_stack([np.minimum.reduceat(members[:, 0], box_ptr[:-1]),
                             np.minimum.reduceat(members[:, 1], box_ptr[:-1]),
                             np.maximum.reduceat(members[:, 2], box_ptr[:-1]),
                             np.maximum.reduceat(members[:, 3], box_ptr[:-1])])
    return rects, members, box_ptr


def blobs_in_groups(image, boxes, threshold: float):
    """The comparator boxes ``(B, 4)``, first pixels ``(B,)`` (flat image index) and areas
    ``(B,)`` of the blobs that start inside ``boxes`` (``(K, 4)`` component boxes that hold
    their blobs whole), found on a crop around each group of meeting boxes."""
    rects, members, box_ptr = group_boxes(boxes)
    w = image.shape[1]
    out = [[np.zeros((0, 4), np.int64)], [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]]
    for i, (x0, y0, x1, y1) in enumerate(rects):
        seg = find_segments(image[y0:y1 + 1, x0:x1 + 1], threshold)
        if seg.n_blobs == 0:
            continue
        keep = _starting_in(seg, members[box_ptr[i]:box_ptr[i + 1]], x0, y0)
        start = np.unique(seg.blob, return_index=True)[1]
        out[0].append((seg.blob_bboxes() + [x0, y0, x0, y0])[keep])
        out[1].append(((seg.y[start] + y0).astype(np.int64) * w + seg.x1[start] + x0)[keep])
        out[2].append(seg.blob_areas()[keep])
    return tuple(np.concatenate(parts) for parts in out)


def _starting_in(seg: Segments, boxes, x0, y0) -> np.ndarray:
    """``(n_blobs,)`` bool: the crop's blob starts (its first pixel) inside one of ``boxes``
    (image coordinates; the crop's corner at ``x0, y0``)."""
    first = np.unique(seg.blob, return_index=True)[1]  # each blob's first segment
    fx, fy = seg.x1[first] + x0, seg.y[first] + y0
    return ((boxes[:, 0] <= fx[:, None]) & (fx[:, None] <= boxes[:, 2]) & (
        boxes[:, 1] <= fy[:, None]) & (fy[:, None] <= boxes[:, 3])).any(axis=1)


def crops_by_arrays(image, rects, members, box_ptr, threshold, level, mode, background,
                    grey, loose=None):
    """What :func:`core.detect.kernels.crops.group_blobs` gives, a crop at a time with the array
    code: lists of each crop's segments and (if ``grey``) pixels; ``level`` one for every
    crop or ``(G,)``, raised to :func:`local_floor` (at most the threshold) in the ``loose``
    crops."""
    h, w = image.shape
    levels = np.array(np.broadcast_to(np.asarray(level, np.float64), (len(rects),)))
    if loose is not None and np.any(loose):
        at = np.flatnonzero(loose)
        levels[at] = np.minimum(float(threshold),
                                np.maximum(levels[at], local_floor(image, rects[at])))
    segments, pixels = [], []
    for i, (x0, y0, x1, y1) in enumerate(rects):
        boxes = members[box_ptr[i]:box_ptr[i + 1]]
        crop = image[y0:y1 + 1, x0:x1 + 1]
        seg = find_segments(crop, threshold)
        # the crop's blobs that start in the group's boxes (others are parts of others)
        keep = _starting_in(seg, boxes, x0, y0)
        if grey:
            px = select_pixels(crop, seg, level=float(levels[i]), mode=mode,
                               background=background).select(keep)
            pixels.append(replace(px, y=px.y + y0, x=px.x + x0))
        seg = seg.select(keep)
        segments.append(replace(seg, y=seg.y + np.int32(y0), x2=seg.x2 + np.int32(x0),
                                shape=(h, w)))
    return segments, pixels
