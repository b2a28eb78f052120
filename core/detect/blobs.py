"""The blobs of one image in three equivalent forms, built in one pass where possible.

:func:`extract_blobs` returns a :class:`Blobs` holding, for the same blobs,

- the comparator's run-length :class:`~core.detect.segments.Segments` (what binary estimators use),
- the data selector's grey pixels as flat :class:`~core.detect.selection.BlobPixels`, and
- :class:`BlobWindows`: each blob's surroundings cut out as one window of a dense
  ``(K, S, S)`` stack, on which grey estimators run with a handful of array operations.

Each form is built on first use from whichever exists. The fast path reads the image
once, in the pixel-rate stage the camera hardware does at video rate: the compiled scan
of :mod:`core.detect.kernels.scan` compares the rows with the selection level and the
comparator threshold into runs and joins them into exact 8-connected components, with
their boxes and the number of comparator blobs in each. Each isolated component with one
comparator blob is cut out as an ``S × S`` square holding its box grown by a pixel, in a
stack with empty separator rows and columns, and all the rest is array operations or
compiled kernels on that small stack, done only for what is asked for (binary estimators
never compute the grey selection or the background). Without numba the components come
from OpenCV instead: contour tracing on 2 × 2 cells (the maximum of each pair of rows,
thresholded, then pairs of columns as a 16-bit view), squares gathered by one indexing
operation and one labelling of the stack to check that each square holds one component
with one comparator blob. Components whose neighbourhoods meet, components holding
several comparator blobs (touching markers) take the general path of
:mod:`core.detect.segments` and :mod:`core.detect.selection` on crops (with the compiled scan, also
components too large for a window, and all crops in one compiled pass of
:mod:`core.detect.kernels.crops`); frames with more than :data:`MAX_CROPS` such components
(without numba: more than a quarter of them, or a large blob) take it on the whole image.
It gives the same result (the tests compare the paths).
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from .segments import Segments, find_segments, merge_segments, segment_pixels
from .selection import BlobPixels, bytes_per_frame, merge_pixels, select_pixels
from .windows import MARGIN, BlobWindows, WindowStack, above_level, cut_windows

__all__ = ["Blobs", "BlobWindows", "extract_blobs", "component_boxes", "row_pair_max"]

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


class Blobs:
    """The blobs of one image (see the module docstring); forms are built lazily."""

    def __init__(self, shape, threshold, level, mode, background, image,
                 segments=None, pixels=None, windows=None, stack=None):
        self.shape = tuple(shape)
        self.threshold = float(threshold)
        self.level = float(level)
        self.mode = mode
        self._background = background
        self._image = image
        self._segments = segments
        self._pixels = pixels
        self._windows = windows
        self._stack = stack

    @property
    def one_pass(self) -> bool:
        """True when the blobs were cut out in one pass (the fast path)."""
        return self._stack is not None

    @property
    def windows_native(self) -> bool:
        """True when windows are the cheapest form: a stack cut in one pass holds the
        blobs, or some of them (the rest from crops)."""
        return self._stack is not None

    @property
    def n_blobs(self) -> int:
        if self._stack is not None:
            return len(self._stack)
        return self.segments.n_blobs

    @property
    def segments(self) -> Segments:
        if self._segments is None:
            if self._stack is not None:
                self._segments = self._stack.segments(self.shape)
            else:
                self._segments = find_segments(self._image, self.threshold)
        return self._segments

    @property
    def pixels(self) -> BlobPixels:
        if self._pixels is None:
            if self._stack is not None:
                self._pixels = self._stack.pixels()
            else:
                self._pixels = select_pixels(self._image, self.segments, level=self.level,
                                             mode=self.mode, background=self._background)
        return self._pixels

    @property
    def windows(self) -> list[BlobWindows]:
        if self._windows is None:
            if self._stack is not None:
                self._windows = [self._stack.windows()]
            else:
                self._windows = _windows_from_pixels(self.pixels, self.segments)
        return self._windows

    def areas(self) -> np.ndarray:
        """Pixels above threshold ``(n_blobs,)`` of each blob."""
        if self._stack is not None:
            return self._stack.areas()
        return self.segments.blob_areas()

    def touches_border(self) -> np.ndarray:
        """Boolean ``(n_blobs,)``: the blob's comparator pixels reach the image edge."""
        if self._stack is not None:
            return self._stack.touches_border(self.shape)
        return self.segments.touches_border()

    def bytes_per_frame(self, *, grey: bool, value_bytes: int = 1) -> int:
        """Data volume the camera sends for this frame (see :func:`core.detect.selection.bytes_per_frame`):
        6 bytes per comparator run for binary estimators; 6 per run of stored pixels plus
        ``value_bytes`` per stored grey value for grey ones."""
        if self._stack is not None and self._pixels is None:
            return self._stack.bytes_per_frame(grey=grey, value_bytes=value_bytes)
        return bytes_per_frame(self.segments, self.pixels if grey else None,
                               value_bytes=value_bytes)

    def select(self, keep_blobs) -> Blobs:
        """The blobs where ``keep_blobs`` (``(n_blobs,)`` bool) is true, renumbered."""
        keep_blobs = np.asarray(keep_blobs, dtype=bool)
        new = np.cumsum(keep_blobs) - 1
        windows = None
        if self._windows is not None and self._stack is None:
            windows = []
            for w in self._windows:
                m = keep_blobs[w.blob]
                windows.append(BlobWindows(
                    new[w.blob[m]], w.values[m], w.selected[m], w.above[m], w.comparator[m],
                    w.origin[m], w.background[m], w.plateau[m]))
        return Blobs(
            self.shape, self.threshold, self.level, self.mode, self._background, self._image,
            None if self._segments is None else self._segments.select(keep_blobs),
            None if self._pixels is None else self._pixels.select(keep_blobs),
            windows,
            None if self._stack is None else self._stack.take(np.flatnonzero(keep_blobs)),
        )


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


