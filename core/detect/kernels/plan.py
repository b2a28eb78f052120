"""The one-pass cut's plan in one compiled call (numba): which components of the compiled
scan become windows and which blobs go to crops (:func:`plan_cut`, the logic of
:func:`core.detect.components._scanned`).

Done with arrays it took some thirty array operations a frame, about 0.3 ms however few
the blobs: a third of a small frame's fixed cost, as much as one OpenCV pass over a
320 × 240 frame. Integers only, so the plan is the array code's to the bit.
"""

from __future__ import annotations

import numpy as np

from ... import jit
from .scan import _squares

__all__ = ["plan_cut"]


def _plan(boxes, blobs, blob_boxes, blob_component, big, h, w, reach, max_window, margin,
          n_pixels, grown, corner, edge, meeting, contained, one, alone):
    k = boxes.shape[0]
    n_blobs = blob_boxes.shape[0]
    one[:] = -1  # the blob of each one-blob component
    for b in range(n_blobs):
        if blobs[blob_component[b]] == 1:
            one[blob_component[b]] = b
    for c in range(k):
        meeting[c] = blobs[c] > 1  # set aside: several blobs
        contained[c] = False
        b = one[c]
        if b < 0:
            continue
        # the component must lie in its blob's inner box (core.detect.crops.reach_boxes)
        r = reach + (max(blob_boxes[b, 2] - blob_boxes[b, 0],
                         blob_boxes[b, 3] - blob_boxes[b, 1]) + 1) // 4 - 1
        inside = (boxes[c, 0] >= max(blob_boxes[b, 0] - r, 0)
                  and boxes[c, 1] >= max(blob_boxes[b, 1] - r, 0)
                  and boxes[c, 2] <= min(blob_boxes[b, 2] + r, w - 1)
                  and boxes[c, 3] <= min(blob_boxes[b, 3] + r, h - 1))
        contained[c] = inside
        meeting[c] = not inside or big[b]
    size, _ = _squares(boxes, blobs, h, w, max_window, k, grown, corner, edge, meeting)
    n_alone = 0
    for c in range(k):
        if not meeting[c] and one[c] >= 0:
            alone[n_alone] = c
            n_alone += 1
    # core.detect.components._window_budget: at most about n_pixels / 8 window cells
    cells = max(n_pixels // 8, 1 << 12)
    if n_alone == 0 or n_alone * (size + margin) ** 2 <= cells:
        return n_alone, size
    side = np.empty(n_alone, np.int64)
    for i in range(n_alone):
        c = alone[i]
        side[i] = max(grown[c, 2] - grown[c, 0], grown[c, 3] - grown[c, 1]) + 1
    sides = np.sort(side)
    fit = -1
    for j in range(n_alone):
        if (j + 1) * (sides[j] + margin) ** 2 <= cells:
            fit = j
    if fit < 0:
        return 0, size
    size = sides[fit]
    kept = 0
    for i in range(n_alone):
        c = alone[i]
        if side[i] > size:
            continue
        alone[kept] = c
        kept += 1
        for a in range(2):
            extent = grown[c, a + 2] - grown[c, a]
            at = max(grown[c, a] - (size - 1 - extent) // 2, 0)
            corner[c, a] = min(at, (w if a == 0 else h) - size)
    return kept, size


jit.compile_kernels(globals(), ["_plan"])


def plan_cut(found, shape, big, *, reach: int, max_window: int, margin: int, n_pixels: int):
    """Which components of ``found`` (:class:`core.detect.kernels.scan.Components`) are cut
    as windows, and their squares, as :func:`core.detect.components._scanned` decides.

    A component is cut when it holds one blob, lies in that blob's inner box (its box grown
    by ``reach`` − 1 px plus a quarter of its larger side), the blob is not ``big`` ``(B,)``
    (oversized), and its grown box meets no other one and fits a window of at most
    ``max_window`` px; where the windows of side ``S + margin`` would hold more than
    ``max(n_pixels // 8, 4096)`` cells, the side shrinks to the largest that keeps that
    and the larger components are not cut.

    Returns
    -------
    alone : (A,) int64
        The components cut, in their order.
    size : int
        The windows' side ``S``.
    grown, corner, edge : (K, 4), (K, 2), (K,)
        As :func:`core.detect.kernels.scan.squares` (the corners of the cut ones moved
        where the side shrank).
    contained : (K,) bool
        One-blob components inside their blob's inner box.
    one : (K,) int64
        The blob of each component that holds one, else -1.
    """
    h, w = shape
    k = len(found.boxes)
    grown = np.empty((k, 4), np.int64)
    corner = np.zeros((k, 2), np.int64)
    edge = np.empty(k, np.bool_)
    meeting = np.empty(k, np.bool_)
    contained = np.empty(k, np.bool_)
    one, alone = np.empty(k, np.int64), np.empty(k, np.int64)
    n_alone, size = _plan(found.boxes, found.blobs, found.blob_boxes, found.blob_component,
                          np.ascontiguousarray(big, np.bool_), h, w, int(reach),
                          int(max_window), int(margin), int(n_pixels), grown, corner, edge,
                          meeting, contained, one, alone)
    return alone[:n_alone], int(size), grown, corner, edge, contained, one
