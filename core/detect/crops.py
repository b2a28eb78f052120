"""The general path on crops: touching markers, markers whose neighbourhoods meet and
components too large for a window (:func:`core.detect.components.window_cut` sets them
aside), each group of meeting boxes cut out of the image and run through the comparator's
segments (:mod:`.segments`) and the data selector (:mod:`.selection`) there.

All the crops of a frame go through one compiled pass where numba is installed
(:func:`core.detect.kernels.crops.group_blobs`), else a crop at a time through the array
code (:func:`crops_by_arrays`); both give the same segments and pixels.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .segments import Segments, find_segments, merge_segments
from .selection import BlobPixels, merge_pixels, select_pixels

__all__ = ["group_boxes", "crop_blobs", "crops_by_arrays"]


def group_boxes(boxes: np.ndarray):
    """Groups of meeting ``boxes`` (``(K, 4)`` inclusive): the closure of "meets".

    Returns
    -------
    rects : (G, 4) int64
        Each group's bounding rectangle.
    members : (K, 4) int64
        The boxes in group order.
    box_ptr : (G + 1,) int64
        ``members[box_ptr[g]:box_ptr[g + 1]]`` are group ``g``'s boxes.
    """
    g = boxes
    hit = (g[:, None, 0] <= g[None, :, 2]) & (g[None, :, 0] <= g[:, None, 2]) & (
        g[:, None, 1] <= g[None, :, 3]) & (g[None, :, 1] <= g[:, None, 3])
    group = np.arange(len(g))
    for _ in range(len(g)):
        joined = np.min(np.where(hit, group[None, :], len(g)), axis=1)
        if np.array_equal(joined, group):
            break
        group = joined[joined]
    group = np.unique(group, return_inverse=True)[1]
    n_groups = group.max() + 1
    order = np.argsort(group, kind="stable")
    members = g[order]
    box_ptr = np.searchsorted(group[order], np.arange(n_groups + 1))
    rects = np.column_stack([np.minimum.reduceat(members[:, 0], box_ptr[:-1]),
                             np.minimum.reduceat(members[:, 1], box_ptr[:-1]),
                             np.maximum.reduceat(members[:, 2], box_ptr[:-1]),
                             np.maximum.reduceat(members[:, 3], box_ptr[:-1])])
    return rects, members, box_ptr


def crop_blobs(image, boxes, *, threshold: float, level: float, mode: str, background,
               grey: bool) -> tuple[Segments, BlobPixels | None]:
    """The blobs that start inside ``boxes`` (``(K, 4)`` grown component boxes), by the
    general path on a crop around each group of meeting boxes.

    Returns the segments and (if ``grey``) the selected pixels of all crops, numbered
    together in raster order of their first comparator pixels.
    """
    from .kernels import crops  # imports numba

    rects, members, box_ptr = group_boxes(boxes)
    found = crops.group_blobs(image, rects, members, box_ptr, threshold, level, mode,
                              background, grey)
    if found is not None:  # all groups in one compiled pass
        segments, pixels = [found[0]], [found[1]]
    else:
        segments, pixels = crops_by_arrays(image, rects, members, box_ptr, threshold, level,
                                           mode, background, grey)
    merged, labels = merge_segments(segments, image.shape)
    return merged, merge_pixels(pixels, labels, merged.n_blobs) if grey else None


def crops_by_arrays(image, rects, members, box_ptr, threshold, level, mode, background,
                    grey):
    """What :func:`core.detect.kernels.crops.group_blobs` gives, a crop at a time with the array
    code: lists of each crop's segments and (if ``grey``) pixels."""
    h, w = image.shape
    segments, pixels = [], []
    for i, (x0, y0, x1, y1) in enumerate(rects):
        boxes = members[box_ptr[i]:box_ptr[i + 1]]
        crop = image[y0:y1 + 1, x0:x1 + 1]
        seg = find_segments(crop, threshold)
        # the crop's blobs that start in the group's boxes (others are parts of others)
        first = np.unique(seg.blob, return_index=True)[1]  # each blob's first segment
        fx, fy = seg.x1[first] + x0, seg.y[first] + y0
        keep = ((boxes[:, 0] <= fx[:, None]) & (fx[:, None] <= boxes[:, 2]) & (
            boxes[:, 1] <= fy[:, None]) & (fy[:, None] <= boxes[:, 3])).any(axis=1)
        if grey:
            px = select_pixels(crop, seg, level=level, mode=mode,
                               background=background).select(keep)
            pixels.append(replace(px, y=px.y + y0, x=px.x + x0))
        seg = seg.select(keep)
        segments.append(replace(seg, y=seg.y + np.int32(y0), x2=seg.x2 + np.int32(x0),
                                shape=(h, w)))
    return segments, pixels