def _meeting(boxes) -> np.ndarray:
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


def row_pair_max(image: np.ndarray) -> np.ndarray | None:
    """``(H / 2, W)`` maximum of each pair of rows ``2i, 2i + 1`` of an ``(H, W)`` image
    (None where ``H`` is odd or the rows are not contiguous)."""
    if image.shape[0] % 2 or image.strides[1] != image.itemsize:
        return None
    return cv2.max(image[0::2], image[1::2])


def extract_blobs(
    image: np.ndarray,
    *,
    threshold: float,
    level: float,
    mode: str = "neighbours",
    background: float | None = None,
    row_pairs: np.ndarray | None = None,
) -> Blobs:
    """Find the blobs of ``image > threshold`` and the grey pixels selected around them.

    Parameters
    ----------
    image : (H, W) ndarray
        Grey image, raw counts.
    threshold : float
        Comparator level (``value > threshold`` is part of a blob).
    level : float
        Selection level, ``<= threshold``.
    mode : {"neighbours", "above", "boundary"}
        Data-selector mode (see :mod:`core.detect.selection`; ``"boundary"`` takes the general
        path).
    background : float, optional
        Known background; default per blob: the trimmed mean of the below-level pixels of
        its 3 × 3 ring (see :func:`core.detect.selection.ring_background`).
    row_pairs : (H / 2, W) ndarray, optional
        :func:`row_pair_max` of ``image``, if the caller has it already.

    Returns
    -------
    Blobs
    """
    h, w = image.shape
    level = min(float(level), float(threshold))
    general = Blobs((h, w), threshold, level, mode, background, image)
    # the one-pass path pads with zeros, which must lie at or below the selection level
    if mode not in ("neighbours", "above") or not level >= 0:
        return general
    from .kernels import scan as compiled_scan  # imports numba

    found = compiled_scan.find_components(image, threshold, level)
    if found is not None:
        return _from_components(general, found)
    # without the compiled scan, contours are traced on 2 x 2 cells (row pairs' maximum,
    # then pairs of columns): a quarter of the pixels to scan; a box then spans whole
    # cells, and a cell may join components, which cut_windows tells apart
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
        return general
    if pooled:  # row pairs to rows
        boxes[:, 1] *= 2
        boxes[:, 3] = 2 * boxes[:, 3] + 1
    if columns:
        boxes[:, 0] *= 2
        boxes[:, 2] = 2 * boxes[:, 2] + 1
    squares = _squares(boxes, h, w)
    if squares is None:
        return general
    grown, size, corner, edge = squares
    meeting = _meeting(grown)  # those take the general path, on crops
    if _crowded(meeting):
        return general
    stack = None
    if not meeting.all():
        alone = np.flatnonzero(~meeting)
        args = (image, corner[alone], size, edge[alone], float(threshold), level, mode,
                background, pooled)
        # whole squares; where one reaches another component (likely if some boxes
        # meet), only the grown boxes
        stack, several = cut_windows(*args, grown[alone] if meeting.any() else None)
        if several.any() and not meeting.any():
            stack, several = cut_windows(*args, grown[alone])
        if several.any():  # touching markers and the like: on crops too
            meeting[alone[stack.box[several]]] = True
            if _crowded(meeting):
                return general
            stack = stack.take(np.flatnonzero(~several)) if not several.all() else None
    if stack is None and not meeting.any():  # nothing above the threshold
        return general
    if not meeting.any():
        return Blobs((h, w), threshold, level, mode, background, image, stack=stack)
    return _with_crops(general, stack, grown, meeting)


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


