"""Compiled search and integration of BEWRI's feasible set with the first-order rule
(numba): :func:`first_order_mean`, the steps of
:func:`core.detect.estimators.bewri.feasible_mean` without its ``(G, M)`` arrays.

The half-coverage radius of every boundary pixel for one trial centre is written to a
work array by a loop without branches or reductions (:func:`_radii_at`,
:func:`_radii_of_row`), which the compiler turns into 4-wide vector code (square root and
division a pair of pixels per cycle or so); the extremes are then taken over that array
(:func:`_largest`, :func:`_smallest`). Computed in the same order as
:func:`core.detect.estimators.bewri._rho`, the radii are the same to the last bit: the
clamp to ``r_min`` (the smallest disk that covers half a pixel) is applied after the
extreme, which commutes with it, and the curvature term of a pixel within 1e-12 px of the
centre, where the two differ, is below ``1/6`` and so clamped either way. A marker image
of radius 4.5 px costs some 100 µs (about 260 µs one pixel at a time).
"""

from __future__ import annotations

import numpy as np

from ... import jit

__all__ = ["first_order_mean"]


def _radii_at(px, py, x, y, out):
    """First-order ``ρ`` (n,) of the pixel centres ``px, py`` (n,) for the disk centre
    ``(x, y)``, unclamped, into ``out``."""
    for p in range(px.shape[0]):
        dx = px[p] - x
        dy = py[p] - y
        d2 = dx * dx + dy * dy
        m = max(abs(dx), abs(dy))
        d = np.sqrt(d2)
        out[p] = d + d2 / max(m * m, 1e-24) / (24.0 * max(d, 0.5))


def _radii_of_row(ax, sx, ay, sy, out):
    """:func:`_radii_at` from the offsets' absolute values ``ax, ay`` and squares ``sx,
    sy`` (n,), as the integration grid holds them per column and row."""
    for p in range(ax.shape[0]):
        d2 = sx[p] + sy[p]
        m = max(ax[p], ay[p])
        d = np.sqrt(d2)
        out[p] = d + d2 / max(m * m, 1e-24) / (24.0 * max(d, 0.5))


def _largest(values):
    """``max(values)``, ``-inf`` for none (two running maxima: no vector reduction)."""
    n = values.shape[0]
    a, b = -np.inf, -np.inf
    for p in range(0, n - 1, 2):
        a = max(a, values[p])
        b = max(b, values[p + 1])
    if n % 2:
        a = max(a, values[n - 1])
    return max(a, b)


def _smallest(values):
    """``min(values)``, ``inf`` for none."""
    n = values.shape[0]
    a, b = np.inf, np.inf
    for p in range(0, n - 1, 2):
        a = min(a, values[p])
        b = min(b, values[p + 1])
    if n % 2:
        a = min(a, values[n - 1])
    return min(a, b)


def _limits(top, bottom, n_inner, r_min, lo, hi):
    """``r_lo, r_hi`` from the extreme radii: clamped to ``r_min`` (``top`` only where
    there are inner pixels) and to the radius prior ``[lo, hi]``."""
    if n_inner:
        top = max(top, r_min)
    return max(top, lo), min(max(bottom, r_min), hi)


def _limits_at(ix, iy, ox, oy, x, y, r_min, lo, hi, work_in, work_out):
    """``r_lo, r_hi`` at the centre ``(x, y)`` for inner pixels ``ix, iy`` and outer
    pixels ``ox, oy``."""
    n_in, n_out = ix.shape[0], ox.shape[0]
    _radii_at(ix, iy, x, y, work_in[:n_in])
    _radii_at(ox, oy, x, y, work_out[:n_out])
    return _limits(_largest(work_in[:n_in]), _smallest(work_out[:n_out]), n_in, r_min,
                   lo, hi)


