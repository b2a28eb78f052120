"""The blobs of one image in three equivalent forms, built in one pass where possible.

:func:`extract_blobs` returns a :class:`Blobs` holding, for the same blobs,

- the comparator's run-length :class:`~core.detect.segments.Segments` (what binary
  estimators use),
- the data selector's grey pixels as flat :class:`~core.detect.selection.BlobPixels`, and
- :class:`BlobWindows`: each blob's surroundings cut out as one window of a dense
  ``(K, S, S)`` stack, on which grey estimators run with a handful of array operations.

Each form is built on first use from whichever exists. :func:`extract_blobs` is the one
back end of the two front ends of :mod:`core.detect.components` (the compiled scan, or
OpenCV's contours without numba): the isolated components come as one stack of windows,
cut in one pass; the other blobs (touching markers, meeting neighbourhoods, large blobs,
blobs whose selection floods past their surroundings) take the general path of
:mod:`.segments` and :mod:`.selection` on their reach boxes (:mod:`.crops`, the bounded
data selector), and the two parts are numbered together (:class:`_MixedBlobs`); a frame
the front end cannot cut takes the general path: the comparator's segments of the whole
image, each blob's selection on its reach box. Every path gives the same result (the tests
compare them); binary estimators never compute the grey selection or the background.

Blobs larger than the limits (``max_area`` pixels, ``max_extent`` pixels wide or tall) are
dropped before any grey value is read (:attr:`Blobs.oversized` counts them), and a frame
with more than :data:`MAX_BLOBS` blobs gives none (:attr:`Blobs.too_many`): noise above
the threshold, not markers.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .. import jit
from .components import oversized, window_cut
from .crops import _nothing, reach_blobs
from .kernels.windows import scatter_windows
from .segments import Segments, find_segments, merge_segments, segment_pixels
from .selection import BlobPixels, bytes_per_frame, merge_pixels
from .windows import MARGIN, BlobWindows

__all__ = ["MAX_BLOBS", "Blobs", "BlobWindows", "blob_pixels", "extract_blobs",
           "find_blobs_general"]

#: Most blobs a frame may hold (after the size limits); a frame with more gives none: its
#: comparator output is noise (a wrong exposure or threshold), not markers, and reading
#: its grey values would cost more than the frame.
MAX_BLOBS = 1 << 14


class Blobs:
    """The blobs of one image (see the module docstring); forms are built lazily."""

    #: Blobs dropped for their size (more than ``max_area`` pixels, or wider or taller
    #: than ``max_extent``) before any grey value was read.
    oversized: int = 0
    #: Blobs found where there were more than :data:`MAX_BLOBS` (and none kept); else 0.
    too_many: int = 0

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
                self._pixels = blob_pixels(self._image, self.segments,
                                           threshold=self.threshold, level=self.level,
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

    def boxes(self) -> np.ndarray:
        """``(n_blobs, 4)`` int64 box ``[x_min, y_min, x_max, y_max]`` (inclusive) of each
        blob's comparator pixels."""
        if self._stack is not None:
            return self._stack.boxes()
        return self.segments.blob_bboxes()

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
        out = Blobs(
            self.shape, self.threshold, self.level, self.mode, self._background, self._image,
            None if self._segments is None else self._segments.select(keep_blobs),
            None if self._pixels is None else self._pixels.select(keep_blobs),
            windows,
            None if self._stack is None else self._stack.take(np.flatnonzero(keep_blobs)),
        )
        out.oversized = self.oversized
        return out