def _from_components(general, found):
    """The one-pass :class:`Blobs` from the compiled scan's exact components
    (:func:`core.detect.kernels.scan.find_components`): every isolated component with one
    comparator blob becomes a window holding its grown box; components whose grown boxes
    meet, that hold several comparator blobs (touching markers) or are too large for a
    window take the general path on crops; components with no comparator pixel are not
    markers."""
    from .kernels import scan as compiled_scan

    image, (h, w) = general._image, general.shape
    if len(found.boxes) == 0:
        return general
    grown, size, corner, edge, meeting, crowded = compiled_scan.squares(
        found, (h, w), MAX_WINDOW, MAX_CROPS)
    if crowded:
        return general
    alone = np.flatnonzero(~meeting & (found.blobs > 0))
    stack = None
    if len(alone):
        # blobs are numbered in raster order of their first comparator pixel
        alone = alone[np.argsort(found.first[alone], kind="stable")]
        values = compiled_scan.cut_grown(image, corner[alone], grown[alone], size, MARGIN)
        stack = WindowStack(values, corner[alone],
                            above_level(values, general.threshold), edge[alone], w,
                            general.threshold, general.level, general.mode,
                            general._background)
    if not meeting.any():
        return general if stack is None else Blobs(
            (h, w), general.threshold, general.level, general.mode, general._background,
            image, stack=stack)
    return _with_crops(general, stack, grown, meeting)


def _with_crops(general, stack, grown, meeting):
    """The blobs of the one-pass ``stack`` and, by the general path on crops of the image
    around each group of meeting boxes, of those components, as one :class:`Blobs`."""
    b = general
    image, (h, w) = b._image, b.shape
    idx = np.flatnonzero(meeting)
    g = grown[idx]
    hit = (g[:, None, 0] <= g[None, :, 2]) & (g[None, :, 0] <= g[:, None, 2]) & (
        g[:, None, 1] <= g[None, :, 3]) & (g[None, :, 1] <= g[:, None, 3])
    group = np.arange(len(g))  # groups of meeting boxes: the closure of hit
    for _ in range(len(g)):
        joined = np.min(np.where(hit, group[None, :], len(g)), axis=1)
        if np.array_equal(joined, group):
            break
        group = joined[joined]
    group = np.unique(group, return_inverse=True)[1]
    n_groups = group.max() + 1
    grey = b.level < b.threshold  # else only segments are needed
    from .kernels import crops as compiled_select  # imports numba

    order = np.argsort(group, kind="stable")
    members = g[order]
    box_ptr = np.searchsorted(group[order], np.arange(n_groups + 1))
    rects = np.column_stack([np.minimum.reduceat(members[:, 0], box_ptr[:-1]),
                             np.minimum.reduceat(members[:, 1], box_ptr[:-1]),
                             np.maximum.reduceat(members[:, 2], box_ptr[:-1]),
                             np.maximum.reduceat(members[:, 3], box_ptr[:-1])])
    found = compiled_select.group_blobs(image, rects, members, box_ptr, b.threshold, b.level,
                                        b.mode, b._background, grey)
    if found is not None:  # all groups in one compiled pass
        segments, pixels = [found[0]], [found[1]]
    else:
        segments, pixels = _crops_by_arrays(b, rects, members, box_ptr, grey)
    merged, labels = merge_segments(segments, (h, w))
    crops = Blobs((h, w), b.threshold, b.level, b.mode, b._background, image, merged,
                  merge_pixels(pixels, labels, merged.n_blobs) if grey else None)
    return crops if stack is None else _MixedBlobs(crops, stack)