def _near(ix, iy, ox, oy, x, y, reach, margin, work_in, work_out):
    """The pixels whose ``ρ`` can be extreme within ``reach`` of ``(x, y)``
    (``bewri._may_bind``): ``(ix, iy, ox, oy)`` of those."""
    n_in, n_out = ix.shape[0], ox.shape[0]
    _radii_at(ix, iy, x, y, work_in[:n_in])
    _radii_at(ox, oy, x, y, work_out[:n_out])
    keep_in = work_in[:n_in] >= _largest(work_in[:n_in]) - 2 * reach - margin
    keep_out = work_out[:n_out] <= _smallest(work_out[:n_out]) + 2 * reach + margin
    return ix[keep_in], iy[keep_in], ox[keep_out], oy[keep_out]


def _offsets(values, centre, t, absolute, square):
    """``|values − (centre + t_i)|`` and its square (len(t), n) for the grid's offsets."""
    for i in range(t.shape[0]):
        for p in range(values.shape[0]):
            d = values[p] - (centre + t[i])
            absolute[i, p] = abs(d)
            square[i, p] = d * d


def _most_feasible(ix, iy, ox, oy, x0, y0, r_min, lo, hi, work_in, work_out, found):
    """``bewri._most_feasible``: the start if feasible, else a shrinking 7 × 7 grid
    search of the largest ``r_hi − r_lo``; ``found[0]`` False where none is positive."""
    r_lo, r_hi = _limits_at(ix, iy, ox, oy, x0, y0, r_min, lo, hi, work_in, work_out)
    cx, cy = x0, y0
    found[0] = r_hi > r_lo
    if found[0]:
        return cx, cy
    h = 0.3
    for _ in range(8):
        best, bx, by, b_lo, b_hi = -np.inf, cx, cy, 0.0, 0.0
        for i in range(7):
            for j in range(7):
                x = cx + h * (-1.0 + i / 3.0)
                y = cy + h * (-1.0 + j / 3.0)
                a, b = _limits_at(ix, iy, ox, oy, x, y, r_min, lo, hi, work_in, work_out)
                if b - a > best:
                    best, bx, by, b_lo, b_hi = b - a, x, y, a, b
        cx, cy = bx, by
        if b_hi > b_lo:
            found[0] = True
            return cx, cy
        h *= 0.4
    return cx, cy


def _extent(ix, iy, ox, oy, cx, cy, r_min, lo, hi, rays, steps, work_in, work_out):
    """``bewri._extent``: the largest distance from ``(cx, cy)`` along the ``rays`` at
    which the feasible set ends, bracketed at ``steps`` then bisected six times."""
    n_rays, n_steps = rays.shape[0], steps.shape[0]
    lo_t = np.empty(n_rays)
    hi_t = np.empty(n_rays)
    for a in range(n_rays):
        k = n_steps
        for s in range(n_steps):
            r0, r1 = _limits_at(ix, iy, ox, oy, cx + steps[s] * rays[a, 0],
                                cy + steps[s] * rays[a, 1], r_min, lo, hi, work_in, work_out)
            if r1 > r0:
                k = s
                break
        hi_t[a] = 2.0 * 0.5 ** (k - 1.0) if k > 0 else steps[0]
        lo_t[a] = 0.5 * hi_t[a] if k < n_steps else 0.0
        if k == n_steps:
            hi_t[a] = steps[n_steps - 1]
    nix, niy, nox, noy = _near(ix, iy, ox, oy, cx, cy, hi_t.max(), 0.5, work_in, work_out)
    for _ in range(6):
        for a in range(n_rays):
            mid = 0.5 * (lo_t[a] + hi_t[a])
            r0, r1 = _limits_at(nix, niy, nox, noy, cx + mid * rays[a, 0],
                                cy + mid * rays[a, 1], r_min, lo, hi, work_in, work_out)
            if r1 > r0:
                lo_t[a] = mid
            else:
                hi_t[a] = mid
    return hi_t.max()


