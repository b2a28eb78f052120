"""Compiled video-digital coordinate conversion (numba): the image's rows compared with the
selection level and the comparator threshold into run-length segments, grouped into
8-connected components, as the camera hardware of paper section 2.1 does at pixel rate.

:func:`find_components` reads every pixel once, in blocks of a row whose maximum is taken
with SIMD instructions: a block at or below the level (nearly all of a marker image) is
skipped whole, and only the sub-blocks that hold marker pixels are scanned pixel by pixel
for their runs. The runs of adjacent rows are joined by union-find (8-connected), so the
components come out exact, with their bounding boxes, the number of comparator blobs
inside each (more than one: touching markers, which need the general path) and the image
position of each one's first comparator pixel (blobs are numbered in that raster order).
On the 1280 × 1024 bench frame this takes about 0.1 ms, most of it reading the frame from
memory. :func:`core.detect.kernels.plan.plan_cut` lays out the windows of a
:class:`core.detect.windows.WindowStack` and :func:`cut_grown` cuts them.

numba compiles the kernels on first use and caches them on disk (:mod:`core.jit`); without
numba :data:`AVAILABLE` is False and :func:`core.detect.blobs.extract_blobs` traces contours with
OpenCV instead (same blobs, the tests compare the two).
"""

from __future__ import annotations

import math

import numpy as np

from ... import jit

__all__ = ["AVAILABLE", "MAX_RUNS", "Components", "cut_grown", "find_components", "label_runs",
           "integer_bound", "raster_merge"]

#: True when the kernels can be compiled (numba is installed).
AVAILABLE = jit.AVAILABLE

#: Fewest runs the compiled scan makes room for; a frame gets one run for every
#: :data:`PIXELS_PER_RUN` pixels if that is more (more runs: a frame of noise or glare,
#: which the caller hands to the general path), and never more than its rows can hold. The
#: room (7 int32 a run) stays below two bytes a pixel on any frame of 64 000 pixels or
#: more (it was 65 536 runs at least, 1.8 MB: six times a VGA frame).
MAX_RUNS = 1 << 12
PIXELS_PER_RUN = 16

#: Pixels per block whose maximum decides whether the block is looked into, and per
#: sub-block of such a block whose maximum decides whether it is scanned pixel by pixel.
_BLOCK = 256
_SUB_BLOCK = 32


def _block_max(row, start, stop):
    """Maximum of ``row[start:stop]`` (a loop over a slice, which LLVM turns into SIMD)."""
    block = row[start:stop]
    top = block[0]
    for i in range(stop - start):
        v = block[i]
        top = v if v > top else top
    return top


def _next_run(row, start, stop, limit, bound):
    """The first run of ``row > bound`` that starts in ``[start, stop)`` and may extend to
    ``limit``: ``(first, end)``, ``end`` exclusive; ``first == stop`` where there is none."""
    i = start
    while i < stop and row[i] <= bound:
        i += 1
    first = i
    if i < stop:
        while i < limit and row[i] > bound:
            i += 1
    return first, i


def _scan_rows(flat, h, w, low, high, ry, rx0, rx1, cy, cx0, cx1, cowner):
    """Runs of ``flat > low`` of each row, and within them the runs of ``flat > high``
    (the comparator's; the same runs where ``high == low``). Returns their counts, or -1 where
    a buffer is full. Blocks of :data:`_BLOCK` pixels, then sub-blocks of
    :data:`_SUB_BLOCK`, are skipped where their maximum is at or below ``low``."""
    cap = len(ry)
    n = 0
    m = 0
    for y in range(h):
        row = flat[y * w:(y + 1) * w]
        x = 0  # the first pixel of the row not yet scanned
        for b in range(0, w, _BLOCK):
            stop = min(b + _BLOCK, w)
            if stop <= x or _block_max(row, b, stop) <= low:
                continue
            for s in range(b, stop, _SUB_BLOCK):
                e = min(s + _SUB_BLOCK, stop)
                if e <= x or _block_max(row, s, e) <= low:
                    continue
                j = max(s, x)
                while j < e:
                    start, j = _next_run(row, j, e, w, low)
                    if start == e:
                        break
                    if n == cap:
                        return -1, -1
                    ry[n] = y
                    rx0[n] = start
                    rx1[n] = j - 1
                    i = start  # the comparator runs inside (the same where high == low)
                    while i < j:
                        first, i = _next_run(row, i, j, j, high)
                        if first == j:
                            break
                        if m == cap:
                            return -1, -1
                        cy[m] = y
                        cx0[m] = first
                        cx1[m] = i - 1
                        cowner[m] = n
                        m += 1
                    n += 1
                x = j
    return n, m