def _crops_by_arrays(b, rects, members, box_ptr, grey):
    """What :func:`core.detect.kernels.crops.group_blobs` gives, a crop at a time with the array
    code: lists of each crop's segments and (if ``grey``) pixels."""
    image, (h, w) = b._image, b.shape
    segments, pixels = [], []
    for i, (x0, y0, x1, y1) in enumerate(rects):
        boxes = members[box_ptr[i]:box_ptr[i + 1]]
        crop = image[y0:y1 + 1, x0:x1 + 1]
        seg = find_segments(crop, b.threshold)
        # the crop's blobs that start in the group's boxes (others are parts of others)
        first = np.unique(seg.blob, return_index=True)[1]  # each blob's first segment
        fx, fy = seg.x1[first] + x0, seg.y[first] + y0
        keep = ((boxes[:, 0] <= fx[:, None]) & (fx[:, None] <= boxes[:, 2]) & (
            boxes[:, 1] <= fy[:, None]) & (fy[:, None] <= boxes[:, 3])).any(axis=1)
        if grey:
            px = select_pixels(crop, seg, level=b.level, mode=b.mode,
                               background=b._background).select(keep)
            pixels.append(replace(px, y=px.y + y0, x=px.x + x0))
        seg = seg.select(keep)
        segments.append(replace(seg, y=seg.y + np.int32(y0), x2=seg.x2 + np.int32(x0),
                                shape=(h, w)))
    return segments, pixels


class _MixedBlobs(Blobs):
    """The blobs of a one-pass ``stack`` and of the general path on crops (``crops``, a
    :class:`Blobs` with segments and, for grey selections, pixels), numbered together in
    raster order of their first comparator pixels. Each part gives what it has: windows
    from both (the stack's cut in one pass), areas and border flags from both; segments
    and pixels are merged on first use."""

    def __init__(self, crops: Blobs, stack):
        super().__init__(crops.shape, crops.threshold, crops.level, crops.mode,
                         crops._background, crops._image, stack=stack)
        self._crops = crops
        k = len(stack)
        first = stack.comp.reshape(k, -1).argmax(axis=1)  # flat image index of the first
        stack_key = stack.index.reshape(k, -1)[np.arange(k), first]  # comparator pixel
        seg = crops.segments
        start = np.unique(seg.blob, return_index=True)[1]
        crop_key = seg.y[start].astype(np.int64) * self.shape[1] + seg.x1[start]
        order = np.argsort(np.concatenate([stack_key, crop_key]), kind="stable")
        position = np.empty(len(order), np.int64)
        position[order] = np.arange(len(order))
        self._position = (position[:k], position[k:])  # of the stack's, the crops' blobs

    @property
    def one_pass(self) -> bool:
        return False

    @property
    def n_blobs(self) -> int:
        return len(self._stack) + self._crops.n_blobs

    @property
    def segments(self) -> Segments:
        if self._segments is None:
            self._segments = merge_segments(
                [self._stack.segments(self.shape), self._crops.segments], self.shape)[0]
        return self._segments

    @property
    def pixels(self) -> BlobPixels:
        if self._pixels is None:
            self._pixels = merge_pixels([self._stack.pixels(), self._crops.pixels],
                                        list(self._position), self.n_blobs)
        return self._pixels

    @property
    def windows(self) -> list[BlobWindows]:
        if self._windows is None:
            at_stack, at_crops = self._position
            self._windows = [replace(self._stack.windows(), blob=at_stack)] + [
                replace(w, blob=at_crops[w.blob]) for w in self._crops.windows]
        return self._windows

    def _per_blob(self, of_stack, of_crops) -> np.ndarray:
        out = np.empty(self.n_blobs, dtype=np.result_type(of_stack, of_crops))
        out[self._position[0]] = of_stack
        out[self._position[1]] = of_crops
        return out

    def areas(self) -> np.ndarray:
        return self._per_blob(self._stack.areas(), self._crops.areas())

    def touches_border(self) -> np.ndarray:
        return self._per_blob(self._stack.touches_border(self.shape),
                              self._crops.touches_border())

    def bytes_per_frame(self, *, grey: bool, value_bytes: int = 1) -> int:
        # runs never span two blobs, so the parts' volumes add up
        return self._stack.bytes_per_frame(grey=grey, value_bytes=value_bytes) + (
            self._crops.bytes_per_frame(grey=grey, value_bytes=value_bytes))

    def select(self, keep_blobs) -> Blobs:
        keep_blobs = np.asarray(keep_blobs, dtype=bool)
        grey = self.level < self.threshold
        return Blobs(self.shape, self.threshold, self.level, self.mode, self._background,
                     self._image, self.segments.select(keep_blobs),
                     self.pixels.select(keep_blobs) if grey else None)




