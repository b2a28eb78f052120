"""The estimators' forward model: the exact fraction of a pixel a sharp disk covers.

``model`` fits it to a blob's grey values, ``bewri`` uses it for the binary image of a disk,
the Cramér–Rao bound of :mod:`.crb` is computed from it, and the synthetic marker images of
:mod:`core.synth.disks` (the simulation behind fig. 3) are drawn with it.

Exact coverage
--------------
For a circle of radius ``r`` at the origin and ``0 <= x, y`` let
``F(x, y) = |disk ∩ [0, x] × [0, y]|``. With ``x, y`` clipped to ``[0, r]`` and
``A(u) = (u √(r² − u²) + r² asin(u / r)) / 2`` (the area under the circle from 0 to u)::

    F(x, y) = x y                                     if x² + y² <= r²
    F(x, y) = x_c y + A(x) − A(x_c),  x_c = √(r² − y²)  otherwise

``F`` is odd in ``x`` and in ``y``, so the area inside a pixel ``[a, b] × [c, d]`` is
``F(b, d) − F(a, d) − F(b, c) + F(a, c)``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["pixel_coverage"]


def _area_under(u, r):
    u = np.clip(u, 0.0, r)
    return 0.5 * (u * np.sqrt(np.maximum(r * r - u * u, 0.0)) + r * r * np.arcsin(u / r))


def _quadrant_area(x, y, r):
    """``F(x, y)``: area of the disk in ``[0, x] × [0, y]``, odd in x and y."""
    sx, sy = np.sign(x), np.sign(y)
    x = np.minimum(np.abs(x), r)
    y = np.minimum(np.abs(y), r)
    inside = x * x + y * y <= r * r
    xc = np.sqrt(np.maximum(r * r - y * y, 0.0))
    outside = xc * y + _area_under(x, r) - _area_under(xc, r)
    return sx * sy * np.where(inside, x * y, outside)


def pixel_coverage(px, py, x0, y0, r):
    """Fraction of the unit pixel centred at ``(px, py)`` covered by the disk.

    All arguments broadcast; returns float64 in [0, 1].
    """
    a = np.asarray(px, dtype=np.float64) - x0 - 0.5
    c = np.asarray(py, dtype=np.float64) - y0 - 0.5
    b, d = a + 1.0, c + 1.0
    area = (
        _quadrant_area(b, d, r)
        - _quadrant_area(a, d, r)
        - _quadrant_area(b, c, r)
        + _quadrant_area(a, c, r)
    )
    return np.clip(area, 0.0, 1.0)
