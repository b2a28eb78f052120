"""Compiled statistics of the crop kernel (numba): the local floor of a crop's border
(:func:`border_floor`, the number :func:`core.detect.crops.local_floor` gives), by
medians counted over the values' levels (:func:`median_of`) in time linear in the
values, whatever they are; and a blob's ring background (:func:`trimmed_ring_mean`).
"""

from __future__ import annotations

import numpy as np

from ... import jit

__all__ = ["border_floor", "median_of", "rank_value", "trimmed_ring_mean"]

#: The most bins of one coarse counting pass of :func:`rank_value`.
_RANK_BINS = 256


def rank_value(values, n, r, counts, work):
    """The ``r``-th smallest of the integer-valued ``values[:n]`` (0-based; ``values`` is
    left as it is, ``work`` holds at least ``n``): counted over ``len(counts)`` bins
    (int64) when the values span fewer levels; else counted over bins of ``2^s`` levels
    each (about one value a bin: the power of two from 16 to :data:`_RANK_BINS` nearest
    above ``n``), the values of the bin holding rank ``r`` copied to ``work`` and the count
    repeated on them. Each repetition divides the span by 16 at least, so a 16-bit value
    takes four at most: ``O(n + bins)`` whatever the values, without a data-dependent swap
    per value."""
    src = values
    m = n
    while True:
        lo, hi = src[0], src[0]
        for i in range(1, m):
            lo = min(lo, src[i])
            hi = max(hi, src[i])
        span = int(hi - lo)
        if span < len(counts):
            counts[:span + 1] = 0
            for i in range(m):
                counts[int(src[i] - lo)] += 1
            seen = 0
            for u in range(span + 1):
                seen += counts[u]
                if seen > r:
                    return lo + u
        bins = 16  # about one value a bin
        while bins < m and bins < _RANK_BINS:
            bins *= 2
        shift = 0
        while (span >> shift) >= bins:
            shift += 1
        counts[:bins] = 0
        for i in range(m):
            counts[int(src[i] - lo) >> shift] += 1
        seen = 0
        a = 0
        for u in range(bins):
            if seen + counts[u] > r:
                a = u
                break
            seen += counts[u]
        r -= seen
        kept = 0  # the values of bin a, compacted to the front of work
        for i in range(m):
            if (int(src[i] - lo) >> shift) == a:
                work[kept] = src[i]
                kept += 1
        src = work
        m = kept


def median_of(values, n, counts, work):
    """Median of the integer-valued ``values[:n]`` (``work``: :func:`rank_value`'s), the
    mean of the two middle values for even ``n``: the number sorting gives, in linear
    time."""
    k = (n - 1) // 2
    lower = rank_value(values, n, k, counts, work)
    if n % 2:
        return lower
    # the next rank: ``lower`` again if more than k + 1 values are at most it, else the
    # smallest value above it
    at_most = 0
    upper = np.inf
    for i in range(n):
        if values[i] <= lower:
            at_most += 1
        else:
            upper = min(upper, values[i])
    if at_most > k + 1:
        upper = lower
    return 0.5 * (lower + upper)


def border_floor(image, x0, y0, x1, y1, sigmas, scratch, counts, work):
    """:func:`core.detect.crops.local_floor` of the box ``[x0, x1] × [y0, y1]`` of
    ``image``, read in place: the median of its border pixels (the sides on the image edge
    left out unless every side is) plus ``sigmas`` × 1.4826 × their median absolute
    deviation. ``scratch`` and ``work`` hold at least ``2 (h + w)`` values each; ``counts``
    (int64, at least :data:`_RANK_BINS` long) and ``work`` are :func:`rank_value`'s."""
    top, bottom = y0 > 0, y1 < image.shape[0] - 1
    left, right = x0 > 0, x1 < image.shape[1] - 1
    if not (top or bottom or left or right):
        top = bottom = left = right = True
    n = 0
    for x in range(x0, x1 + 1):
        if top:
            scratch[n] = float(image[y0, x])
            n += 1
        if bottom and y1 > y0:
            scratch[n] = float(image[y1, x])
            n += 1
    for y in range(y0 + 1, y1):
        if left:
            scratch[n] = float(image[y, x0])
            n += 1
        if right and x1 > x0:
            scratch[n] = float(image[y, x1])
            n += 1
    if n == 0:
        return 0.0
    median = median_of(scratch, n, counts, work)
    for i in range(n):  # twice the deviations: integers, as the median is a half-integer
        scratch[i] = abs(2.0 * scratch[i] - 2.0 * median)
    return median + sigmas * 1.4826 * 0.5 * median_of(scratch, n, counts, work)


def trimmed_ring_mean(ring, n, level):
    """:func:`core.detect.selection.ring_background` of the ring values ``ring[:n]`` (in
    raster order): the mean of those at most a quarter of the way from their mean to the
    level, or that mean where there are none (0 for no ring)."""
    total = 0.0
    for i in range(n):
        total += ring[i]
    first = total / max(n, 1)
    limit = first + 0.25 * (level - first)
    total = 0.0
    k = 0
    for i in range(n):
        if ring[i] <= limit:
            total += ring[i]
            k += 1
    return total / k if k > 0 else first


jit.compile_kernels(globals(), ["rank_value", "median_of", "border_floor",
                                 "trimmed_ring_mean"])