def extract_blobs(
    image: np.ndarray,
    *,
    threshold: float,
    level: float,
    mode: str = "neighbours",
    background: float | None = None,
    row_pairs: np.ndarray | None = None,
    max_area: int | None = None,
    max_extent: int | None = None,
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
    max_area : int, optional
        Blobs of more pixels above the threshold are dropped (counted in
        :attr:`Blobs.oversized`) before any grey value is read; None: no limit.
    max_extent : int, optional
        Likewise for blobs whose box is wider or taller than this many pixels.

    Returns
    -------
    Blobs
    """
    h, w = image.shape
    level = min(float(level), float(threshold))
    limits = {"max_area": max_area, "max_extent": max_extent}
    # the one-pass path pads with zeros, which must lie at or below the selection level
    if mode not in ("neighbours", "above") or not level >= 0:
        return find_blobs_general(image, threshold=threshold, level=level, mode=mode,
                                  background=background, **limits)
    cut = window_cut(image, threshold=threshold, level=level, mode=mode, background=background,
                     row_pairs=row_pairs, **limits)
    if cut is None:  # the whole image by the general path
        return find_blobs_general(image, threshold=threshold, level=level, mode=mode,
                                  background=background, **limits)
    threshold = float(threshold)
    args = ((h, w), threshold, level, mode, background, image)
    n = len(cut.first) + (0 if cut.stack is None else len(cut.stack))
    if n > MAX_BLOBS or not len(cut.first):
        out = Blobs(*args, *_nothing((h, w), mode, level, level < threshold)) if (
            n > MAX_BLOBS or cut.stack is None) else Blobs(*args, stack=cut.stack)
        out.oversized, out.too_many = cut.oversized, n if n > MAX_BLOBS else 0
        return out
    segments, pixels = reach_blobs(image, cut.boxes, cut.first, threshold=threshold,
                                   level=level, mode=mode, background=background,
                                   grey=level < threshold, loose=cut.loose)
    crops = Blobs(*args, segments, pixels)
    out = crops if cut.stack is None else _MixedBlobs(crops, cut.stack)
    out.oversized = cut.oversized
    return out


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
        self._boxes = None
        k = len(stack)
        # the flat image index of each blob's first comparator pixel: the stack's from its
        # first comparator cell and its window's corner (the whole stack's cell index is not
        # needed), the crops' from each blob's first run (runs in raster order, blobs
        # numbered by their first: the running maximum of the numbers rises at each first)
        side = stack.comp.shape[2]
        row, col = np.divmod(stack.comp.reshape(k, -1).argmax(axis=1), side)
        stack_key = (stack.corner[:, 1].astype(np.int64) + row) * self.shape[1] + (
            stack.corner[:, 0] + col)
        seg = crops.segments
        blob = seg.blob.astype(np.int64)
        start = np.flatnonzero(blob > np.maximum.accumulate(np.r_[-1, blob[:-1]]))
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
            self._pixels = merge_pixels([self._stack.pixel_fields(), self._crops.pixels],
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
        out = np.empty((self.n_blobs, *np.shape(of_stack)[1:]),
                       dtype=np.result_type(of_stack, of_crops))
        out[self._position[0]] = of_stack
        out[self._position[1]] = of_crops
        return out

    def boxes(self) -> np.ndarray:
        if self._boxes is None:
            self._boxes = self._per_blob(self._stack.boxes(), self._crops.boxes())
            self._boxes.flags.writeable = False
        return self._boxes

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
    # windows of each side up to 8 px, then of 16, 32, ... px: a frame of thousands of
    # small blobs (noise, speckles) gets small windows
    bucket = np.where(side <= 8, side, 8 * np.ceil(np.log2(np.maximum(side, 8))).astype(int))
    comp_owner = segments.blob
    out = []
    for b in np.unique(bucket):
        blobs = np.flatnonzero(bucket == b)
        size = int(side[blobs].max()) + MARGIN
        slot = np.full(n, -1)
        slot[blobs] = np.arange(len(blobs))
        shape = (len(blobs), size, size)
        values = np.zeros(shape)
        selected = np.zeros(shape, dtype=bool)
        above = np.zeros(shape, dtype=bool)
        comparator = np.zeros(shape, dtype=bool)
        if jit.AVAILABLE:
            scatter_windows(slot, x0, y0, pixels.y, pixels.x, pixels.value, pixels.blob,
                            pixels.above, segments.y, segments.x1, segments.x2, comp_owner,
                            values, selected, above, comparator)
        else:
            m = slot[pixels.blob] >= 0
            k = slot[pixels.blob[m]]
            r = pixels.y[m] - y0[pixels.blob[m]]
            c = pixels.x[m] - x0[pixels.blob[m]]
            values[k, r, c] = pixels.value[m]
            selected[k, r, c] = True
            above[k, r, c] = pixels.above[m]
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


def find_blobs_general(image, *, threshold, level, mode="neighbours", background=None,
                       max_area=None, max_extent=None) -> Blobs:
    """:func:`extract_blobs` without the one-pass path (tests compare the two): the
    comparator's segments of the whole image, the oversized blobs dropped, each other
    blob's selection on its reach box (:func:`blob_pixels`)."""
    segments = find_segments(image, threshold)
    big = oversized(segments.blob_areas(), segments.blob_bboxes(), max_area, max_extent)
    if big.any():
        segments = segments.select(~big)
    level = min(float(level), float(threshold))
    args = (image.shape, threshold, level, mode, background, image)
    if segments.n_blobs > MAX_BLOBS:
        out = Blobs(*args, *_nothing(image.shape, mode, level, True))
        out.too_many = segments.n_blobs
    else:
        out = Blobs(*args, segments)
    out.oversized = int(np.count_nonzero(big))
    return out


def blob_pixels(image, segments: Segments, *, threshold: float, level: float,
                mode: str = "neighbours", background: float | None = None) -> BlobPixels:
    """The data selector's pixels of the blobs of ``segments``, each on its reach box
    (:func:`core.detect.crops.reach_blobs`), numbered as the segments' blobs."""
    start = np.unique(segments.blob, return_index=True)[1]  # each blob's first segment
    first = segments.y[start].astype(np.int64) * image.shape[1] + segments.x1[start]
    return reach_blobs(image, segments.blob_bboxes(), first, threshold=threshold,
                       level=level, mode=mode, background=background, grey=True)[1]
