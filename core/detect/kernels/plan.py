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

__all__ = ["plan_cut"]


def _overlap(grown, i, j):
    """The boxes ``grown[i]`` and ``grown[j]`` (inclusive) share a pixel."""
    return (grown[j, 0] <= grown[i, 2] and grown[i, 0] <= grown[j, 2]
            and grown[j, 1] <= grown[i, 3] and grown[i, 1] <= grown[j, 3])


def _meeting(grown, blobs, meeting):
    """``meeting[c] = True`` for every component ``c`` with a comparator blob whose grown
    box meets another's, and for that other one (as a sweep over every pair marks it;
    components without a blob that meet none with one are left as they are: no window is
    cut for them, and only a window's neighbours decide whether it is cut). The boxes'
    tops do not decrease.

    Below a component with a blob, the sweep reads the components that start by its
    bottom row, as the full sweep does. Above it, only the components without a blob are
    needed (one with a blob has found it in its own sweep), and of those only the ones
    that reach down to its top: they are kept in an active list, dropped once they end
    above the current top. A frame of thousands of noise components beside a few markers
    so costs about the markers' neighbourhoods; the full sweep this replaces read every
    component after a tall one (a lamp's halo) for that one alone, some 2 ms on a
    1600 × 1200 frame."""
    k = grown.shape[0]
    active = np.empty(k, np.int64)  # components without a blob that may reach down
    n_active = 0
    added = 0
    for c in range(k):
        while added < c:
            if blobs[added] == 0:
                active[n_active] = added
                n_active += 1
            added += 1
        if blobs[c] == 0:
            continue
        j = c + 1
        while j < k and grown[j, 1] <= grown[c, 3]:
            if _overlap(grown, c, j):
                meeting[c] = True
                meeting[j] = True
            j += 1
        top = grown[c, 1]
        kept = 0
        for a in range(n_active):
            j = active[a]
            if grown[j, 3] < top:  # ends above this top, so above every later one
                continue
            active[kept] = j
            kept += 1
            if _overlap(grown, c, j):
                meeting[c] = True
                meeting[j] = True
        n_active = kept


def _squares(boxes, blobs, h, w, max_window, grown, corner, edge, meeting):
    """The windows' geometry of the components with a blob: the boxes grown by a pixel
    within the image, the edge flags (the box reaches the image edge), ``meeting``
    (several blobs, too large for a window or the image's smaller side, or meeting another
    component: :func:`_meeting`), the windows' side ``S`` (the largest grown box cut) and
    the corners of the ``S × S`` squares around the grown boxes, inside the image."""
    k = len(boxes)
    largest = min(max_window, h, w)
    for i in range(k):
        grown[i, 0] = max(boxes[i, 0] - 1, 0)
        grown[i, 1] = max(boxes[i, 1] - 1, 0)
        grown[i, 2] = min(boxes[i, 2] + 1, w - 1)
        grown[i, 3] = min(boxes[i, 3] + 1, h - 1)
        edge[i] = (boxes[i, 0] == 0 or boxes[i, 1] == 0 or boxes[i, 2] == w - 1
                   or boxes[i, 3] == h - 1)
        side = max(grown[i, 2] - grown[i, 0], grown[i, 3] - grown[i, 1]) + 1
        if blobs[i] > 1 or side > largest:  # touching markers, or too large for a window
            meeting[i] = True
    _meeting(grown, blobs, meeting)
    size = 0  # the windows' side: the largest grown box cut
    for i in range(k):
        if not meeting[i] and blobs[i] > 0:
            size = max(size, grown[i, 2] - grown[i, 0] + 1, grown[i, 3] - grown[i, 1] + 1)
    for i in range(k):
        for a in range(2):
            extent = grown[i, a + 2] - grown[i, a]
            at = max(grown[i, a] - (size - 1 - extent) // 2, 0)
            corner[i, a] = min(at, (w if a == 0 else h) - size)
    return size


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
    size = _squares(boxes, blobs, h, w, max_window, grown, corner, edge, meeting)
    n_alone = 0
    for c in range(k):
        if not meeting[c] and one[c] >= 0:
            alone[n_alone] = c
            n_alone += 1
    # the window budget: at most about n_pixels / 8 window cells (thousands of speckles
    # beside a few large markers: the side shrinks, the larger components go to crops)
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


jit.compile_kernels(globals(), ["_overlap", "_meeting", "_squares", "_plan"])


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
        The boxes grown by a pixel within the image, the corners of the ``S × S`` squares
        around them (inside the image; meaningful for the cut ones), and whether each box
        reaches the image edge.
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