def _grid_sums(ix, iy, ox, oy, cx, cy, t, r_min, lo, hi, weight, work_in, work_out):
    """``L`` on the grid ``cx + t_i, cy + t_j`` into ``weight`` (g, g), and the sums
    ``Σ L``, ``Σ L x``, ``Σ L y``, ``Σ L (r_lo + r_hi) / 2``."""
    g = t.shape[0]
    n_in, n_out = ix.shape[0], ox.shape[0]
    ax_in, sx_in = np.empty((g, n_in)), np.empty((g, n_in))
    ay_in, sy_in = np.empty((g, n_in)), np.empty((g, n_in))
    ax_out, sx_out = np.empty((g, n_out)), np.empty((g, n_out))
    ay_out, sy_out = np.empty((g, n_out)), np.empty((g, n_out))
    _offsets(ix, cx, t, ax_in, sx_in)
    _offsets(iy, cy, t, ay_in, sy_in)
    _offsets(ox, cx, t, ax_out, sx_out)
    _offsets(oy, cy, t, ay_out, sy_out)
    rho_in, rho_out = work_in[:n_in], work_out[:n_out]
    total = sx = sy = sr = 0.0
    for i in range(g):
        for j in range(g):
            _radii_of_row(ax_in[i], sx_in[i], ay_in[j], sy_in[j], rho_in)
            _radii_of_row(ax_out[i], sx_out[i], ay_out[j], sy_out[j], rho_out)
            a, b = _limits(_largest(rho_in), _smallest(rho_out), n_in, r_min, lo, hi)
            w = max(b - a, 0.0)
            weight[i, j] = w
            total += w
            sx += w * (cx + t[i])
            sy += w * (cy + t[j])
            sr += w * 0.5 * (a + b)
    return total, sx, sy, sr


def first_order_mean(inner, outer, x0, y0, grid, r_min, lo, hi, rays, steps, out):
    """``bewri.feasible_mean`` with the first-order rule: the most feasible point near
    ``(x0, y0)``, the feasible set's extent along ``rays`` (R, 2) bracketed at ``steps``
    px, then the mean of ``L`` on a ``grid × grid`` square of side ``2.3`` extents.

    ``inner`` (P, 2), ``outer`` (Q, 2): the blob's boundary pixel centres; ``[lo, hi]``
    the radius prior. Writes ``out = [x, y, radius, std]`` and returns True; returns False
    where the array code turns to the exact rule (no feasible centre found, a feasible
    set below 1e-3 px or an empty grid sum)."""
    ix, iy = inner[:, 0].copy(), inner[:, 1].copy()
    ox, oy = outer[:, 0].copy(), outer[:, 1].copy()
    work_in, work_out = np.empty(ix.shape[0]), np.empty(ox.shape[0])
    found = np.zeros(1, dtype=np.bool_)
    cx, cy = _most_feasible(ix, iy, ox, oy, x0, y0, r_min, lo, hi, work_in, work_out, found)
    if not found[0]:
        return False
    reach = _extent(ix, iy, ox, oy, cx, cy, r_min, lo, hi, rays, steps, work_in, work_out)
    if reach < 1e-3:
        return False
    half = 1.15 * reach + 0.01
    nix, niy, nox, noy = _near(ix, iy, ox, oy, cx, cy, np.sqrt(2.0) * half, 0.5,
                               work_in, work_out)
    t = np.empty(grid)
    for i in range(grid):
        t[i] = (i - 0.5 * (grid - 1)) * (2.0 * half / grid)
    weight = np.empty((grid, grid))
    total, sx, sy, sr = _grid_sums(nix, niy, nox, noy, cx, cy, t, r_min, lo, hi, weight,
                                   work_in, work_out)
    if not total > 0:
        return False
    mx, my = sx / total, sy / total
    var = 0.0
    for i in range(grid):
        for j in range(grid):
            var += weight[i, j] * ((cx + t[i] - mx) ** 2 + (cy + t[j] - my) ** 2)
    out[0], out[1], out[2], out[3] = mx, my, sr / total, np.sqrt(var / (2.0 * total))
    return True


jit.compile_kernels(globals(), ["_radii_at", "_radii_of_row", "_largest", "_smallest",
                                "_limits", "_limits_at", "_near", "_offsets",
                                "_most_feasible", "_extent", "_grid_sums",
                                "first_order_mean"])
