"""Boundary pixels and edge points of binary blobs, for all blobs of an image at once.

Helpers of the binary centre estimators (:mod:`core.detect.estimators.binary`). Everything is
computed from the comparator's run-length segments alone, with no full-image array:
pixel keys are looked up in the sorted keys of the blobs' pixels.

Definitions (pixel centres at integer coordinates, 8-neighbourhoods):

* an *inner boundary pixel* of a blob is one of its pixels with a below-threshold pixel
  among its 8 neighbours inside the image;
* an *outer boundary pixel* (a "first outside pixel") is a below-threshold pixel inside
  the image with a pixel of the blob among its 8 neighbours. One below-threshold pixel
  can be an outer boundary pixel of two blobs; it is then listed once for each.

Pixels outside the image are unobserved and never part of either set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ... import jit
from ..segments import Segments, segment_pixels

__all__ = ["BoundaryPixels", "boundary_pixels", "edge_points"]

_DY = np.array([-1, -1, -1, 0, 0, 1, 1, 1])
_DX = np.array([-1, 0, 1, -1, 1, -1, 0, 1])


@dataclass(frozen=True, eq=False)
class BoundaryPixels:
    """Inner and outer boundary pixels of every blob, grouped by blob (CSR).

    Attributes
    ----------
    inner : (P, 2) float64
        ``(x, y)`` centres of the inner boundary pixels; blob ``k`` owns
        ``inner[inner_ptr[k]:inner_ptr[k+1]]``.
    inner_ptr : (n_blobs + 1,) int64
    outer : (Q, 2) float64
        ``(x, y)`` centres of the outer boundary pixels, grouped the same way.
    outer_ptr : (n_blobs + 1,) int64
    """

    inner: np.ndarray
    inner_ptr: np.ndarray
    outer: np.ndarray
    outer_ptr: np.ndarray

    def inner_blob(self) -> np.ndarray:
        """``(P,)`` blob index of each inner boundary pixel."""
        return np.repeat(np.arange(len(self.inner_ptr) - 1), np.diff(self.inner_ptr))

    def outer_blob(self) -> np.ndarray:
        """``(Q,)`` blob index of each outer boundary pixel."""
        return np.repeat(np.arange(len(self.outer_ptr) - 1), np.diff(self.outer_ptr))


def _blob_pixels(seg: Segments):
    s, x = segment_pixels(seg.x1, seg.x2)
    return seg.y[s].astype(np.int64), x, seg.blob[s].astype(np.int64)


def _ptr(blob: np.ndarray, n: int) -> np.ndarray:
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(blob, minlength=n), out=ptr[1:])
    return ptr


def _first_ending_at(row_ptr, rx2, y, x):
    """The first run of row ``y`` (``row_ptr[y]:row_ptr[y + 1]``, sorted by column) that
    ends at or after column ``x``: a binary search."""
    lo, hi = row_ptr[y], row_ptr[y + 1]
    while lo < hi:
        mid = (lo + hi) // 2
        if rx2[mid] < x:
            lo = mid + 1
        else:
            hi = mid
    return lo


def _on_near(rx1, rx2, p, end, x):
    """Whether column ``x`` lies in one of the runs ``p`` to ``p + 2`` of a row whose runs
    end at ``end``: where run ``p`` is the first ending at or after ``x - 1``, the runs the
    3-pixel window ``x - 1 … x + 1`` can meet (two where runs are maximal, three where
    a run of one pixel touches both)."""
    for q in range(p, min(p + 3, end)):
        if rx1[q] <= x <= rx2[q]:
            return True
    return False


def _grow(buffer, need):
    """``buffer`` copied into one of at least ``need`` rows (twice as long)."""
    out = np.empty((max(need, 2 * len(buffer)),) + buffer.shape[1:], buffer.dtype)
    out[:len(buffer)] = buffer
    return out


def _sort_small(v):
    """``v`` sorted in place: by insertion where it is short (a blob's few dozen keys),
    else by ``np.sort``."""
    if len(v) > 48:
        v[:] = np.sort(v)
        return
    for i in range(1, len(v)):
        key = v[i]
        j = i - 1
        while j >= 0 and v[j] > key:
            v[j + 1] = v[j]
            j -= 1
        v[j + 1] = key


def _scan_boundaries(y, x1, x2, blob, run_order, row_ptr, rx1, rx2, h, w, dy, dx, n_blobs):
    """The inner and outer boundary pixels of the runs ``y, x1, x2, blob`` (compiled), blob
    after blob: the runs ``run_order`` (grouped by blob, in their order within each), each
    pixel's 8 neighbours looked up in the runs of its row and the rows above and below
    (``row_ptr``, ``rx1``, ``rx2``: each row's runs by column), walked with one pointer
    each (the first run ending at or after ``x - 1``). Returns ``inner`` ``(P, 2)`` and
    ``outer`` ``(Q, 2)`` float64 ``(x, y)`` and their ``(n_blobs + 1,)`` pointers: the
    inner pixels in run order, each blob's outer pixels once, by raster key."""
    stride = w + 2
    inner = np.empty((max(len(y), 16), 2))
    outer = np.empty((max(2 * len(y), 16), 2))
    keys = np.empty(64, np.int64)  # the off-neighbour keys of the current blob
    inner_ptr = np.zeros(n_blobs + 1, np.int64)
    outer_ptr = np.zeros(n_blobs + 1, np.int64)
    n_in = 0
    n_out = 0
    r = 0
    for b in range(n_blobs):
        n_keys = 0
        while r < len(run_order) and blob[run_order[r]] == b:
            s = run_order[r]
            r += 1
            ys = y[s]
            up = _first_ending_at(row_ptr, rx2, ys - 1, x1[s] - 1) if ys > 0 else 0
            down = _first_ending_at(row_ptr, rx2, ys + 1, x1[s] - 1) if ys < h - 1 else 0
            same = _first_ending_at(row_ptr, rx2, ys, x1[s] - 1)
            up_end = row_ptr[ys] if ys > 0 else 0
            down_end = row_ptr[ys + 2] if ys < h - 1 else 0
            same_end = row_ptr[ys + 1]
            for x in range(x1[s], x2[s] + 1):
                while up < up_end and rx2[up] < x - 1:
                    up += 1
                while down < down_end and rx2[down] < x - 1:
                    down += 1
                while same < same_end and rx2[same] < x - 1:
                    same += 1
                boundary = False
                for k in range(8):
                    ny, nx = ys + dy[k], x + dx[k]
                    if ny < 0 or ny >= h or nx < 0 or nx >= w:
                        continue
                    if dy[k] == 0:
                        on = _on_near(rx1, rx2, same, same_end, nx)
                    elif dy[k] < 0:
                        on = _on_near(rx1, rx2, up, up_end, nx)
                    else:
                        on = _on_near(rx1, rx2, down, down_end, nx)
                    if on:
                        continue
                    boundary = True
                    if n_keys == len(keys):
                        keys = _grow(keys, n_keys + 1)
                    keys[n_keys] = (ny + 1) * stride + (nx + 1)
                    n_keys += 1
                if boundary:
                    if n_in == len(inner):
                        inner = _grow(inner, n_in + 1)
                    inner[n_in, 0] = x
                    inner[n_in, 1] = ys
                    n_in += 1
        inner_ptr[b + 1] = n_in
        mine = keys[:n_keys]  # each off neighbour once, by raster key
        _sort_small(mine)
        for i in range(n_keys):
            if i > 0 and mine[i] == mine[i - 1]:
                continue
            if n_out == len(outer):
                outer = _grow(outer, n_out + 1)
            outer[n_out, 0] = mine[i] % stride - 1
            outer[n_out, 1] = mine[i] // stride - 1
            n_out += 1
        outer_ptr[b + 1] = n_out
    return inner[:n_in].copy(), inner_ptr, outer[:n_out].copy(), outer_ptr


jit.compile_kernels(globals(), ["_first_ending_at", "_on_near", "_grow", "_sort_small", "_scan_boundaries"])


def boundary_pixels(seg: Segments, *, compiled: bool = jit.AVAILABLE) -> BoundaryPixels:
    """Inner and outer boundary pixels of every blob of ``seg``.

    Parameters
    ----------
    seg : Segments
    compiled : bool
        Scan the runs in compiled code (numba installed): memory in proportion to the
        boundary pixels; else arrays of eight neighbours for every pixel. Both give the
        same pixels in the same order.

    Returns
    -------
    BoundaryPixels
    """
    h, w = seg.shape
    n = seg.n_blobs
    if compiled:
        return _boundary_pixels_compiled(seg)
    y, x, b = _blob_pixels(seg)
    stride = np.int64(w) + 2
    key = (y + 1) * stride + (x + 1)
    order = np.argsort(key, kind="stable")
    skey = key[order]
    ny = y[:, None] + _DY
    nx = x[:, None] + _DX
    inside = (ny >= 0) & (ny < h) & (nx >= 0) & (nx < w)
    nkey = (ny + 1) * stride + (nx + 1)
    pos = np.minimum(np.searchsorted(skey, nkey), len(skey) - 1) if len(skey) else nkey * 0
    is_on = skey[pos] == nkey if len(skey) else np.zeros(nkey.shape, bool)
    off = inside & ~is_on
    # inner: pixels with an observed off neighbour, grouped by blob (stable: raster order)
    inner_mask = off.any(axis=1)
    ib = b[inner_mask]
    io = np.argsort(ib, kind="stable")
    inner = np.column_stack([x[inner_mask], y[inner_mask]])[io].astype(np.float64)
    # outer: every (blob, off neighbour) pair once
    rows, cols = np.nonzero(off)
    span = np.int64(h + 2) * stride
    okey = np.unique(b[rows] * span + nkey[rows, cols])
    ob = okey // span
    rest = okey % span
    outer = np.column_stack([rest % stride - 1, rest // stride - 1]).astype(np.float64)
    return BoundaryPixels(inner, _ptr(ib, n), outer, _ptr(ob, n))


def _boundary_pixels_compiled(seg: Segments) -> BoundaryPixels:
    """:func:`boundary_pixels` by :func:`_scan_boundaries`: the runs of each row sorted by
    column for the look-ups, one pass over the runs grouped by blob."""
    h, w = seg.shape
    y = np.asarray(seg.y, np.int64)
    x1 = np.asarray(seg.x1, np.int64)
    x2 = np.asarray(seg.x2, np.int64)
    blob = np.asarray(seg.blob, np.int64)
    order = np.lexsort((x1, y))
    row_ptr = np.searchsorted(y[order], np.arange(h + 1))
    run_order = np.argsort(blob, kind="stable")
    inner, inner_ptr, outer, outer_ptr = _scan_boundaries(
        y, x1, x2, blob, run_order, row_ptr, x1[order], x2[order], h, w, _DY, _DX,
        seg.n_blobs)
    return BoundaryPixels(inner, inner_ptr, outer, outer_ptr)


def edge_points(seg: Segments, *, columns: bool = True):
    """Sub-pixel boundary points of the blobs at the ends of their pixel runs.

    Each horizontal run ``X1..X2`` on row ``Y`` gives the pixel-edge points
    ``(X1 − 1/2, Y)`` and ``(X2 + 1/2, Y)`` (the counter transitions of equation (1));
    with ``columns`` each vertical run ``Y1..Y2`` in column ``X`` adds ``(X, Y1 − 1/2)`` and
    ``(X, Y2 + 1/2)``. Run ends on the image edge are dropped (the blob may go on).

    Returns
    -------
    xy : (M, 2) float64
        Edge points.
    blob : (M,) int64
        Blob of each point.
    """
    h, w = seg.shape
    x1 = seg.x1.astype(np.int64)
    x2 = seg.x2.astype(np.int64)
    yy = seg.y.astype(np.float64)
    bb = seg.blob.astype(np.int64)
    left, right = x1 > 0, x2 < w - 1
    pts = [
        np.column_stack([x1[left] - 0.5, yy[left]]),
        np.column_stack([x2[right] + 0.5, yy[right]]),
    ]
    blobs = [bb[left], bb[right]]
    if columns:
        y, x, b = _blob_pixels(seg)
        key = x * (np.int64(h) + 2) + y
        order = np.argsort(key, kind="stable")
        k, xs, ys, bs = key[order], x[order], y[order], b[order]
        start = np.ones(len(k), dtype=bool)
        start[1:] = k[1:] != k[:-1] + 1
        first = np.flatnonzero(start)
        last = np.append(first[1:], len(k)) - 1
        top, bottom = ys[first] > 0, ys[last] < h - 1
        pts += [
            np.column_stack([xs[first][top], ys[first][top] - 0.5]),
            np.column_stack([xs[last][bottom], ys[last][bottom] + 0.5]),
        ]
        blobs += [bs[first][top], bs[last][bottom]]
    return np.concatenate(pts).astype(np.float64), np.concatenate(blobs)
