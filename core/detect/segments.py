"""Video-digital coordinate conversion: thresholded rows as run-length segments, and blobs.

The PRIMAS hardware compares each video line with a threshold and, at each transition,
latches the running pixel counter. For every *segment* (a run of consecutive
above-threshold pixels on one line) it outputs ``(Y, X2, dX)``: the line number, the
counter value at the end of the run and the run length (paper section 2.1, fig. 2).

Pixel-centre convention
-----------------------
Here ``X2`` is the column index of the *last* above-threshold pixel and ``dX`` the number of
pixels in the run, so the first pixel is ``X1 = X2 - dX + 1``. With pixel centres at integer
coordinates the run covers ``[X1 - 1/2, X2 + 1/2]``, and equation (1)'s mid-segment
``X2 - dX/2`` of the paper (whose counters latch at pixel *edges*) becomes

    ``x_mid = (X2 + 1/2) - dX/2 = (X1 + X2) / 2``.

Blobs (marker images) are 8-connected groups of segments: segments on adjacent lines
belong together when their pixel ranges overlap or touch diagonally.

All arrays are int32 in raster order (by ``y``, then ``x``), which is the order in which the
hardware produces them.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..errors import ImageError

__all__ = [
    "Segments",
    "find_segments",
    "segments_from_mask",
    "label_segments",
    "dilate_segments",
    "segment_pixels",
    "merge_segments",
]


@dataclass(frozen=True, eq=False)
class Segments:
    """Run-length segments of one image, grouped into blobs.

    Attributes
    ----------
    y : (L,) int32
        Line (row) of each segment.
    x2 : (L,) int32
        Column of the last above-threshold pixel of the run.
    dx : (L,) int32
        Run length in pixels (>= 1).
    blob : (L,) int32
        Blob label of each segment, 0 .. n_blobs-1, numbered in raster order of each
        blob's first segment.
    n_blobs : int
    shape : (int, int)
        ``(H, W)`` of the image.
    """

    y: np.ndarray
    x2: np.ndarray
    dx: np.ndarray
    blob: np.ndarray
    n_blobs: int
    shape: tuple[int, int]

    @property
    def x1(self) -> np.ndarray:
        """Column of the first above-threshold pixel of each run, ``X2 - dX + 1``."""
        return self.x2 - self.dx + 1

    def __len__(self) -> int:
        return len(self.y)

    def blob_areas(self) -> np.ndarray:
        """Pixel count ``(n_blobs,)`` of each blob."""
        return np.bincount(self.blob, weights=self.dx, minlength=self.n_blobs).astype(np.int64)

    def blob_bboxes(self) -> np.ndarray:
        """``(n_blobs, 4)`` int array ``[x_min, y_min, x_max, y_max]`` (inclusive), read-only:
        computed on first use and kept (the processor and the estimators ask for them
        several times a frame)."""
        return self._bboxes

    @cached_property
    def _bboxes(self) -> np.ndarray:
        n = self.n_blobs
        out = np.zeros((n, 4), dtype=np.int64)
        if n == 0:
            out.flags.writeable = False
            return out
        # segments grouped by blob (raster order kept within each): reductions per group
        order = np.argsort(self.blob, kind="stable")
        start = np.searchsorted(self.blob[order], np.arange(n))
        y = self.y[order]
        out[:, 0] = np.minimum.reduceat(self.x1[order], start)
        out[:, 1] = y[start]
        out[:, 2] = np.maximum.reduceat(self.x2[order], start)
        out[:, 3] = y[np.append(start[1:], len(y)) - 1]
        out.flags.writeable = False
        return out

    def touches_border(self) -> np.ndarray:
        """Boolean ``(n_blobs,)``: the blob reaches the image edge (its centre is unreliable)."""
        h, w = self.shape
        b = self._bboxes
        return (b[:, 0] == 0) | (b[:, 1] == 0) | (b[:, 2] == w - 1) | (b[:, 3] == h - 1)

    def select(self, keep_blobs: np.ndarray) -> Segments:
        """Segments of the blobs where ``keep_blobs`` (``(n_blobs,)`` bool) is true, relabelled."""
        keep_blobs = np.asarray(keep_blobs, dtype=bool)
        new_label = np.cumsum(keep_blobs) - 1
        m = keep_blobs[self.blob]
        return Segments(
            self.y[m],
            self.x2[m],
            self.dx[m],
            new_label[self.blob[m]].astype(np.int32),
            int(keep_blobs.sum()),
            self.shape,
        )


def segments_from_mask(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run-length encode a binary image row by row.

    The pixel-rate stage (which the hardware does at video rate) is OpenCV's outer
    contour tracing, which skips empty image areas quickly; only the bounding boxes of
    the blobs it finds are then scanned for runs. Small images are scanned whole.

    Parameters
    ----------
    mask : (H, W) bool or uint8
        Non-zero where the video is above threshold.

    Returns
    -------
    y, x1, x2 : (L,) int32
        Row, first and last column of each run, in raster order.
    """
    m = mask.view(np.uint8) if mask.dtype == bool else mask
    m = np.ascontiguousarray(m, dtype=np.uint8)
    h, w = m.shape
    if m.size <= _SMALL_AREA:  # a small image: its pixels in raster order directly
        ys, xs = np.nonzero(m)
        return _runs(ys, xs)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    empty = np.zeros(0, dtype=np.int32)
    if not contours:
        return empty, empty, empty
    lengths = np.fromiter((len(c) for c in contours), dtype=np.int64, count=len(contours))
    pts = np.concatenate(contours).reshape(-1, 2)
    first = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    xa = np.minimum.reduceat(pts[:, 0], first).astype(np.int64)
    xb = np.maximum.reduceat(pts[:, 0], first).astype(np.int64)
    ya = np.minimum.reduceat(pts[:, 1], first).astype(np.int64)
    yb = np.maximum.reduceat(pts[:, 1], first).astype(np.int64)
    # every row of every bounding box, then every pixel of those rows, unless the boxes
    # cover much of the image (a lit floor, a lamp): then the row transitions
    heights = yb - ya + 1
    if int(np.sum(heights * (xb - xa + 1))) > m.size // 8:
        return _row_transitions(m)
    box = np.repeat(np.arange(len(xa)), heights)
    rows = np.arange(int(heights.sum())) - np.repeat(np.cumsum(heights) - heights, heights)
    ry = ya[box] + rows
    rx1, rx2 = xa[box], xb[box]
    seg, xs = segment_pixels(rx1, rx2)
    ys = ry[seg]
    keys = ys * w + xs
    keys = np.unique(keys[m.ravel()[keys] != 0])  # nested boxes repeat pixels; sorted = raster
    return _runs(keys // w, keys % w)


def _row_transitions(m):
    """Runs ``(y, x1, x2)`` (int32) of a uint8 mask from the transitions along its rows:
    one pass of ``(H, W + 1)`` bytes, whatever the mask holds."""
    h, w = m.shape
    step = np.zeros((h, w + 1), np.int8)
    on = (m != 0).view(np.int8)
    step[:, :w] = on
    step[:, 1:] -= on  # +1 where a run starts, -1 one past its end
    starts = np.flatnonzero(step == 1)
    ends = np.flatnonzero(step == -1)
    y, x1 = np.divmod(starts, w + 1)
    return y.astype(np.int32), x1.astype(np.int32), (ends - y * (w + 1) - 1).astype(np.int32)


def _runs(ys, xs):
    """Runs ``(y, x1, x2)`` (int32) of pixels given in raster order."""
    if len(xs) == 0:
        empty = np.zeros(0, dtype=np.int32)
        return empty, empty, empty
    start = np.ones(len(xs), dtype=bool)
    start[1:] = (xs[1:] != xs[:-1] + 1) | (ys[1:] != ys[:-1])
    starts = np.flatnonzero(start)
    ends = np.append(starts[1:], len(xs)) - 1
    return ys[starts].astype(np.int32), xs[starts].astype(np.int32), xs[ends].astype(np.int32)


#: Segments within a box of at most this many pixels are labelled on a mask by OpenCV
#: (much faster there than the sparse-graph labelling, whose fixed cost dominates).
_SMALL_AREA = 1 << 16


def label_segments(
    y: np.ndarray, x1: np.ndarray, x2: np.ndarray, width: int
) -> tuple[np.ndarray, int]:
    """Group raster-ordered segments into 8-connected blobs.

    Two segments on lines ``y`` and ``y + 1`` are connected when
    ``x1_a <= x2_b + 1`` and ``x1_b <= x2_a + 1``.

    Returns
    -------
    labels : (L,) int32
        Blob of each segment, numbered in raster order of the blobs' first segments.
    n : int
        Number of blobs.
    """
    n_seg = len(y)
    if n_seg == 0:
        return np.zeros(0, dtype=np.int32), 0
    from .kernels import scan as compiled_scan  # imports numba

    if compiled_scan.AVAILABLE:
        return compiled_scan.label_runs(y, x1, x2)
    top, left = int(y.min()), int(x1.min())
    rows, cols = int(y.max()) - top + 1, int(x2.max()) - left + 1
    if rows * cols <= _SMALL_AREA:  # a small area: label its pixels with OpenCV
        mask = np.zeros((rows, cols), dtype=np.uint8)
        seg, xs = segment_pixels(x1 - left, x2 - left)
        mask[y[seg] - top, xs] = 1
        n, pixel_labels = cv2.connectedComponents(mask, connectivity=8)
        labels = pixel_labels[y - top, x1 - left] - 1
        # renumbered in raster order of each blob's first segment
        first = np.unique(labels, return_index=True)[1]
        new = np.empty(n - 1, dtype=np.int32)
        new[np.argsort(first, kind="stable")] = np.arange(n - 1, dtype=np.int32)
        return new[labels], int(n) - 1
    stride = np.int64(width) + 3
    yk = y.astype(np.int64) * stride
    key1 = yk + x1  # both keys increase monotonically in raster order
    key2 = yk + x2
    # for each segment, the range of segments on the next line that overlap it
    lo = np.searchsorted(key2, yk + stride + x1 - 1, side="left")
    hi = np.searchsorted(key1, yk + stride + x2 + 1, side="right")
    counts = np.maximum(hi - lo, 0)
    total = int(counts.sum())
    if total == 0:
        return np.arange(n_seg, dtype=np.int32), n_seg
    src = np.repeat(np.arange(n_seg), counts)
    offsets = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    dst = np.repeat(lo, counts) + offsets
    graph = coo_matrix((np.ones(total, dtype=np.int8), (src, dst)), shape=(n_seg, n_seg))
    n, labels = connected_components(graph, directed=False)
    # connected_components numbers components by their lowest node: raster order already
    return labels.astype(np.int32), int(n)


def find_segments(image: np.ndarray, threshold: float) -> Segments:
    """Compare each row with ``threshold`` and return its segments grouped into blobs.

    Parameters
    ----------
    image : (H, W) ndarray
        Grey image (raw counts).
    threshold : float
        Comparator level in raw counts: a pixel is above threshold when ``value > threshold``.

    Returns
    -------
    Segments
    """
    if image.ndim != 2:
        raise ImageError(f"expected a (H, W) image; got shape {image.shape}")
    y, x1, x2 = segments_from_mask(image > threshold)
    labels, n = label_segments(y, x1, x2, image.shape[1])
    return Segments(y, x2, (x2 - x1 + 1).astype(np.int32), labels, n, image.shape)


def dilate_segments(
    y: np.ndarray, x1: np.ndarray, x2: np.ndarray, shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grow segments by one pixel in all 8 directions (a 3 × 3 dilation), clipped to the image.

    Returns the union as raster-ordered, non-overlapping ``(y, x1, x2)``.
    """
    h, w = shape
    if len(y) == 0:
        return y, x1, x2
    yy = np.concatenate([y - 1, y, y + 1])
    a = np.tile(np.maximum(x1 - 1, 0), 3)
    b = np.tile(np.minimum(x2 + 1, w - 1), 3)
    ok = (yy >= 0) & (yy < h)
    return _union_intervals(yy[ok], a[ok], b[ok], w)


def _union_intervals(y, a, b, width):
    stride = np.int64(width) + 3
    order = np.lexsort((a, y))
    y, a, b = y[order], a[order], b[order]
    ka = y.astype(np.int64) * stride + a
    kb = y.astype(np.int64) * stride + b
    # running maximum of interval ends: a new run starts when an interval begins after it
    run_end = np.maximum.accumulate(kb)
    new = np.ones(len(y), dtype=bool)
    new[1:] = ka[1:] > run_end[:-1] + 1
    starts = np.flatnonzero(new)
    ends = np.append(starts[1:], len(y)) - 1
    return (
        y[starts].astype(np.int32),
        a[starts].astype(np.int32),
        (run_end[ends] - y[starts].astype(np.int64) * stride).astype(np.int32),
    )


def segment_pixels(x1: np.ndarray, x2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Expand segments into their pixels.

    Returns
    -------
    seg : (P,) int64
        Index of the segment of each pixel.
    x : (P,) int64
        Column of each pixel (rows are ``y[seg]``).
    """
    lengths = (x2 - x1 + 1).astype(np.int64)
    seg = np.repeat(np.arange(len(x1)), lengths)
    first = np.cumsum(lengths) - lengths
    x = np.arange(int(lengths.sum()), dtype=np.int64) - np.repeat(first, lengths) + x1[seg]
    return seg, x


def merge_segments(parts: list[Segments], shape: tuple[int, int]) -> tuple[Segments, list]:
    """One :class:`Segments` of several parts holding disjoint blobs (image coordinates).

    Blobs are renumbered in raster order of their first segments, as :func:`find_segments`
    numbers them.

    Returns
    -------
    Segments
    labels : list of (n_blobs of the part,) int64
        The new number of each part's blobs.
    """
    from .kernels import scan  # imports numba

    offsets = [0]
    for p in parts:
        offsets.append(offsets[-1] + int(p.n_blobs))
    n = offsets[-1]
    if len(parts) == 1:  # (a few microseconds a call count on a small frame)
        y, x2, dx, blob = parts[0].y, parts[0].x2, parts[0].dx, parts[0].blob
    else:
        y = np.concatenate([p.y for p in parts])
        x2 = np.concatenate([p.x2 for p in parts])
        dx = np.concatenate([p.dx for p in parts])
        blob = np.concatenate([p.blob + o for p, o in zip(parts, offsets[:-1], strict=True)])

    if scan.AVAILABLE:  # the runs lie in the image: their key y W + x1 orders them
        out = np.empty_like(y), np.empty_like(x2), np.empty_like(dx), np.empty(len(y), np.int32)
        new = np.empty(n, np.int64)
        scan.raster_merge(y, x2, dx, blob, int(shape[1]), *out, new)
        merged = Segments(*out, n, tuple(shape))
        return merged, [new[a:b] for a, b in zip(offsets[:-1], offsets[1:], strict=True)]
    order = np.lexsort((x2 - dx, y))
    y, x2, dx, blob = y[order], x2[order], dx[order], blob[order]
    first = np.unique(blob, return_index=True)[1]  # each blob's first segment
    new = np.empty(n, dtype=np.int64)
    new[np.argsort(first, kind="stable")] = np.arange(n)
    merged = Segments(y, x2, dx, new[blob].astype(np.int32), n, tuple(shape))
    return merged, [new[a:b] for a, b in zip(offsets[:-1], offsets[1:], strict=True)]
