"""Isolated blobs cut out of an image as one stack of equal windows, and the window arrays'
masks, background and plateau (the one-pass path of :func:`core.detect.blobs.extract_blobs`).

A :class:`WindowStack` is built by :func:`cut_windows` from the squares around the
components' boxes; :class:`BlobWindows` is the form the grey estimators read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .segments import Segments
from .selection import BlobPixels

__all__ = ["MARGIN", "BlobWindows", "WindowStack", "above_level", "cut_windows", "mask_boxes",
           "several_blobs", "window_index"]

#: Empty rows and columns after each window (see :class:`BlobWindows`).
MARGIN = 2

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


class WindowStack:
    """Isolated components cut out of the image as one ``(K, S + M, S + M)`` stack.

    Window ``k`` (blob ``k``: windows are in blob order) is ``[k, :S, :S]``, an ``S × S``
    square of image pixels that holds the blob's whole 3 × 3 neighbourhood and no other
    pixel above the selection level (checked by labelling, or ensured by zeroing the cells
    outside the component's grown box); the ``M`` (:data:`MARGIN`) separator rows
    ``[k, S:]`` and columns ``[:, S:]`` are zero. So on the flat stack a cell's
    row neighbours up to ``± M`` and its column neighbours up to ``± M (S + M)`` never
    belong to another window, and the stack reshaped to ``(K (S + M), S + M)`` is an image
    in which windows never touch. ``corner`` is each window's first cell ``(x, y)`` in the
    image (:meth:`image_index` gives a cell's flat image index). The masks, background and
    plateau are computed on first use.
    """

    def __init__(self, values, corner, comp, edge, width, threshold, level, mode, background,
                 boxes=None, areas=None):
        self.values, self.corner, self.comp = values, corner, comp
        self.edge = edge  # (K,) the component's box reaches the image edge
        self.width, self.threshold, self.level, self.mode = width, threshold, level, mode
        self.given_background = background
        self.box = np.arange(len(values))  # the box (of those cut) of each window
        self._cache = {}
        if boxes is not None:  # the comparator boxes, where the caller knows them
            boxes = np.array(boxes, dtype=np.int64)
            boxes.flags.writeable = False
            self._cache["boxes"] = boxes
        if areas is not None:  # and their pixel counts
            areas = np.array(areas, dtype=np.int64)
            areas.flags.writeable = False
            self._cache["areas"] = areas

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
        return self._get("low", lambda: above_level(self.values, self.level))

    def _statistics(self) -> None:
        """Dilation, ring background and plateau in one compiled pass, where numba is."""
        from .kernels import (
            windows as compiled,  # imports numba: only once grey values are asked for
        )

        if compiled.AVAILABLE and "dilated" not in self._cache:
            dilated, background, plateau = compiled.window_statistics(
                self.values, self.low, self.level, inner=self.values.shape[1] - MARGIN)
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
        return self.corner

    def take(self, keep: np.ndarray) -> WindowStack:
        """The windows ``keep`` (indices, increasing), caches included."""
        out = WindowStack(self.values[keep], self.corner[keep], self.comp[keep], self.edge[keep],
                     self.width, self.threshold, self.level, self.mode,
                     self.given_background)
        out._cache = {k: v[keep] for k, v in self._cache.items()}
        out.box = self.box[keep]
        return out

    def windows(self) -> BlobWindows:
        return BlobWindows(np.arange(len(self)), self.values, self.selected, self.low,
                           self.comp, self.origin, self.background, self.plateau)

    def areas(self) -> np.ndarray:
        """``(K,)`` int64 comparator pixels of each window: the scan's, where it gave them;
        else counted (numpy casts the whole stack to sum it, 8 bytes a cell)."""
        return self._get("areas", lambda: self.comp.reshape(len(self), -1).view(
            np.uint8).sum(axis=1, dtype=np.int64))

    def boxes(self) -> np.ndarray:
        """``(K, 4)`` int64 image box ``[x_min, y_min, x_max, y_max]`` (inclusive) of each
        window's comparator pixels, read-only (computed on first use and kept: the
        processor and the estimators ask for them)."""
        def make():
            out = mask_boxes(self.comp, self.corner)
            out.flags.writeable = False
            return out
        return self._get("boxes", make)

    def touches_border(self, shape) -> np.ndarray:
        h, w = shape
        out = np.zeros(len(self), dtype=bool)
        near = np.flatnonzero(self.edge)  # only components at the edge can reach it
        if len(near):
            k, cell = np.nonzero(self.comp[near].reshape(len(near), -1))
            y, x = np.divmod(self.image_index(near[k] * self.values[0].size + cell), w)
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
        first = self.image_index(starts)
        order = np.argsort(first, kind="stable")  # raster order over all windows
        y, x1 = np.divmod(first[order], self.width)
        length = length[order]
        blob = starts[order] // self.values[0].size
        return Segments(y.astype(np.int32), (x1 + length - 1).astype(np.int32),
                        length.astype(np.int32), blob.astype(np.int32), len(self),
                        tuple(shape))

    def image_index(self, cells) -> np.ndarray:
        """The flat image index ``y W + x`` (int64) of the stack's flat cells ``cells``
        (inside the windows' squares), from their windows' corners: no index of every
        cell is made."""
        side = self.values.shape[1]
        window, cell = np.divmod(cells, side * side)
        row, col = np.divmod(cell, side)
        return (self.corner[window, 1].astype(np.int64) + row) * self.width + (
            self.corner[window, 0] + col)

    def pixels(self) -> BlobPixels:
        n = len(self)
        flat = np.flatnonzero(self.selected)
        value = self.values.ravel()[flat].astype(np.float64)
        low = self.low.ravel()[flat]
        x = self.image_index(flat)  # the image index; x in place below
        blob = np.floor_divide(flat, self.values[0].size, out=flat)
        y = x // self.width
        x -= y * self.width
        return BlobPixels(
            y, x, value, blob,
            np.searchsorted(blob, np.arange(n + 1)),
            low, self.background, self.plateau,
            np.zeros(n, dtype=bool), self.mode, self.level,
        )

    def pixel_fields(self) -> _PixelFields:
        """The fields of :meth:`pixels`, each made when it is read and not kept: for
        :func:`core.detect.selection.merge_pixels`, which reads each once, so that the
        stack's flat pixels are never all held beside the merged ones."""
        return _PixelFields(self)

    def bytes_per_frame(self, *, grey: bool, value_bytes: int) -> int:
        mask = self.selected if grey else self.comp
        total = 6 * len(self._runs(mask)[0])
        return total + (value_bytes * int(np.count_nonzero(mask)) if grey else 0)


class _PixelFields:
    """:meth:`WindowStack.pixels`' fields, each computed anew when read (the positions of
    the selected cells are kept: 8 bytes a pixel)."""

    def __init__(self, stack: WindowStack):
        self._stack = stack
        self._flat = np.flatnonzero(stack.selected)
        self.background, self.plateau = stack.background, stack.plateau
        self.shared = np.zeros(len(stack), dtype=bool)
        self.mode, self.level = stack.mode, stack.level

    @property
    def value(self) -> np.ndarray:
        return self._stack.values.ravel()[self._flat].astype(np.float64)

    @property
    def above(self) -> np.ndarray:
        return self._stack.low.ravel()[self._flat]

    @property
    def blob(self) -> np.ndarray:
        return self._flat // self._stack.values[0].size

    def _index(self) -> np.ndarray:
        return self._stack.image_index(self._flat)

    @property
    def y(self) -> np.ndarray:
        return self._index() // self._stack.width

    @property
    def x(self) -> np.ndarray:
        return self._index() % self._stack.width


def mask_boxes(mask: np.ndarray, corner: np.ndarray) -> np.ndarray:
    """``(K, 4)`` int64 image box ``[x_min, y_min, x_max, y_max]`` (inclusive) of the cells
    of each window of a ``(K, S, S)`` mask (each with some cell set), the windows' first
    cells at ``corner`` ``(K, 2)`` (x, y)."""
    n = mask.shape[1]
    cols, rows = mask.any(axis=1), mask.any(axis=2)
    x0, y0 = cols.argmax(axis=1), rows.argmax(axis=1)
    x1 = n - 1 - cols[:, ::-1].argmax(axis=1)
    y1 = n - 1 - rows[:, ::-1].argmax(axis=1)
    return np.column_stack([x0, y0, x1, y1]).astype(np.int64) + np.tile(corner, 2)


def above_level(values: np.ndarray, level: float) -> np.ndarray:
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
    """3 × 3 dilation of each window of a :class:`WindowStack` mask, separators left False.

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
    """Per-window background from the ring pixels (see :func:`core.detect.selection.ring_background`).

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


def window_index(corner, size, width) -> np.ndarray:
    """``(K, S + M, S + M)`` flat image indices ``y W + x`` of the cells of the ``S × S``
    windows at ``corner`` (``(K, 2)`` x, y) of an image ``width`` wide; the separator rows
    and columns repeat the last row's and column's indices. int32 (half the memory of the
    window stack's largest array) where every index fits, else int64."""
    at = np.minimum(np.arange(size + MARGIN), size - 1)
    top = (int(corner[:, 1].max()) + size) * width if len(corner) else 0
    dtype = np.int32 if top < 1 << 31 else np.int64
    start = (corner[:, 1].astype(dtype) * dtype(width) + corner[:, 0].astype(dtype))
    index = start[:, None] + ((at * width)[:, None] + at).ravel().astype(dtype)
    return index.reshape(len(corner), size + MARGIN, size + MARGIN)


def cut_windows(image, corner, size, edge, threshold, level, mode, background, joined, grown):
    """The :class:`WindowStack` of the squares at ``corner`` (``(K, 2)`` x, y), with the cells
    outside ``grown`` zeroed unless it is None (None if no square holds a comparator
    pixel), and ``(n,)`` bool: the window holds several components or several blobs
    (whole squares may reach beyond the grown boxes, ``joined`` boxes may hold several
    components, and touching markers are one component). ``stack.box`` is the square of
    each window."""
    h, w = image.shape
    k = len(corner)
    index = window_index(corner, size, w)
    values = image.ravel().take(index)  # the separators re-read the last row and column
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
    comp = above_level(values, threshold)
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
        values, comp, edge = values[order], comp[order], edge[order]
        corner = corner[order]
    stack = WindowStack(values, corner, comp, edge, w, threshold, level, mode, background)
    stack.box = order
    # one component above the selection level per window (unless the boxes guarantee
    # it), and one comparator blob in it (unless the two are the same)
    masks = [stack.low] if grown is None or joined else []
    if level < threshold:
        masks.append(comp)
    return stack, several_blobs(masks, n_lit)


def several_blobs(masks, n) -> np.ndarray:
    """``(n,)`` bool: some :class:`WindowStack` mask in ``masks`` (each with some pixels in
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
