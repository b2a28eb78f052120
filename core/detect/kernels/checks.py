"""Compiled checks of the processor's results (numba): :func:`inside_blobs`, whether each
centre lies on its blob, the test :func:`core.detect.processor._inside_blobs` makes with
arrays (a dozen array operations a frame, a tenth of a millisecond however few the
blobs: much of a small frame's fixed cost).
"""

from __future__ import annotations

import math

from ... import jit

__all__ = ["inside_blobs"]


def inside_blobs(xy, boxes, data, threshold, out):
    """``out[i]``: centre ``xy[i]`` ``(N, 2)`` lies within its comparator box ``boxes[i]``
    ``[x_min, y_min, x_max, y_max]`` (± 0.5 px; open at an image edge the blob reaches,
    beyond which the centre may lie) and on a pixel of ``data`` ``(H, W)`` above
    ``threshold`` (one of the up to four whose squares hold it), or beyond such an edge.
    NaN centres give False."""
    h, w = data.shape
    for i in range(xy.shape[0]):
        x, y = xy[i, 0], xy[i, 1]
        beyond_x = (x < -0.5 and boxes[i, 0] == 0) or (x > w - 0.5 and boxes[i, 2] == w - 1)
        beyond_y = (y < -0.5 and boxes[i, 1] == 0) or (y > h - 0.5 and boxes[i, 3] == h - 1)
        in_x = beyond_x or (boxes[i, 0] - 0.5 <= x <= boxes[i, 2] + 0.5)
        in_y = beyond_y or (boxes[i, 1] - 0.5 <= y <= boxes[i, 3] + 0.5)
        if not (in_x and in_y):  # NaN fails both comparisons
            out[i] = False
            continue
        if beyond_x or beyond_y:
            out[i] = True
            continue
        cx = min(max(x, 0.0), w - 1.0)
        cy = min(max(y, 0.0), h - 1.0)
        hit = False
        for col in (math.floor(cx + 0.5), math.ceil(cx - 0.5)):
            for row in (math.floor(cy + 0.5), math.ceil(cy - 0.5)):
                c = min(max(int(col), 0), w - 1)
                r = min(max(int(row), 0), h - 1)
                if data[r, c] > threshold:
                    hit = True
        out[i] = hit


jit.compile_kernels(globals(), ["inside_blobs"])
