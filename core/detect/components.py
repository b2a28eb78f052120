"""The marker processor's two front ends: an image's components above the selection level,
each isolated one cut out as a window of one stack, and those left to the general path.

The front end is the pixel-rate stage the camera hardware does at video rate; it reads the
image once. :func:`window_cut` takes whichever of the two is available:

- **the compiled scan** (:mod:`.kernels.scan`, numba): the rows compared with the selection
  level and the comparator threshold into runs, joined into exact 8-connected components
  with their boxes and the number of comparator blobs in each; every isolated component
  with one comparator blob is cut out as an ``S × S`` window holding its box grown by a
  pixel; components whose grown boxes meet, that hold several comparator blobs (touching
  markers) or are too large for a window are set aside for crops (up to
  :data:`MAX_CROPS`);
- **OpenCV's contours** (without numba): contour tracing on 2 × 2 cells (the maximum of
  each pair of rows, thresholded, then pairs of columns as a 16-bit view), squares gathered
  by one indexing operation and one labelling of the stack to check that each square holds
  one component with one comparator blob; frames where more than a quarter of the
  components meet, or with a large blob, take the general path whole.

Both give a :class:`WindowCut`, which the one back end,
:func:`core.detect.blobs.extract_blobs`, turns into :class:`~core.detect.blobs.Blobs`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .crops import blobs_in_groups, reach_boxes
from .windows import MARGIN, WindowStack, above_level, cut_windows, mask_boxes

__all__ = ["MAX_WINDOW", "MAX_CROPS", "WindowCut", "window_cut", "component_boxes",
           "boxes_that_meet", "oversized", "row_pair_max"]

#: Largest window side (pixels) the one-pass path cuts; larger blobs take the general path
#: (on crops where the compiled scan runs).
MAX_WINDOW = 40

#: Most components the compiled path sets aside for crops (meeting, touching or large
#: ones); a frame with more takes the general path whole. On a 1280 × 1024 frame of 50
#: markers (bench_pipeline), one touching pair adds about 0.4 ms and 20 pairs about
#: 1.1 ms, the whole-image general path about 6 ms.
MAX_CROPS = 256

#: Above this many boxes the isolation test sweeps instead of comparing all pairs.
_PAIRWISE_LIMIT = 256


@dataclass(frozen=True, eq=False)
class WindowCut:
    """What a front end found: the isolated components' windows and the rest.

    Attributes
    ----------
    stack : WindowStack or None
        One window per isolated component with one comparator blob whose component lies in
        the blob's inner box (:func:`core.detect.crops.reach_boxes`), in raster order of their
        first comparator pixels (None: none).
    boxes : (C, 4) int64
        Comparator boxes ``[x_min, y_min, x_max, y_max]`` (inclusive) of the other blobs,
        left to the general path on their reach boxes (:func:`core.detect.crops.reach_blobs`).
    first : (C,) int64
        Flat image index of each of those blobs' first pixel.
    oversized : int
        Blobs dropped for their size (area or extent above the limits): never cut out.
    loose : (C,) bool or None
        Which of those blobs are not contained (their component leaves their inner box or
        holds other blobs), where the front end knows it exactly.
    """

    stack: WindowStack | None
    boxes: np.ndarray
    first: np.ndarray
    oversized: int = 0
    loose: np.ndarray | None = None


def window_cut(image, *, threshold: float, level: float, mode: str, background,
               row_pairs=None, max_area=None, max_extent=None) -> WindowCut | None:
    """The components of ``image`` above ``level`` as a :class:`WindowCut`, by the compiled
    scan where it runs, else by OpenCV's contours; None where the whole image must take the
    general path (too crowded, or a blob too large for a window without the scan).
    ``row_pairs`` is :func:`row_pair_max` of ``image``, if the caller has it; blobs of more
    than ``max_area`` pixels or wider or taller than ``max_extent`` are dropped."""
    from .kernels import scan  # imports numba

    found = scan.find_components(image, threshold, level)
    if found is not None:
        return _scanned(image, found, threshold, level, mode, background, max_area,
                        max_extent)
    if level < threshold:  # too many runs above the level: the blobs alone, all on crops
        found = scan.find_components(image, threshold, threshold)
        if found is not None:
            big = oversized(found.blob_areas, found.blob_boxes, max_area, max_extent)
            return WindowCut(None, found.blob_boxes[~big], found.blob_first[~big],
                             int(np.count_nonzero(big)))
    if scan.AVAILABLE and image.dtype in (np.uint8, np.uint16) and image.flags.c_contiguous:
        return None  # more runs above the threshold than the scan holds
    return _contoured(image, threshold, level, mode, background, row_pairs, max_area,
                      max_extent)


_NOTHING = (None, np.zeros((0, 4), np.int64), np.zeros(0, np.int64))


def oversized(area, boxes, max_area, max_extent) -> np.ndarray:
    """``(B,)`` bool: the blob has more than ``max_area`` pixels or its box ``(B, 4)`` is
    wider or taller than ``max_extent`` pixels (None: no limit)."""
    out = np.zeros(len(boxes), dtype=bool)
    if max_area is not None:
        out |= np.asarray(area) > max_area
    if max_extent is not None:
        out |= np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]) + 1 > max_extent
    return out


def _scanned(image, found, threshold, level, mode, background, max_area,
             max_extent) -> WindowCut:
    """The cut from the compiled scan's exact components and comparator blobs
    (:func:`core.detect.kernels.scan.find_components`): oversized blobs are dropped; a
    component is cut out as a window when it holds one blob, lies in that blob's inner box,
    fits a window and meets no other component; the other blobs go to crops. Components
    with no comparator pixel are not markers."""
    from .crops import REACH
    from .kernels import plan, scan

    h, w = image.shape
    if len(found.boxes) == 0:
        return WindowCut(*_NOTHING)
    big = oversized(found.blob_areas, found.blob_boxes, max_area, max_extent)
    alone, size, grown, corner, edge, contained, one = plan.plan_cut(
        found, (h, w), big, reach=REACH, max_window=MAX_WINDOW, margin=MARGIN,
        n_pixels=image.size)
    cut = np.zeros(len(found.boxes), dtype=bool)
    cut[alone] = True
    rest = ~cut[found.blob_component] & ~big
    stack = None
    if len(alone):
        # blobs are numbered in raster order of their first comparator pixel
        alone = alone[np.argsort(found.first[alone], kind="stable")]
        values = scan.cut_grown(image, corner[alone], grown[alone], size, MARGIN)
        stack = WindowStack(values, corner[alone], above_level(values, float(threshold)),
                            edge[alone], w, float(threshold), level, mode, background,
                            boxes=found.blob_boxes[one[alone]],
                            areas=found.blob_areas[one[alone]])
    return WindowCut(stack, found.blob_boxes[rest], found.blob_first[rest],
                     int(np.count_nonzero(big)), ~contained[found.blob_component[rest]])


def _contoured(image, threshold, level, mode, background, row_pairs, max_area,
               max_extent) -> WindowCut | None:
    """The cut from OpenCV's contours, traced on 2 × 2 cells (row pairs' maximum, then pairs
    of columns): a quarter of the pixels to scan; a box then spans whole cells, and a cell
    may join components, which :func:`core.detect.windows.cut_windows` tells apart. A
    window whose component leaves its blob's inner box, or whose blob is oversized, is
    set aside like touching markers; the set-aside components' blobs are found on crops
    (:func:`core.detect.crops.blobs_in_groups`)."""
    h, w = image.shape
    if row_pairs is None:
        row_pairs = row_pair_max(image)
    pooled = row_pairs is not None
    src = row_pairs if pooled else image
    if src.dtype == np.uint8:
        low = cv2.threshold(src, level, 1, cv2.THRESH_BINARY)[1]
    else:
        low = cv2.compare(src, level, cv2.CMP_GT)
    columns = pooled and low.shape[1] % 2 == 0
    if columns:  # and pairs of columns: a 16-bit view of two cells is non-zero if either is
        low = cv2.compare(low.view(np.uint16), 0, cv2.CMP_GT)
    boxes = component_boxes(low)
    if len(boxes) == 0:
        return WindowCut(*_NOTHING)
    if pooled:  # row pairs to rows
        boxes[:, 1] *= 2
        boxes[:, 3] = 2 * boxes[:, 3] + 1
    if columns:
        boxes[:, 0] *= 2
        boxes[:, 2] = 2 * boxes[:, 2] + 1
    squares = _squares(boxes, h, w)
    if squares is None:
        return None
    grown, size, corner, edge = squares
    meeting = boxes_that_meet(grown)  # those take the general path, on crops
    if _crowded(meeting):
        return None
    stack = None
    n_big = 0
    if not meeting.all():
        alone = np.flatnonzero(~meeting)
        args = (image, corner[alone], size, edge[alone], float(threshold), level, mode,
                background, pooled)
        # whole squares; where one reaches another component (likely if some boxes
        # meet), only the grown boxes
        stack, several = cut_windows(*args, grown[alone] if meeting.any() else None)
        if several.any() and not meeting.any():
            stack, several = cut_windows(*args, grown[alone])
        if stack is not None:
            loose, big = _window_checks(stack, (h, w), max_area, max_extent)
            several |= loose
            n_big = int(np.count_nonzero(big & ~several))
            drop = several | big
            if drop.any():  # touching markers and the like: on crops too
                meeting[alone[stack.box[several]]] = True
                if _crowded(meeting):
                    return None
                stack = stack.take(np.flatnonzero(~drop)) if not drop.all() else None
    if not meeting.any():
        return WindowCut(stack, *_NOTHING[1:], n_big)
    boxes, first, area = blobs_in_groups(image, grown[meeting], threshold)
    big = oversized(area, boxes, max_area, max_extent)
    return WindowCut(stack, boxes[~big], first[~big], n_big + int(np.count_nonzero(big)))


def _window_checks(stack: WindowStack, shape, max_area, max_extent):
    """``(K,)`` bool each: the window's component leaves its blob's inner box; its blob is
    oversized."""
    comp = stack.boxes()
    inner = reach_boxes(comp, shape)[1]
    low = mask_boxes(stack.low, stack.corner) if stack.level < stack.threshold else comp
    loose = ((low[:, :2] < inner[:, :2]) | (low[:, 2:] > inner[:, 2:])).any(axis=1)
    return loose, oversized(stack.areas(), comp, max_area, max_extent)


def row_pair_max(image: np.ndarray) -> np.ndarray | None:
    """``(H / 2, W)`` maximum of each pair of rows ``2i, 2i + 1`` of an ``(H, W)`` image
    (None where ``H`` is odd or the rows are not contiguous)."""
    if image.shape[0] % 2 or image.strides[1] != image.itemsize:
        return None
    return cv2.max(image[0::2], image[1::2])


def component_boxes(mask: np.ndarray) -> np.ndarray:
    """Bounding boxes ``(K, 4)`` int64 ``[x_min, y_min, x_max, y_max]`` (inclusive) of the
    8-connected components of a uint8 binary image (including components nested in
    another's hole), usually in raster order of their first pixels (OpenCV lists contours
    in reverse order of discovery)."""
    contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return np.zeros((0, 4), dtype=np.int64)
    contours = contours[::-1]
    lengths = np.fromiter(map(len, contours), np.int64, count=len(contours))
    points = np.concatenate(contours).reshape(-1, 2)
    starts = np.zeros(len(contours), np.int64)
    np.cumsum(lengths[:-1], out=starts[1:])
    rects = np.empty((len(contours), 4), np.int64)
    rects[:, :2] = np.minimum.reduceat(points, starts, axis=0)
    rects[:, 2:] = np.maximum.reduceat(points, starts, axis=0)
    outer = hierarchy[0][::-1, 3] < 0  # holes' contours have a parent
    return rects if outer.all() else rects[outer]


def boxes_that_meet(boxes) -> np.ndarray:
    """``(K,)`` bool: the box meets another one (boxes ``(K, 4)``
    ``[x_min, y_min, x_max, y_max]`` inclusive)."""
    k = len(boxes)
    out = np.zeros(k, dtype=bool)
    if k < 2:
        return out
    if k > _PAIRWISE_LIMIT:
        if np.all(boxes[1:, 1] >= boxes[:-1, 1]):  # raster order, as component_boxes gives
            a, b = _pairs_sorted(boxes, np.arange(k), axis=1)
        else:
            a, b = _pairs_sorted(boxes, np.argsort(boxes[:, 0], kind="stable"), axis=0)
        out[a] = out[b] = True
        return out
    hit = (boxes[:, None, 0] <= boxes[None, :, 2]) & (boxes[None, :, 0] <= boxes[:, None, 2])
    hit &= boxes[:, None, 1] <= boxes[None, :, 3]
    hit &= boxes[None, :, 1] <= boxes[:, None, 3]
    if np.count_nonzero(hit) == k:  # each box meets itself only
        return out
    return np.count_nonzero(hit, axis=1) > 1


def _pairs_sorted(boxes, order, axis):
    """Indices ``(a, b)`` of the pairs of boxes that meet, by a sweep: with the boxes in
    ``order`` of their start along ``axis`` (0: x, 1: y), a box can only meet the
    following ones that start before it ends, so only those pairs are compared."""
    start = boxes[order, axis]
    reach = np.searchsorted(start, boxes[order, axis + 2], side="right")
    counts = reach - np.arange(len(start)) - 1
    total = int(counts.sum())
    first = np.repeat(np.arange(len(start)), counts)
    second = first + 1 + np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    a, b = order[first], order[second]
    p, q = boxes[a], boxes[b]
    meet = (p[:, 0] <= q[:, 2]) & (q[:, 0] <= p[:, 2]) & (p[:, 1] <= q[:, 3]) & (
        q[:, 1] <= p[:, 3])
    return a[meet], b[meet]


def _squares(boxes, h, w):
    """For components' ``boxes`` (``(K, 4)`` inclusive) in an ``h × w`` image: the boxes
    grown by a pixel (the 3 × 3 neighbourhood) within the image, the side ``S`` of the
    windows (the largest grown box), the corners ``(K, 2)`` of the ``S × S`` squares
    around the grown boxes moved inside the image, and ``(K,)`` bool: the box reaches
    the image edge. None where a window would exceed :data:`MAX_WINDOW` or the image."""
    grown = np.empty_like(boxes)
    grown[:, :2] = np.maximum(boxes[:, :2] - 1, 0)
    grown[:, 2] = np.minimum(boxes[:, 2] + 1, w - 1)
    grown[:, 3] = np.minimum(boxes[:, 3] + 1, h - 1)
    extent = grown[:, 2:] - grown[:, :2]
    size = int(extent.max()) + 1
    if size > MAX_WINDOW or size > min(h, w):
        return None
    corner = np.minimum(np.maximum(grown[:, :2] - (size - 1 - extent) // 2, 0),
                        [w - size, h - size])
    edge = (boxes[:, 0] == 0) | (boxes[:, 1] == 0) | (boxes[:, 2] == w - 1) | (
        boxes[:, 3] == h - 1)
    return grown, size, corner, edge


def _crowded(meeting) -> bool:
    """Too many components meet others for crops to pay: the whole frame takes the
    general path."""
    return np.count_nonzero(meeting) > max(4, len(meeting) // 4)
