"""The blobs of one image in three equivalent forms, built in one pass where possible.

:func:`extract_blobs` returns a :class:`Blobs` holding, for the same blobs,

- the comparator's run-length :class:`~core.segments.Segments` (what binary estimators use),
- the data selector's grey pixels as flat :class:`~core.selection.BlobPixels`, and
- :class:`BlobWindows`: each blob's surroundings cut out as one window of a dense
  ``(K, S, S)`` stack, on which grey estimators run with a handful of array operations.

Each form is built on first use from whichever exists. The fast path reads the image only
in OpenCV (threshold and contour tracing, the pixel-rate stages the camera hardware does
at video rate) and then cuts one window per component; components whose windows would
overlap another component, or that hold several comparator blobs (touching markers), are
rare and take the general path of :mod:`core.segments` and :mod:`core.selection`, which
gives the same result.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .segments import Segments, find_segments, segment_pixels
from .selection import BlobPixels, bytes_per_frame, select_pixels

__all__ = ["Blobs", "BlobWindows", "extract_blobs", "component_boxes"]

#: Largest window side (pixels) the one-pass path cuts; larger blobs take the general path.
MAX_WINDOW = 40


@dataclass(frozen=True, eq=False)
class BlobWindows:
    """Blobs cut out as windows of one dense stack (all windows the same size).

    Window ``i`` holds blob ``blob[i]``; its pixel ``[r, c]`` is the image pixel
    ``(x, y) = origin[i] + (c, r)``. Pixels of a window that do not belong to its blob are
    False in every mask (their values are meaningless).

    Attributes
    ----------
    blob : (K,) int64
        Blob index of each window.
    values : (K, S, S) ndarray
        Raw grey values.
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


