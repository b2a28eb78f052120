"""Compiled per-window kernels (numba) of the blob windows and the grey estimators, with the
same results as the array code of :mod:`core.detect.windows`, :mod:`core.detect.estimators.grey` and
:mod:`core.detect.estimators.interpolated`.

The array code runs a few dozen numpy operations per frame over all windows at once; on
the bench frame (50 markers, radius 4) that is most of the time after OpenCV's stages,
because each operation's fixed cost and its passes over the window stack dominate, not
the arithmetic.
A kernel visits each window's cells once, as the camera's hardware would. numba compiles
the kernels on first use and caches them on disk (see :mod:`core.jit`); where numba is not installed, :data:`AVAILABLE` is
False and the estimators use the array code.

The kernels follow the array code's conventions exactly: cells beyond a window's edge are
empty (the windows' margin guarantees that nothing of the blob lies there), unselected
cells are empty for the fills and never above the level, and a run's sub-pixel ends come
from the ``"area"`` or ``"linear"`` edge model of :func:`core.detect.estimators.interpolated.interpolated`.
"""

from __future__ import annotations

import numpy as np

from ... import jit

__all__ = ["AVAILABLE", "interpolated_windows", "moved_sums", "weighted_windows",
           "window_statistics"]

#: True when the kernels can be compiled (numba is installed).
AVAILABLE = jit.AVAILABLE


def _edge_sum(fill, r, c, dr, dc, size):
    """Fills of cell ``(r, c)`` and of the two cells beyond it in direction ``(dr, dc)``."""
    total = fill[r, c]
    for step in (1, 2):
        rr, cc = r + step * dr, c + step * dc
        if 0 <= rr < size and 0 <= cc < size:
            total += fill[rr, cc]
    return total


def _end_position(values, selected, k, fill, r, c, dr, dc, size, level, linear):
    """Sub-pixel position, along ``(dr, dc)``, of the run end at ``(r, c)`` of window
    ``k`` (the run lies on the side opposite to ``(dr, dc)``)."""
    along = c if dc != 0 else r
    sign = float(dr + dc)
    if not linear:
        return along + sign * (_edge_sum(fill, r, c, dr, dc, size) - 0.5)
    rr, cc = r + dr, c + dc
    if 0 <= rr < size and 0 <= cc < size and selected[k, rr, cc]:
        v = float(values[k, r, c])
        return along + sign * (v - level) / (v - float(values[k, rr, cc]))
    return along + 0.5 * sign


def _interpolated_windows(values, selected, level, background, plateau, linear, column_y,
                          out):
    k_windows, size, _ = values.shape
    fill = np.zeros((size, size))
    above = np.zeros((size, size), dtype=np.bool_)
    n_max = 4 * size * size
    along = np.empty(n_max)
    across = np.empty(n_max)
    is_col = np.empty(n_max, dtype=np.bool_)
    sums = np.empty(6)  # rows: Σ ±sub, Σ ±sub², Σ ±sub·r; columns: Σ ±sub, Σ ±sub², -
    for k in range(k_windows):
        lev = level[k]
        bg = background[k]
        contrast = plateau[k] - bg
        inv = 1.0 / contrast if contrast > 0 else 0.0
        for r in range(size):
            for c in range(size):
                s = selected[k, r, c]
                v = float(values[k, r, c])
                above[r, c] = s and v > lev
                f = (v - bg) * inv if s else 0.0
                fill[r, c] = min(max(f, 0.0), 1.0)
        sums[:] = 0.0
        n = 0
        for col in (False, True):  # runs along rows, then along columns
            for line in range(size):
                i = 0
                while i < size:
                    r, c = (i, line) if col else (line, i)
                    if not above[r, c]:
                        i += 1
                        continue
                    first = i
                    while i + 1 < size and (above[line, i + 1] if not col else above[i + 1, line]):
                        i += 1
                    for at, sign in ((first, -1), (i, 1)):  # the run's start and end
                        r, c = (at, line) if col else (line, at)
                        dr, dc = (sign, 0) if col else (0, sign)
                        sub = _end_position(values, selected, k, fill, r, c, dr, dc, size,
                                            lev, linear)
                        base = 3 if col else 0
                        sums[base] += sign * sub
                        sums[base + 1] += sign * sub * sub
                        if not col:
                            sums[2] += sign * sub * line
                        along[n] = sub
                        across[n] = line
                        is_col[n] = col
                        n += 1
                    i += 1
        x0 = 0.5 * sums[1] / sums[0]
        y0 = 0.5 * sums[4] / sums[3] if column_y else sums[2] / sums[0]
        if not (np.isfinite(x0) and np.isfinite(y0)):
            out[k, :] = np.nan
            continue
        total = 0.0
        total2 = 0.0
        for j in range(n):
            da = along[j] - (y0 if is_col[j] else x0)
            db = across[j] - (x0 if is_col[j] else y0)
            d2 = da * da + db * db
            total += np.sqrt(d2)
            total2 += d2
        mean = total / n
        out[k, 0] = x0
        out[k, 1] = y0
        out[k, 2] = mean
        out[k, 3] = total2 / n - mean * mean