def _windows_from_pixels(pixels: BlobPixels, segments: Segments) -> list[BlobWindows]:
    """Scatter flat pixels into windows, in buckets of similar size (bounded memory)."""
    n = pixels.n_blobs
    if n == 0:
        return []
    x0 = np.minimum.reduceat(pixels.x, pixels.ptr[:-1]) if len(pixels.x) else np.zeros(n, int)
    x1 = np.maximum.reduceat(pixels.x, pixels.ptr[:-1]) if len(pixels.x) else np.zeros(n, int)
    y0 = pixels.y[pixels.ptr[:-1]]
    y1 = pixels.y[pixels.ptr[1:] - 1]
    side = np.maximum(x1 - x0, y1 - y0) + 1
    bucket = np.ceil(np.log2(np.maximum(side, 8))).astype(int)  # 8, 16, 32, ... px windows
    comp_owner = segments.blob
    out = []
    for b in np.unique(bucket):
        blobs = np.flatnonzero(bucket == b)
        size = int(side[blobs].max()) + MARGIN
        slot = np.full(n, -1)
        slot[blobs] = np.arange(len(blobs))
        m = slot[pixels.blob] >= 0
        k = slot[pixels.blob[m]]
        r = pixels.y[m] - y0[pixels.blob[m]]
        c = pixels.x[m] - x0[pixels.blob[m]]
        shape = (len(blobs), size, size)
        values = np.zeros(shape)
        selected = np.zeros(shape, dtype=bool)
        above = np.zeros(shape, dtype=bool)
        values[k, r, c] = pixels.value[m]
        selected[k, r, c] = True
        above[k, r, c] = pixels.above[m]
        comparator = np.zeros(shape, dtype=bool)
        sm = slot[comp_owner] >= 0
        sk = slot[comp_owner[sm]]
        seg_idx = np.flatnonzero(sm)
        sp, sx = segment_pixels(segments.x1[seg_idx], segments.x2[seg_idx])
        comparator[sk[sp], segments.y[seg_idx][sp] - y0[comp_owner[seg_idx][sp]],
                   sx - x0[comp_owner[seg_idx][sp]]] = True
        out.append(BlobWindows(
            blobs, values, selected, above, comparator,
            np.column_stack([x0[blobs], y0[blobs]]),
            pixels.background[blobs], pixels.plateau[blobs],
        ))
    return out


def find_blobs_general(image, *, threshold, level, mode="neighbours", background=None) -> Blobs:
    """:func:`extract_blobs` without the one-pass path (tests compare the two)."""
    return Blobs(image.shape, threshold, min(level, threshold), mode, background, image)