class Blobs:
    """The blobs of one image (see the module docstring); forms are built lazily."""

    def __init__(self, shape, threshold, level, mode, background, image,
                 segments=None, pixels=None, windows=None):
        self.shape = tuple(shape)
        self.threshold = float(threshold)
        self.level = float(level)
        self.mode = mode
        self._background = background
        self._image = image
        self._segments = segments
        self._pixels = pixels
        self._windows = windows

    @property
    def n_blobs(self) -> int:
        if self._windows is not None and self._segments is None:
            return int(sum(len(w.blob) for w in self._windows))
        return self.segments.n_blobs

    @property
    def segments(self) -> Segments:
        if self._segments is None:
            if self._windows is not None:
                self._segments = _segments_from_windows(self._windows, self.shape)
            else:
                self._segments = find_segments(self._image, self.threshold)
        return self._segments

    @property
    def pixels(self) -> BlobPixels:
        if self._pixels is None:
            if self._windows is not None:
                self._pixels = _pixels_from_windows(self._windows, self.n_blobs, self.mode,
                                                    self.level)
            else:
                self._pixels = select_pixels(self._image, self.segments, level=self.level,
                                             mode=self.mode, background=self._background)
        return self._pixels

    @property
    def windows(self) -> list[BlobWindows]:
        if self._windows is None:
            self._windows = _windows_from_pixels(self.pixels, self.segments)
        return self._windows

    def areas(self) -> np.ndarray:
        """Pixels above threshold ``(n_blobs,)`` of each blob."""
        if self._segments is not None or self._windows is None:
            return self.segments.blob_areas()
        out = np.zeros(self.n_blobs, dtype=np.int64)
        for win in self._windows:
            flat = win.comparator.reshape(len(win.blob), -1).view(np.uint8)
            out[win.blob] = flat.astype(np.float32) @ np.ones(flat.shape[1], np.float32)
        return out

    def touches_border(self) -> np.ndarray:
        """Boolean ``(n_blobs,)``: the blob's comparator pixels reach the image edge."""
        if self._segments is not None or self._windows is None:
            return self.segments.touches_border()
        h, w = self.shape
        out = np.zeros(self.n_blobs, dtype=bool)
        for win in self._windows:
            s = win.size
            # only windows at the image edge can hold blobs that reach it
            near = np.flatnonzero(
                (win.origin[:, 0] == 0) | (win.origin[:, 1] == 0)
                | (win.origin[:, 0] + s >= w) | (win.origin[:, 1] + s >= h)
            )
            if len(near) == 0:
                continue
            comp = win.comparator[near]
            rows = comp.any(axis=2)
            cols = comp.any(axis=1)
            org = win.origin[near]
            top = org[:, 1] + rows.argmax(axis=1)
            bottom = org[:, 1] + s - 1 - rows[:, ::-1].argmax(axis=1)
            left = org[:, 0] + cols.argmax(axis=1)
            right = org[:, 0] + s - 1 - cols[:, ::-1].argmax(axis=1)
            out[win.blob[near]] = (top == 0) | (left == 0) | (bottom == h - 1) | (right == w - 1)
        return out

    def bytes_per_frame(self, *, grey: bool, value_bytes: int = 1) -> int:
        """Data volume the camera sends for this frame (see :func:`core.selection.bytes_per_frame`):
        6 bytes per comparator run for binary estimators; 6 per run of stored pixels plus
        ``value_bytes`` per stored grey value for grey ones."""
        if self._windows is None or self._pixels is not None:
            return bytes_per_frame(self.segments, self.pixels if grey else None,
                                   value_bytes=value_bytes)
        total = 0
        for win in self._windows:
            mask = win.selected if grey else win.comparator
            starts = mask.copy()
            starts[:, :, 1:] &= ~mask[:, :, :-1]
            total += 6 * int(np.count_nonzero(starts))
            if grey:
                total += value_bytes * int(np.count_nonzero(mask))
        return total

    def select(self, keep_blobs) -> Blobs:
        """The blobs where ``keep_blobs`` (``(n_blobs,)`` bool) is true, renumbered."""
        keep_blobs = np.asarray(keep_blobs, dtype=bool)
        new = np.cumsum(keep_blobs) - 1
        windows = None
        if self._windows is not None:
            windows = []
            for w in self._windows:
                m = keep_blobs[w.blob]
                windows.append(BlobWindows(
                    new[w.blob[m]], w.values[m], w.selected[m], w.above[m], w.comparator[m],
                    w.origin[m], w.background[m], w.plateau[m]))
        return Blobs(
            self.shape, self.threshold, self.level, self.mode, self._background, self._image,
            self.segments.select(keep_blobs),
            None if self._pixels is None else self._pixels.select(keep_blobs),
            windows,
        )


def component_boxes(mask: np.ndarray) -> np.ndarray:
    """Bounding boxes ``(K, 4)`` int64 ``[x_min, y_min, x_max, y_max]`` (inclusive) of the
    8-connected components of a uint8 binary image (including components nested in
    another's hole)."""
    contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return np.zeros((0, 4), dtype=np.int64)
    top = (hierarchy[0][:, 3] < 0).tolist()
    rects = np.array(
        [cv2.boundingRect(c) for c, t in zip(contours, top, strict=True) if t], dtype=np.int64
    )
    rects[:, 2:] += rects[:, :2] - 1  # (x, y, w, h) -> inclusive corners
    return rects


def _isolated(boxes: np.ndarray, grown: np.ndarray) -> np.ndarray:
    """Boxes whose grown box overlaps no other component's box."""
    k = len(boxes)
    if k < 2:
        return np.ones(k, dtype=bool)
    if k > 256:  # sweep along x so memory stays linear
        order = np.argsort(grown[:, 0], kind="stable")
        ok = np.ones(k, dtype=bool)
        reach = np.searchsorted(grown[order, 0], grown[order, 2], side="right")
        for i in np.flatnonzero(reach - np.arange(k) > 1):
            a = order[i]
            for b in order[i + 1 : reach[i]]:
                if _overlap(grown[a], boxes[b]) or _overlap(grown[b], boxes[a]):
                    ok[a] = ok[b] = False
        return ok
    g, b = grown[:, None, :], boxes[None, :, :]
    hit = (g[..., 0] <= b[..., 2]) & (b[..., 0] <= g[..., 2]) & (g[..., 1] <= b[..., 3]) & (
        b[..., 1] <= g[..., 3]
    )
    np.fill_diagonal(hit, False)
    return ~(hit | hit.T).any(axis=1)