def _window_statistics(values, low, inner, dilated, background, plateau):
    k_windows, size, _ = values.shape
    across = np.zeros((size, size), dtype=np.bool_)
    ring = np.empty(size * size)
    for k in range(k_windows):
        top = 0.0
        for r in range(size):
            for c in range(size):
                top = max(top, float(values[k, r, c]))
                dilated[k, r, c] = False
                across[r, c] = low[k, r, c] or (c > 0 and low[k, r, c - 1]) or (
                    c + 1 < inner and low[k, r, c + 1])
        plateau[k] = top
        count = 0
        total = 0.0
        for r in range(inner):
            for c in range(inner):
                hit = across[r, c] or (r > 0 and across[r - 1, c]) or (
                    r + 1 < inner and across[r + 1, c])
                dilated[k, r, c] = hit
                if hit and not low[k, r, c]:
                    v = float(values[k, r, c])
                    ring[count] = v
                    count += 1
                    total += v
        first = total / max(count, 1)
        limit = first + 0.25 * (background[k] - first)  # background holds the level
        kept = 0
        total = 0.0
        for j in range(count):
            if ring[j] <= limit:
                kept += 1
                total += ring[j]
        background[k] = total / kept if kept > 0 else first


def _weighted_windows(values, selected, background, out):
    k_windows, size, _ = values.shape
    for k in range(k_windows):
        sx = sy = sw = 0.0
        bg = background[k]
        for r in range(size):
            for c in range(size):
                if selected[k, r, c]:
                    w = float(values[k, r, c]) - bg
                    if w > 0:
                        sx += w * c
                        sy += w * r
                        sw += w
        out[k, 0] = sx / sw if sw > 0 else np.nan
        out[k, 1] = sy / sw if sw > 0 else np.nan
        out[k, 2] = sw


def scatter_windows(slot, x0, y0, py, px, pvalue, pblob, pabove, sy, sx1, sx2, sblob,
                    values, selected, above, comparator):
    """Scatter the selected pixels (``py, px, pvalue, pblob, pabove``) and the comparator
    segments (``sy, sx1, sx2, sblob``) of the blobs with ``slot[b] >= 0`` into their windows
    ``values, selected, above, comparator`` (K, S, S), window ``slot[b]`` with its corner
    at ``(x0[b], y0[b])``; in place (compiled)."""
    for i in range(len(py)):
        b = pblob[i]
        k = slot[b]
        if k >= 0:
            r, c = py[i] - y0[b], px[i] - x0[b]
            values[k, r, c] = pvalue[i]
            selected[k, r, c] = True
            above[k, r, c] = pabove[i]
    for j in range(len(sy)):
        b = sblob[j]
        k = slot[b]
        if k >= 0:
            for x in range(sx1[j], sx2[j] + 1):
                comparator[k, sy[j] - y0[b], x - x0[b]] = True


def _covered_offset(fill, a, b):
    """:func:`core.detect.estimators.grey._covered_offset` of one pixel (the same
    arithmetic)."""
    f = min(max(fill, 0.0), 1.0)
    if not f > 0:
        return 0.0
    small = f <= 0.5
    g = f if small else 1.0 - f
    c = 0.5 * (a + b)
    e = 0.5 * (a - b)
    f1 = 0.5 * b / max(a, 1e-300) if a > 0 else 0.0
    if not g > 0:
        m = c
    elif g <= f1:
        m = c - (2.0 / 3.0) * np.sqrt(2.0 * a * b * g)
    else:
        t = e - a * (g - f1)
        m = (f1 * (e + b / 3.0) + (g - f1) * 0.5 * (t + e)) / g
    return m if small else g * m / f