def _root(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


def _join_rows(ry, rx0, rx1, n, parent):
    """Union-find of runs in raster order: runs of adjacent rows that overlap or touch
    diagonally (8-connected) join; every set's root is its first run."""
    for i in range(n):
        parent[i] = i
    prev_start = 0
    prev_end = 0
    i = 0
    while i < n:
        y = ry[i]
        j = i
        while j < n and ry[j] == y:
            j += 1
        if prev_end > prev_start and ry[prev_start] == y - 1:
            p = prev_start
            for r in range(i, j):
                while p < prev_end and rx1[p] < rx0[r] - 1:
                    p += 1
                q = p
                while q < prev_end and rx0[q] <= rx1[r] + 1:
                    a = _root(parent, r)
                    b = _root(parent, q)
                    if a < b:
                        parent[b] = a
                    elif b < a:
                        parent[a] = b
                    q += 1
        prev_start = i
        prev_end = j
        i = j


def _label_sets(parent, n, out):
    """Label each of ``n`` union-find entries by its set, the sets numbered in the order
    of their first entries (roots come first in their sets: raster order for runs);
    returns the number of sets."""
    k = 0
    for i in range(n):
        r = _root(parent, i)
        if r == i:
            out[i] = k
            k += 1
        else:
            out[i] = out[r]
    return k


def _scan(flat, h, w, low, high, cap):
    """:func:`_scan_rows` into buffers of ``cap`` runs: ``(n, m, runs)``, ``runs`` the
    ``(7, cap)`` int32 rows ``y, x0, x1`` of the low runs and ``y, x0, x1, owner`` of the
    comparator runs."""
    runs = np.empty((7, cap), np.int32)
    n, m = _scan_rows(flat, h, w, low, high, runs[0], runs[1], runs[2], runs[3], runs[4],
                      runs[5], runs[6])
    return n, m, runs


def _run_boxes(label, y, x0, x1, n, k, w, h):
    """``(k, 4)`` box ``[x_min, y_min, x_max, y_max]`` of each of ``k`` sets of the runs
    ``y, x0, x1`` (the first ``n``), run ``i`` in set ``label[i]`` (compiled)."""
    boxes = np.empty((k, 4), np.int64)
    boxes[:, 0] = w
    boxes[:, 1] = h
    boxes[:, 2] = -1
    boxes[:, 3] = -1
    for i in range(n):
        c = label[i]
        boxes[c, 0] = min(boxes[c, 0], x0[i])
        boxes[c, 1] = min(boxes[c, 1], y[i])
        boxes[c, 2] = max(boxes[c, 2], x1[i])
        boxes[c, 3] = max(boxes[c, 3], y[i])
    return boxes


def _components(flat, h, w, low, high, binary, cap):
    n, m, runs = _scan(flat, h, w, low, high, cap)
    if n < 0:
        empty = np.zeros(0, np.int64)
        return (np.zeros((0, 4), np.int64), empty, empty, np.zeros((0, 4), np.int64), empty,
                empty, empty, False)
    ry, rx0, rx1, cy, cx0, cx1, cowner = (runs[0], runs[1], runs[2], runs[3], runs[4], runs[5],
                                          runs[6])
    parent = np.empty(max(n, m), np.int32)
    _join_rows(ry, rx0, rx1, n, parent)
    label = np.empty(n, np.int32)
    k = _label_sets(parent, n, label)
    boxes = _run_boxes(label, ry, rx0, rx1, n, k, w, h)
    blobs = np.zeros(k, np.int64)
    first = np.full(k, -1, np.int64)
    blob_of = np.empty(m, np.int32)  # the comparator blob of each comparator run
    if binary:  # the comparator runs are the runs, their blobs the components
        for i in range(m):
            blob_of[i] = label[cowner[i]]
        n_blobs = k
    else:
        _join_rows(cy, cx0, cx1, m, parent)
        n_blobs = _label_sets(parent, m, blob_of)
    blob_box = _run_boxes(blob_of, cy, cx0, cx1, m, n_blobs, w, h)
    blob_area = np.zeros(n_blobs, np.int64)
    blob_first = np.full(n_blobs, -1, np.int64)
    blob_component = np.empty(n_blobs, np.int64)
    for i in range(m):  # in raster order: a blob's first run holds its first pixel
        c = label[cowner[i]]
        b = blob_of[i]
        if first[c] < 0:
            first[c] = np.int64(cy[i]) * w + cx0[i]
        if blob_first[b] < 0:
            blob_first[b] = np.int64(cy[i]) * w + cx0[i]
            blob_component[b] = c
            blobs[c] += 1
        blob_area[b] += cx1[i] - cx0[i] + 1
    return boxes, blobs, first, blob_box, blob_area, blob_first, blob_component, True


def _label_runs(y, x1, x2, labels):
    n = len(y)
    parent = np.empty(n, np.int32)
    _join_rows(y, x1, x2, n, parent)
    return _label_sets(parent, n, labels)


def _cut_grown(flat, w, corner, grown, size, margin, out):
    for k in range(len(corner)):
        x0 = corner[k, 0]
        y0 = corner[k, 1]
        for r in range(size + margin):
            y = y0 + r
            inside_row = r < size and grown[k, 1] <= y <= grown[k, 3]
            for c in range(size + margin):
                x = x0 + c
                if inside_row and c < size and grown[k, 0] <= x <= grown[k, 2]:
                    out[k, r, c] = flat[y * w + x]
                else:
                    out[k, r, c] = 0


def raster_merge(y, x2, dx, blob, width, out_y, out_x2, out_dx, out_blob, new):
    """The runs ``y, x2, dx`` (L,) of disjoint blobs ``blob`` (L,), numbered anyhow, in
    raster order (written to ``out_*``) and their blobs renumbered in raster order of their
    first runs (``new``: each old number's new one), as
    :func:`core.detect.segments.merge_segments` does with arrays. The order of the runs is
    that of the key ``y W + x1`` (a stable sort: lexicographic in row and first column)."""
    n_runs = y.shape[0]
    key = np.empty(n_runs, np.int64)
    for i in range(n_runs):
        key[i] = np.int64(y[i]) * width + x2[i] - dx[i] + 1
    order = np.argsort(key, kind="mergesort")
    new[:] = -1
    count = 0
    for j in range(n_runs):
        i = order[j]
        out_y[j], out_x2[j], out_dx[j] = y[i], x2[i], dx[i]
        b = blob[i]
        if new[b] < 0:
            new[b] = count
            count += 1
        out_blob[j] = new[b]


jit.compile_kernels(globals(), ["_block_max", "_next_run", "_scan_rows", "_root", "_join_rows",
                                 "_label_sets", "_scan", "_run_boxes", "_components",
                                 "_cut_grown", "_label_runs", "raster_merge"])


class Components:
    """The 8-connected components of ``image > level`` and the comparator blobs in them (see
    :func:`find_components`).

    Attributes
    ----------
    boxes : (K, 4) int64
        ``[x_min, y_min, x_max, y_max]`` (inclusive), in raster order of the components'
        first pixels.
    blobs : (K,) int64
        Comparator blobs (8-connected sets of pixels above the threshold) in each.
    first : (K,) int64
        Flat image index ``y W + x`` of each one's first comparator pixel in raster order
        (-1 where it has none).
    blob_boxes : (B, 4) int64
        Every comparator blob's box ``[x_min, y_min, x_max, y_max]`` (inclusive), the blobs
        in raster order of their first pixels.
    blob_areas : (B,) int64
        Pixels of each comparator blob.
    blob_first : (B,) int64
        Flat image index of each comparator blob's first pixel.
    blob_component : (B,) int64
        The component that holds each comparator blob.
    """

    __slots__ = ("boxes", "blobs", "first", "blob_boxes", "blob_areas", "blob_first",
                 "blob_component")

    def __init__(self, boxes, blobs, first, blob_boxes=None, blob_areas=None, blob_first=None,
                 blob_component=None):
        self.boxes, self.blobs, self.first = boxes, blobs, first
        empty = np.zeros(0, np.int64)
        self.blob_boxes = np.zeros((0, 4), np.int64) if blob_boxes is None else blob_boxes
        self.blob_areas = empty if blob_areas is None else blob_areas
        self.blob_first = empty if blob_first is None else blob_first
        self.blob_component = empty if blob_component is None else blob_component


def integer_bound(level: float, dtype) -> int:
    """``v > level`` is ``v > floor(level)`` for integers ``v`` (``level >= 0``)."""
    return min(math.floor(level), np.iinfo(dtype).max)


def find_components(image: np.ndarray, threshold: float, level: float) -> Components | None:
    """The components of ``image > level`` and the comparator blobs of ``image > threshold``
    inside them (compiled, one read of the image).

    Parameters
    ----------
    image : (H, W) uint8 or uint16 ndarray, C-contiguous
        Raw counts.
    threshold : float
        Comparator level (``value > threshold``), ``>= level``.
    level : float
        Selection level, ``>= 0``; components are 8-connected sets of pixels above it.

    Returns
    -------
    Components or None
        None where the kernels cannot run (no numba, another dtype, a view that is not
        C-contiguous) or the frame holds more than :data:`MAX_RUNS` runs and more than one
        per :data:`PIXELS_PER_RUN` pixels (so the cost and the memory stay linear in the
        pixels).
    """
    if not AVAILABLE or image.dtype not in (np.uint8, np.uint16) or image.ndim != 2 or (
            not image.flags.c_contiguous) or image.size == 0:
        return None
    h, w = image.shape
    low = integer_bound(level, image.dtype)
    high = integer_bound(threshold, image.dtype)
    *found, complete = _components(
        image.ravel(), h, w, image.dtype.type(low), image.dtype.type(high), low == high,
        min(max(MAX_RUNS, h * w // PIXELS_PER_RUN), h * ((w + 1) // 2) + 1))
    return Components(*found) if complete else None


def cut_grown(image, corner, grown, size, margin):
    """``(K, S + M, S + M)`` windows of ``image``: the ``S × S`` squares at ``corner``
    (``(K, 2)`` x, y, inside the image) holding the pixels of each ``grown`` box
    (``(K, 4)`` inclusive), every other cell 0 (the ``M`` separator rows and columns
    included)."""
    out = np.empty((len(corner), size + margin, size + margin), image.dtype)
    _cut_grown(image.ravel(), image.shape[1], np.ascontiguousarray(corner, np.int64),
               np.ascontiguousarray(grown, np.int64), int(size), int(margin), out)
    return out


def label_runs(y, x1, x2) -> tuple[np.ndarray, int]:
    """8-connected blobs of raster-ordered runs (compiled
    :func:`core.detect.segments.label_segments`).

    Parameters
    ----------
    y, x1, x2 : (L,) int ndarray
        Row and first and last column of each run, in raster order.

    Returns
    -------
    labels : (L,) int32
        Blob of each run, numbered in raster order of the blobs' first runs.
    n : int
        Number of blobs.
    """
    labels = np.empty(len(y), np.int32)
    n = _label_runs(np.ascontiguousarray(y, np.int32), np.ascontiguousarray(x1, np.int32),
                    np.ascontiguousarray(x2, np.int32), labels)
    return labels, int(n)
