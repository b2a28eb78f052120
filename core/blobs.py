"""The blobs of one image in three equivalent forms, built in one pass where possible.

:func:`extract_blobs` returns a :class:`Blobs` holding, for the same blobs,

- the comparator's run-length :class:`~core.segments.Segments` (what binary estimators use),
- the data selector's grey pixels as flat :class:`~core.selection.BlobPixels`, and
- :class:`BlobWindows`: each blob's surroundings cut out as one window of a dense
  ``(K, S, S)`` stack, on which grey estimators run with a handful of array operations.

Each form is built on first use from whichever exists. The fast path reads the image only
in OpenCV (the pixel-rate stages the camera hardware does at video rate): the maximum of
each pair of rows, its threshold at the selection level, pairs of columns of that (a 16-bit
view), and contour tracing on that quarter image for the components' boxes. Then one
indexing operation gathers an ``S × S`` square around every component into a stack with
empty separator rows and columns, and all the rest is array operations on that small
stack, done only for what is asked for (binary estimators never compute the grey
selection or the background). One labelling of the stack checks that each square holds
one component with one comparator blob. Frames where that fails (touching markers), where
components' neighbourhoods meet or blobs are large take the general path of
:mod:`core.segments` and :mod:`core.selection`, which gives the same result (the tests
compare the two).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from . import compiled
from .segments import Segments, find_segments, merge_segments, segment_pixels
from .selection import BlobPixels, bytes_per_frame, merge_pixels, select_pixels

__all__ = ["Blobs", "BlobWindows", "extract_blobs", "component_boxes", "row_pair_max"]

#: Largest window side (pixels) the one-pass path cuts; larger blobs take the general path.
MAX_WINDOW = 40

#: Empty rows and columns after each window (see :class:`BlobWindows`).
MARGIN = 2

#: Above this many boxes the isolation test sweeps instead of comparing all pairs.
_PAIRWISE_LIMIT = 256


@dataclass(frozen=True, eq=False)
class BlobWindows:
    """Blobs cut out as windows of one dense stack (all windows the same size).

    Window ``i`` holds blob ``blob[i]``; its pixel ``[r, c]`` is the image pixel
    ``(x, y) = origin[i] + (c, r)``. Pixels of a window that do not belong to its blob are
    False in every mask (their values are meaningless). The last :data:`MARGIN` (2) rows
    and columns of every window are such pixels, with value 0: so on the flattened
    ``(K S S,)`` arrays a selected pixel's neighbours up to two steps along its row
    (``± 1, ± 2``) or column (``± S, ± 2 S``) are its own window's pixels or unselected
    zeros, and never another window's (indices below 0 wrap to the last window's margin).

    Attributes
    ----------
    blob : (K,) int64
        Blob index of each window.
    values : (K, S, S) ndarray
        Raw grey values (0 in the margin).
    selected : (K, S, S) bool
        The pixels the data selector stores for the blob.
    above : (K, S, S) bool
        Selected pixels above the selection level.
    comparator : (K, S, S) bool
        Pixels above the comparator threshold.
    origin : (K, 2) int64
        ``(x, y)`` of each window's pixel ``[0, 0]``.
    background, plateau : (K,) float64
    """

    blob: np.ndarray
    values: np.ndarray
    selected: np.ndarray
    above: np.ndarray
    comparator: np.ndarray
    origin: np.ndarray
    background: np.ndarray
    plateau: np.ndarray

    @property
    def size(self) -> int:
        return self.values.shape[1]


class _Stack:
    """Isolated components cut out of the image as one ``(K, S + M, S + M)`` stack.

    Window ``k`` (blob ``k``: windows are in blob order) is ``[k, :S, :S]``, an ``S × S``
    square of image pixels that holds the blob's whole 3 × 3 neighbourhood and no other
    pixel above the selection level (checked by labelling, or ensured by zeroing the cells
    outside the component's grown box); the ``M`` (:data:`MARGIN`) separator rows
    ``[k, S:]`` and columns ``[:, S:]`` are zero. So on the flat stack a cell's
    row neighbours up to ``± M`` and its column neighbours up to ``± M (S + M)`` never
    belong to another window, and the stack reshaped to ``(K (S + M), S + M)`` is an image
    in which windows never touch. ``index`` holds each cell's flat image index. The
    masks, background and plateau are computed on first use.
    """

    def __init__(self, values, index, comp, edge, width, threshold, level, mode, background):
        self.values, self.index, self.comp = values, index, comp
        self.edge = edge  # (K,) the component's box reaches the image edge
        self.width, self.threshold, self.level, self.mode = width, threshold, level, mode
        self.given_background = background
        self.box = np.arange(len(values))  # the box (of those cut) of each window
        self._cache = {}

    def __len__(self) -> int:
        return len(self.values)

    def _get(self, name, make):
        if name not in self._cache:
            self._cache[name] = make()
        return self._cache[name]

    @property
    def low(self) -> np.ndarray:
        """Cells above the selection level (the component itself)."""
        if self.level == self.threshold:
            return self.comp
        return self._get("low", lambda: _above(self.values, self.level))

    def _statistics(self) -> None:
        """Dilation, ring background and plateau in one compiled pass, where numba is."""
        if compiled.AVAILABLE and "dilated" not in self._cache:
            dilated, background, plateau = compiled.window_statistics(
                self.values, self.low, self.level)
            self._cache.update(dilated=dilated, background=background, plateau=plateau)

    @property
    def dilated(self) -> np.ndarray:
        """The 3 × 3 dilation of :attr:`low` (separators kept False)."""
        self._statistics()
        return self._get("dilated", lambda: _dilate(self.low))

    @property
    def selected(self) -> np.ndarray:
        return self.dilated if self.mode == "neighbours" else self.low

    @property
    def fvalues(self) -> np.ndarray:
        return self._get("fvalues", lambda: self.values.astype(np.float64))

    @property
    def plateau(self) -> np.ndarray:
        # every cell above the level is the blob's own and selected: the window maximum
        self._statistics()
        return self._get("plateau", lambda: self.values.reshape(len(self), -1).max(axis=1)
                         .astype(np.float64))

    @property
    def background(self) -> np.ndarray:
        if self.given_background is not None:
            return np.full(len(self), float(self.given_background))
        self._statistics()
        return self._get("background", lambda: _ring_background(
            self.values, self.dilated ^ self.low, self.level))

    @property
    def origin(self) -> np.ndarray:
        """``(x, y)`` of each window's first cell, ``(K, 2)`` int64."""
        y0, x0 = np.divmod(self.index[:, 0, 0], self.width)
        return np.column_stack([x0, y0])

    def take(self, keep: np.ndarray) -> _Stack:
        """The windows ``keep`` (indices, increasing), caches included."""
        out = _Stack(self.values[keep], self.index[keep], self.comp[keep], self.edge[keep],
                     self.width, self.threshold, self.level, self.mode,
                     self.given_background)
        out._cache = {k: v[keep] for k, v in self._cache.items()}
        out.box = self.box[keep]
        return out

    def windows(self) -> BlobWindows:
        return BlobWindows(np.arange(len(self)), self.values, self.selected, self.low,
                           self.comp, self.origin, self.background, self.plateau)

    def areas(self) -> np.ndarray:
        return self.comp.reshape(len(self), -1).view(np.uint8).sum(axis=1, dtype=np.int64)

    def touches_border(self, shape) -> np.ndarray:
        h, w = shape
        out = np.zeros(len(self), dtype=bool)
        near = np.flatnonzero(self.edge)  # only components at the edge can reach it
        if len(near):
            k, cell = np.nonzero(self.comp[near].reshape(len(near), -1))
            y, x = np.divmod(self.index[near].reshape(len(near), -1)[k, cell], w)
            at = (y == 0) | (x == 0) | (y == h - 1) | (x == w - 1)
            out[near[k[at]]] = True
        return out

    def _runs(self, mask):
        """Flat positions of the first cell of each run of ``mask`` along rows, and the
        runs' lengths (every row ends in a separator cell, so runs never wrap)."""
        step = np.diff(mask.ravel().view(np.int8), prepend=np.int8(0))
        starts = np.flatnonzero(step == 1)
        return starts, np.flatnonzero(step == -1) - starts

    def segments(self, shape) -> Segments:
        starts, length = self._runs(self.comp)
        first = self.index.ravel()[starts]
        order = np.argsort(first, kind="stable")  # raster order over all windows
        y, x1 = np.divmod(first[order], self.width)
        length = length[order]
        blob = starts[order] // self.values[0].size
        return Segments(y.astype(np.int32), (x1 + length - 1).astype(np.int32),
                        length.astype(np.int32), blob.astype(np.int32), len(self),
                        tuple(shape))

    def pixels(self) -> BlobPixels:
        n = len(self)
        flat = np.flatnonzero(self.selected)
        image_index = self.index.ravel()[flat]
        y = image_index // self.width
        x = image_index - y * self.width
        blob = flat // self.values[0].size
        return BlobPixels(
            y, x, self.fvalues.ravel()[flat], blob, np.searchsorted(blob, np.arange(n + 1)),
            self.low.ravel()[flat], self.background, self.plateau,
            np.zeros(n, dtype=bool), self.mode, self.level,
        )

    def bytes_per_frame(self, *, grey: bool, value_bytes: int) -> int:
        mask = self.selected if grey else self.comp
        total = 6 * len(self._runs(mask)[0])
        return total + (value_bytes * int(np.count_nonzero(mask)) if grey else 0)


def _above(values: np.ndarray, level: float) -> np.ndarray:
    """``values > level`` (``level >= 0``); integer values are compared with an integer of
    their own type (``v > level`` is ``v > floor(level)`` for integers), which avoids a
    conversion of every value to float."""
    if values.dtype.kind == "u":
        bound = math.floor(level)
        if bound >= (1 << (8 * values.itemsize)) - 1:
            return np.zeros(values.shape, dtype=bool)
        return values > values.dtype.type(bound)
    return values > level


def _dilate(mask: np.ndarray) -> np.ndarray:
    """3 × 3 dilation of each window of a :class:`_Stack` mask, separators left False.

    On the flat stack: along rows (``± 1``), then along columns (``± (S + M)``); the
    separator cells (False in ``mask``) keep the windows apart."""
    k, rows, cols = mask.shape
    flat = mask.ravel()
    along = flat.copy()
    along[1:] |= flat[:-1]
    along[:-1] |= flat[1:]
    out = along.copy()
    out[cols:] |= along[:-cols]
    out[:-cols] |= along[cols:]
    out = out.reshape(k, rows, cols)
    out.reshape(k, -1)[:] &= _inner_cells(rows - MARGIN)
    return out


def _inner_cells(size: int) -> np.ndarray:
    """``((S + M)²,)`` bool: the cells of a stack window that are not separators."""
    inner = np.zeros((size + MARGIN, size + MARGIN), dtype=bool)
    inner[:size, :size] = True
    return inner.ravel()


def _ring_background(values, ring, level):
    """Per-window background from the ring pixels (see :func:`core.selection.ring_background`).

    Unsigned integer values are summed as integers (exact, and twice as fast as floats;
    ``v <= t`` is ``v <= floor(t)`` for integers); row sums by ``np.add.reduce``, not a
    BLAS product, whose threads stall on a busy machine."""
    n = len(values)
    v = values.reshape(n, -1)
    r = ring.reshape(n, -1)
    whole = v.dtype.kind == "u"  # at most (MAX_WINDOW + MARGIN)² values below 2**16 each
    if not whole:
        v = v.astype(np.float64)

    def sums(mask):  # count and sum of the values under mask, per window
        if whole:
            return (np.add.reduce(mask.view(np.uint8), axis=1, dtype=np.int32),
                    np.add.reduce(v * mask, axis=1, dtype=np.int32))
        f = mask.astype(np.float64)
        return np.add.reduce(f, axis=1), np.einsum("ij,ij->i", v, f)

    count, total = sums(r)
    first = total / np.maximum(count, 1)
    limit = first + 0.25 * (level - first)  # as ring_background
    if whole:
        limit = np.floor(limit).astype(v.dtype)  # 0 <= limit <= level
    count, total = sums((v <= limit[:, None]) & r)
    return np.divide(total, count, out=first, where=count > 0)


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
        """Data volume the camera sends for this frame (see :func:`core.selection.bytes_per_frame`):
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
        Data-selector mode (see :mod:`core.selection`; ``"boundary"`` takes the general
        path).
    background : float, optional
        Known background; default per blob: the trimmed mean of the below-level pixels of
        its 3 × 3 ring (see :func:`core.selection.ring_background`).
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
    # contours are traced on 2 x 2 cells (row pairs' maximum, then pairs of columns): a
    # quarter of the pixels to scan; a box then spans whole cells, and a cell may join
    # components, which _cut tells apart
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
    grown = np.empty_like(boxes)  # by a pixel (the 3 × 3 neighbourhood), in the image
    grown[:, :2] = np.maximum(boxes[:, :2] - 1, 0)
    grown[:, 2] = np.minimum(boxes[:, 2] + 1, w - 1)
    grown[:, 3] = np.minimum(boxes[:, 3] + 1, h - 1)
    extent = grown[:, 2:] - grown[:, :2]
    size = int(extent.max()) + 1
    if size > MAX_WINDOW or size > min(h, w):
        return general
    meeting = _meeting(grown)  # those take the general path, on crops
    if np.count_nonzero(meeting) > max(4, len(grown) // 4):  # a crowded frame
        return general
    # squares around the grown boxes, moved inside the image
    corner = np.minimum(np.maximum(grown[:, :2] - (size - 1 - extent) // 2, 0),
                        [w - size, h - size])
    edge = (boxes[:, 0] == 0) | (boxes[:, 1] == 0) | (boxes[:, 2] == w - 1) | (
        boxes[:, 3] == h - 1)
    stack = None
    if not meeting.all():
        alone = np.flatnonzero(~meeting)
        args = (image, corner[alone], size, edge[alone], float(threshold), level, mode,
                background, pooled)
        # whole squares; where one reaches another component (likely if some boxes
        # meet), only the grown boxes
        stack, several = _cut(*args, grown[alone] if meeting.any() else None)
        if several.any() and not meeting.any():
            stack, several = _cut(*args, grown[alone])
        if several.any():  # touching markers and the like: on crops too
            meeting[alone[stack.box[several]]] = True
            if np.count_nonzero(meeting) > max(4, len(grown) // 4):
                return general
            stack = stack.take(np.flatnonzero(~several)) if not several.all() else None
    if stack is None and not meeting.any():  # nothing above the threshold
        return general
    if not meeting.any():
        return Blobs((h, w), threshold, level, mode, background, image, stack=stack)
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
    segments = [] if stack is None else [stack.segments((h, w))]
    pixels = [] if stack is None or not grey else [stack.pixels()]
    for i in range(n_groups):
        boxes = g[group == i]
        x0, y0 = boxes[:, :2].min(axis=0)
        x1, y1 = boxes[:, 2:].max(axis=0)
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
    merged, labels = merge_segments(segments, (h, w))
    return Blobs((h, w), b.threshold, b.level, b.mode, b._background, image, merged,
                 merge_pixels(pixels, labels, merged.n_blobs) if grey else None)


def _cut(image, corner, size, edge, threshold, level, mode, background, joined, grown):
    """The :class:`_Stack` of the squares at ``corner`` (``(K, 2)`` x, y), with the cells
    outside ``grown`` zeroed unless it is None (None if no square holds a comparator
    pixel), and ``(n,)`` bool: the window holds several components or several blobs
    (whole squares may reach beyond the grown boxes, ``joined`` boxes may hold several
    components, and touching markers are one component). ``stack.box`` is the square of
    each window."""
    h, w = image.shape
    k = len(corner)
    # the separator row and column re-read the last ones (and are zeroed below)
    at = np.minimum(np.arange(size + MARGIN), size - 1)
    index = (corner[:, 1] * w + corner[:, 0])[:, None] + ((at * w)[:, None] + at).ravel()
    index = index.reshape(k, size + MARGIN, size + MARGIN)
    values = image.ravel().take(index)
    if grown is None:
        values.reshape(k, -1)[:] *= _inner_cells(size)  # the separators
    else:  # the cells outside each grown box, separators included
        cells = np.arange(size + MARGIN)
        inside = []
        for axis in (1, 0):
            start = grown[:, axis] - corner[:, axis]
            stop = grown[:, axis + 2] - corner[:, axis]
            inside.append((cells >= start[:, None]) & (cells <= stop[:, None]))
        values *= inside[0][:, :, None] & inside[1][:, None, :]
    comp = _above(values, threshold)
    # blobs are numbered in raster order of their first comparator pixel
    flat = comp.reshape(k, -1)
    first = flat.argmax(axis=1)
    window = np.arange(k)
    lit = flat[window, first]
    key = index.reshape(k, -1)[window, first]
    n_lit = int(np.count_nonzero(lit))
    if n_lit == 0:
        return None, np.zeros(0, dtype=bool)
    order = window
    if n_lit < k or np.any(key[1:] < key[:-1]):  # (the boxes are usually in order)
        if n_lit < k:  # components above the selection level only: not markers
            key = np.where(lit, key, h * w)
        order = np.argsort(key, kind="stable")[:n_lit]
        values, index, comp, edge = values[order], index[order], comp[order], edge[order]
    stack = _Stack(values, index, comp, edge, w, threshold, level, mode, background)
    stack.box = order
    # one component above the selection level per window (unless the boxes guarantee
    # it), and one comparator blob in it (unless the two are the same)
    masks = [stack.low] if grown is None or joined else []
    if level < threshold:
        masks.append(comp)
    return stack, _several_blobs(masks, n_lit)


def _several_blobs(masks, n) -> np.ndarray:
    """``(n,)`` bool: some :class:`_Stack` mask in ``masks`` (each with some pixels in
    every window) is not one 8-connected blob in the window. One labelling of all the
    masks' windows, which the separators keep apart."""
    if not masks:
        return np.zeros(n, dtype=bool)
    mosaic = masks[0] if len(masks) == 1 else np.concatenate(masks)
    flat = mosaic.reshape(-1, mosaic.shape[2]).view(np.uint8)
    count, labels = cv2.connectedComponentsWithAlgorithm(flat, 8, cv2.CV_32S,
                                                         cv2.CCL_SPAGHETTI)
    if count - 1 == len(mosaic):
        return np.zeros(n, dtype=bool)
    # labels grow along the mosaic, so each window's labels are a contiguous range
    labels = labels.reshape(len(mosaic), -1)
    top = labels.max(axis=1)
    bottom = np.where(labels > 0, labels, top[:, None]).min(axis=1)
    return (top - bottom > 0).reshape(len(masks), n).any(axis=0)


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