def _overlap(a, b) -> bool:
    return a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]


def extract_blobs(
    image: np.ndarray,
    *,
    threshold: float,
    level: float,
    mode: str = "neighbours",
    background: float | None = None,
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

    Returns
    -------
    Blobs
    """
    h, w = image.shape
    level = min(float(level), float(threshold))
    general = Blobs((h, w), threshold, level, mode, background, image)
    if mode not in ("neighbours", "above"):
        return general
    if image.dtype == np.uint8:
        low = cv2.threshold(image, level, 1, cv2.THRESH_BINARY)[1]
    else:
        low = cv2.compare(image, level, cv2.CMP_GT)
    boxes = component_boxes(low)
    if len(boxes) == 0:
        return general
    grown = np.empty_like(boxes)
    grown[:, :2] = np.maximum(boxes[:, :2] - 1, 0)
    grown[:, 2] = np.minimum(boxes[:, 2] + 1, w - 1)
    grown[:, 3] = np.minimum(boxes[:, 3] + 1, h - 1)
    extent = grown[:, 2:] - grown[:, :2]
    size = int(extent.max()) + 1
    if size > MAX_WINDOW or not _isolated(boxes, grown).all():
        return general
    windows = _cut_windows(image, grown, size, threshold, level, mode, background)
    if windows is None:
        return general
    return Blobs((h, w), threshold, level, mode, background, image, windows=[windows])


def _cut_windows(image, grown, size, threshold, level, mode, background):
    """One window per isolated component; None where a component is not a single blob."""
    h, w = image.shape
    ar = np.arange(size)
    ext = grown[:, 2:] - grown[:, :2]
    inbox = (ar[None, :, None] <= ext[:, 1, None, None]) & (ar[None, None, :] <= ext[:, 0, None, None])
    ys = np.minimum(grown[:, 1, None] + ar, h - 1)
    xs = np.minimum(grown[:, 0, None] + ar, w - 1)
    values = image.ravel().take((ys * w)[:, :, None] + xs[:, None, :])
    low = (values > level) & inbox
    comp = (values > threshold) & inbox
    # a component is one blob when its comparator runs chain down the rows, one run per row
    rows = comp.any(axis=2)
    lit = rows.any(axis=1)
    n_lit = np.count_nonzero(lit)
    if n_lit == 0:
        return None
    if n_lit < len(lit):  # components above the selection level only: not markers
        values, low, comp, inbox, rows, grown = (
            a[lit] for a in (values, low, comp, inbox, rows, grown)
        )
    if not _single_chain(comp, rows):
        return None
    first_row = rows.argmax(axis=1)
    first_col = comp[np.arange(len(comp)), first_row].argmax(axis=1)
    # blobs are numbered in raster order of their first pixel, windows kept in blob order
    order = np.lexsort((grown[:, 0] + first_col, grown[:, 1] + first_row))
    values, low, comp, inbox = values[order], low[order], comp[order], inbox[order]
    ring = low.copy()
    ring[:, 1:, :] |= low[:, :-1, :]
    ring[:, :-1, :] |= low[:, 1:, :]
    rows = ring.copy()
    ring[:, :, 1:] |= rows[:, :, :-1]
    ring[:, :, :-1] |= rows[:, :, 1:]
    ring &= inbox
    selected = ring if mode == "neighbours" else low
    n = len(order)
    plateau = (values * selected).reshape(n, -1).max(axis=1).astype(np.float64)
    if background is not None:
        bg = np.full(n, float(background))
    else:
        bg = _ring_background(values, ring & ~low, level)
    origin = np.column_stack([grown[order, 0], grown[order, 1]])
    return BlobWindows(np.arange(n), values, selected, low & selected, comp, origin, bg, plateau)


def _single_chain(comp, rows) -> bool:
    """True when every window's comparator pixels form one run per row on consecutive rows,
    each run touching the next (so they are one 8-connected blob). Every window must have
    at least one comparator pixel."""
    starts = comp.copy()
    starts[:, :, 1:] &= ~comp[:, :, :-1]
    row_starts = rows.copy()
    row_starts[:, 1:] &= ~rows[:, :-1]
    # as many runs as lit rows, and as many row blocks as windows
    if np.count_nonzero(starts) != np.count_nonzero(rows) or np.count_nonzero(
        row_starts
    ) != len(comp):
        return False
    wide = comp.copy()
    wide[:, :, 1:] |= comp[:, :, :-1]
    wide[:, :, :-1] |= comp[:, :, 1:]
    apart = (rows[:, 1:] & rows[:, :-1]) & ~(comp[:, 1:] & wide[:, :-1]).any(axis=2)
    return np.count_nonzero(apart) == 0


def _ring_background(values, ring, level):
    """Per-window background from the ring pixels (see :func:`core.selection.ring_background`)."""
    n = len(values)
    v = values.reshape(n, -1).astype(np.float64)
    r = ring.reshape(n, -1).astype(np.float64)
    ones = np.ones(v.shape[1])
    count = r @ ones
    first = np.einsum("ij,ij->i", v, r) / np.maximum(count, 1)
    r2 = r * (v <= (first + 0.25 * (level - first))[:, None])
    count2 = r2 @ ones
    return np.where(count2 > 0, np.einsum("ij,ij->i", v, r2) / np.maximum(count2, 1), first)


def _segments_from_windows(windows: list[BlobWindows], shape) -> Segments:
    ys, x1s, x2s, blobs = [], [], [], []
    for win in windows:
        edges = np.diff(win.comparator.view(np.int8), axis=2, prepend=np.int8(0),
                        append=np.int8(0))
        k, r, c = np.nonzero(edges == 1)
        ec = np.nonzero(edges == -1)[2] - 1
        ys.append(win.origin[k, 1] + r)
        x1s.append(win.origin[k, 0] + c)
        x2s.append(win.origin[k, 0] + ec)
        blobs.append(win.blob[k])
    y, x1, x2, blob = (np.concatenate(a) for a in (ys, x1s, x2s, blobs))
    order = np.lexsort((x1, y))
    n = int(sum(len(w.blob) for w in windows))
    return Segments(y[order].astype(np.int32), x2[order].astype(np.int32),
                    (x2 - x1 + 1)[order].astype(np.int32), blob[order].astype(np.int32), n,
                    tuple(shape))


def _pixels_from_windows(windows: list[BlobWindows], n_blobs, mode, level) -> BlobPixels:
    parts = []
    bg = np.zeros(n_blobs)
    plateau = np.zeros(n_blobs)
    for win in windows:
        s2 = win.size * win.size
        flat = np.flatnonzero(win.selected)
        k = flat // s2
        rc = flat - k * s2
        r = rc // win.size
        parts.append((win.blob[k], win.origin[k, 1] + r, win.origin[k, 0] + rc - r * win.size,
                      win.values.ravel()[flat].astype(np.float64), win.above.ravel()[flat]))
        bg[win.blob] = win.background
        plateau[win.blob] = win.plateau
    blob, y, x, value, above = (np.concatenate(a) for a in zip(*parts, strict=True))
    if len(windows) > 1 or np.any(blob[1:] < blob[:-1]):
        order = np.lexsort((x, y, blob))
        blob, y, x, value, above = blob[order], y[order], x[order], value[order], above[order]
    ptr = np.searchsorted(blob, np.arange(n_blobs + 1))
    return BlobPixels(y, x, value, blob, ptr, above, bg, plateau,
                      np.zeros(n_blobs, dtype=bool), mode, level)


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
        size = int(side[blobs].max())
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