def moved_sums(data, y, x, blob, background, fill, weight, n):
    """``(2, n)``: each blob's ``Σ w·(dx, dy)`` of the covered-part shifts of its partly
    filled pixels (:func:`core.detect.estimators.grey.weighted_boundary`'s edge
    correction, its :func:`~core.detect.estimators.grey._edge_shift` pixel by pixel,
    without temporaries; neighbours outside the image read the blob's ``background``)."""
    h, wd = data.shape
    out = np.zeros((2, n))
    for i in range(len(y)):
        f = fill[i]
        if not (f > 0.0 and f < 1.0):
            continue
        yy, xx, b = y[i], x[i], blob[i]
        bg = background[b]
        right = float(data[yy, xx + 1]) if xx < wd - 1 else bg
        left = float(data[yy, xx - 1]) if xx > 0 else bg
        down = float(data[yy + 1, xx]) if yy < h - 1 else bg
        up = float(data[yy - 1, xx]) if yy > 0 else bg
        gx = right - left
        gy = down - up
        norm = np.sqrt(gx * gx + gy * gy)
        nx = gx / norm if norm > 0 else 0.0
        ny = gy / norm if norm > 0 else 0.0
        ax, ay = abs(nx), abs(ny)
        m = _covered_offset(f, max(ax, ay), min(ax, ay))
        out[0, b] += weight[i] * (m * nx)
        out[1, b] += weight[i] * (m * ny)
    return out


jit.compile_kernels(globals(), ["_edge_sum", "_end_position", "_interpolated_windows",
                                 "_window_statistics", "_weighted_windows", "scatter_windows",
                                 "_covered_offset", "moved_sums"])


def window_statistics(values, low, level, *, inner: int):
    """The 3 × 3 dilation of ``low``, the ring background and the plateau of each window
    of a :class:`core.detect.windows.WindowStack` (compiled :func:`core.detect.windows._dilate`,
    :func:`core.detect.windows._ring_background` and the window maximum).

    Parameters
    ----------
    values : (K, S + M, S + M) ndarray
        The stack's raw values (separators zero).
    low : (K, S + M, S + M) bool
        Cells above the selection level.
    level : float
        The selection level.
    inner : int
        ``S``, the window side without the separators.

    Returns
    -------
    dilated : (K, S + M, S + M) bool
        Separators left False.
    background, plateau : (K,) float64
    """
    k = len(values)
    dilated = np.empty(values.shape, dtype=bool)
    background = np.full(k, float(level))
    plateau = np.empty(k)
    _window_statistics(values, low, inner, dilated, background, plateau)
    return dilated, background, plateau


def weighted_windows(win):
    """Amplitude-weighted centroid of every window of a stack (compiled
    :func:`core.detect.estimators.grey.weighted` on windows).

    Returns
    -------
    xy : (K, 2) float64
        Image coordinates (NaN where no selected cell is above the background).
    total : (K,) float64
        ``Σ w``.
    """
    out = np.empty((len(win.blob), 3))
    _weighted_windows(win.values, win.selected,
                      np.ascontiguousarray(win.background, np.float64), out)
    return out[:, :2] + win.origin, out[:, 2]


def interpolated_windows(win, level, *, linear: bool, column_y: bool):
    """The interpolated-boundary centre of every window of a stack (compiled).

    Parameters
    ----------
    win : core.detect.blobs.BlobWindows
        ``K`` windows of side ``S`` (values, selected, origin, background, plateau).
    level : (K,) float64
        Crossing level of each window's blob (raw counts).
    linear : bool
        The ``"linear"`` edge model (else ``"area"``).
    column_y : bool
        ``Y`` from the columns' runs (``interpolated``) or from the rows' chords
        (``interpolated-rows``).

    Without numba this runs as plain Python: correct, but far slower than the array code.

    Returns
    -------
    xy : (K, 2) float64
        Image coordinates of the centres (NaN where the window has no runs).
    radius, variance : (K,) float64
        Mean distance of the edge points from the centre and their variance about it.
    """
    out = np.empty((len(win.blob), 4))
    _interpolated_windows(win.values, win.selected, np.ascontiguousarray(level, np.float64),
                          np.ascontiguousarray(win.background, np.float64),
                          np.ascontiguousarray(win.plateau, np.float64), bool(linear),
                          bool(column_y), out)
    return out[:, :2] + win.origin, out[:, 2], out[:, 3]
