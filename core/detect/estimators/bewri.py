"""BEWRI: Best Estimate Without Radius Information (refs. 15, 16 of the paper).

The binary image of a disk tells which pixels it covers by more than half; the disks
``(x0, y0, r)`` that produce exactly the observed blob form the *feasible set* ``S``. Under
a uniform prior on centre and radius the minimum-mean-square estimate of the centre is the
mean of ``S``:

    ``ĉ = ∫ c L(c) dc / ∫ L(c) dc``,  ``L(c) = max(0, r_hi(c) − r_lo(c))``,

where, for a centre ``c``, ``r_lo(c) = max_p ρ_p(c)`` over the inner boundary pixels ``p``
(each must be covered by more than half: ``r > ρ_p(c)``), ``r_hi(c) = min_q ρ_q(c)`` over the
outer boundary pixels ``q`` (each covered by at most half: ``r ≤ ρ_q(c)``) and ``ρ_p(c)`` is
the radius at which the disk centred at ``c`` covers exactly half of pixel ``p`` (coverage
grows with ``r``, so it is unique). Only boundary pixels matter: a pixel all of whose
8-neighbours are on (off) is implied by them.

Half-coverage radius
--------------------
A straight edge through a pixel's centre halves it; a circle through the centre covers a
little less than half, because of its curvature. Along the chord of length
``ℓ(θ) = 1 / max(|cos θ|, |sin θ|)`` through the pixel centre (``θ`` the direction from
``c`` to ``p``) the arc falls short of the tangent by ``u²/(2r)``, so to first order

    ``ρ_p(c) ≈ d + ℓ(θ)² / (24 d)``,  ``d = |p − c|``

(``max(d, 1/2)`` in the denominator, and at least ``sqrt(1/(2π))``, the smallest disk that
can cover half a pixel). Against the exact rule it is off by < 0.004 px for ``d > 2``,
< 0.015 px for ``1 < d < 2`` and up to 0.06 px for ``d < 1`` (one- or two-pixel blobs).

With ``exact=True`` this is refined by Newton steps on the exact coverage of
:func:`core.synth.disks.pixel_coverage` (derivative: the chord ``ℓ``, then the numerical
derivative where that converges slowly; to |coverage − 1/2| < 1e-9), for the pixels that
can bind somewhere on the grid (within 0.08 px of the extreme), which makes the feasible
set that of the simulation's rasterisation. The default is the first-order rule: in the
simulation of the issue both give the same centres to 4e-4 px RMS at radius 2 and 1e-5 px
at radius 10, and the exact rule costs 5-8 times as much.

Integration
-----------
``S`` is small (a few hundredths to tenths of a pixel across). Its extent is found by
bisection along 16 rays from the ring-fit centre (:func:`~core.detect.estimators.binary.ring_search`,
where ``L`` is largest), then ``L`` is integrated by the midpoint rule on a ``grid × grid``
square grid centred on that point. The grid is symmetric about its centre, so a blob with
the symmetries of the pixel grid (a disk centred on a pixel centre or corner) gets that
centre to rounding error. When no grid point is feasible (``S`` empty: touching, merged,
distorted or partly hidden markers) the blob is flagged ``infeasible`` and its centroid is
returned.

Limits
------
For a blob touching the image edge the pixels beyond it are unobserved, so the feasible
set is unbounded (larger disks further out fit too); the mean is then taken over the part
within about 2.3 px of the ring-fit centre and is biased (the caller's ``border`` flag
marks these blobs). A uniform prior on ``r`` is not the simulation's fixed radius, so for
one given radius the estimate is not guaranteed to beat the centroid (it does not at
radius 1.5: 0.135 against 0.133 px).
"""

from __future__ import annotations

import numpy as np

from ...errors import InputError
from .binary import _options, centroid, ring_search
from .boundary import boundary_pixels
from .coverage import pixel_coverage

__all__ = ["bewri", "feasible_mean"]

#: smallest radius that can cover half a pixel (πr² = 1/2)
_R_MIN = np.sqrt(0.5 / np.pi)
_RAYS = np.exp(1j * np.pi * np.arange(16) / 8)


def _half_radius(points, cx, cy, *, exact: bool, iterations: int = 3):
    """``ρ(c)`` (G, M) for grid centres ``cx, cy`` (G,) and pixel centres ``points`` (M, 2)."""
    dx = points[None, :, 0] - cx[:, None]
    dy = points[None, :, 1] - cy[:, None]
    m = np.maximum(np.abs(dx), np.abs(dy))
    d2 = dx * dx + dy * dy
    d = np.sqrt(d2)
    m2 = np.maximum(m * m, 1e-24)
    # ρ ≈ d + ℓ²/(24 max(d, 1/2)) with ℓ² = d²/m² (ℓ = 1 at d = 0)
    rho = d + np.where(d2 > 1e-24, d2 / m2, 1.0) / (24.0 * np.maximum(d, 0.5))
    np.maximum(rho, _R_MIN, out=rho)
    if exact:
        ell = np.where(d2 > 1e-24, d / np.sqrt(m2), 1.0)
        px, py = np.broadcast_arrays(points[None, :, 0], points[None, :, 1], rho)[:2]
        gx, gy = np.broadcast_arrays(cx[:, None], cy[:, None], rho)[:2]
        for _ in range(iterations):
            cov = pixel_coverage(px, py, gx, gy, rho)
            rho = np.maximum(rho - (cov - 0.5) / ell, _R_MIN)
        # where the chord is a poor derivative (circle centre near or in the pixel), Newton
        # steps with the numerical derivative of the coverage
        for _ in range(6):
            cov = pixel_coverage(px, py, gx, gy, rho)
            todo = np.abs(cov - 0.5) > 1e-9
            if not todo.any():
                break
            a, b, r = px[todo], py[todo], rho[todo]
            u, v = gx[todo], gy[todo]
            h = 1e-5
            slope = (pixel_coverage(a, b, u, v, r + h) - pixel_coverage(a, b, u, v, r - h)) / (2 * h)
            rho[todo] = np.maximum(r - (cov[todo] - 0.5) / np.maximum(slope, 1e-3), _R_MIN)
    return rho


def _limits(inner, outer, cx, cy, *, exact: bool, tol: float = 0.08):
    """``r_lo, r_hi`` (G,) at grid centres; exact only for the pixels that may bind."""
    lo = _half_radius(inner, cx, cy, exact=False)
    hi = _half_radius(outer, cx, cy, exact=False)
    r_lo, r_hi = lo.max(axis=1), hi.min(axis=1)
    if not exact:
        return r_lo, r_hi
    near = r_hi - r_lo > -2 * tol
    if not near.any():
        return r_lo, r_hi
    bind_in = (lo[near] >= r_lo[near, None] - tol).any(axis=0)
    bind_out = (hi[near] <= r_hi[near, None] + tol).any(axis=0)
    r_lo = np.maximum(r_lo - tol, _half_radius(inner[bind_in], cx, cy, exact=True).max(axis=1))
    r_hi = np.minimum(r_hi + tol, _half_radius(outer[bind_out], cx, cy, exact=True).min(axis=1))
    return r_lo, r_hi


def _extent(inner, outer, centre, *, exact: bool, reach: float = 2.0, steps: int = 11):
    """Largest distance from ``centre`` along 16 rays at which ``L > 0`` (bisection)."""
    lo = np.zeros(len(_RAYS))
    hi = np.full(len(_RAYS), reach)
    for _ in range(steps):
        t = 0.5 * (lo + hi)
        cx = centre[0] + t * _RAYS.real
        cy = centre[1] + t * _RAYS.imag
        r_lo, r_hi = _limits(inner, outer, cx, cy, exact=exact)
        ok = r_hi > r_lo
        lo = np.where(ok, t, lo)
        hi = np.where(ok, hi, t)
    return float(hi.max())


def _may_bind(inner, outer, centre, reach, margin=0.5):
    """The pixels whose ``ρ`` can be extreme anywhere within ``reach`` of ``centre``.

    ``ρ_p`` changes by at most ``reach`` plus the change of the curvature term (< 0.17 px,
    and the exact rule differs from the first-order one by < 0.07 px) between ``centre``
    and such a point, so a pixel more than ``2 reach + margin`` from the extreme at
    ``centre`` never binds there."""
    c = centre[None]
    lo = _half_radius(inner, c[:, 0], c[:, 1], exact=False)[0]
    hi = _half_radius(outer, c[:, 0], c[:, 1], exact=False)[0]
    return (
        inner[lo >= lo.max() - 2 * reach - margin],
        outer[hi <= hi.min() + 2 * reach + margin],
    )


def _most_feasible(inner, outer, centre, *, exact: bool, levels: int = 8):
    """``centre`` if feasible, else the maximiser of ``r_hi − r_lo`` nearby if that is
    positive (shrinking 7 × 7 grid search), else None."""
    r_lo, r_hi = _limits(inner, outer, centre[:1], centre[1:], exact=exact)
    if r_hi[0] > r_lo[0]:
        return centre
    t = np.linspace(-1.0, 1.0, 7)
    ox, oy = np.repeat(t, 7), np.tile(t, 7)
    h = 0.3
    for _ in range(levels):
        cx, cy = centre[0] + h * ox, centre[1] + h * oy
        r_lo, r_hi = _limits(inner, outer, cx, cy, exact=exact)
        best = int(np.argmax(r_hi - r_lo))
        centre = np.array([cx[best], cy[best]])
        if r_hi[best] > r_lo[best]:
            return centre
        h *= 0.4
    return None


def feasible_mean(inner, outer, centre_in, *, grid: int = 24, exact: bool = False):
    """Mean centre and radius of the disks that rasterise to one blob.

    Parameters
    ----------
    inner : (P, 2) float64
        Centres of the blob's inner boundary pixels (must be covered by more than half).
    outer : (Q, 2) float64
        Centres of its outer boundary pixels (covered by at most half).
    centre_in : (2,) float64
        A point of the feasible set or near it (the ring-fit centre); when it is not
        feasible, the most feasible point within 0.3 px is searched first.
    grid : int
        Integration grid points per axis.
    exact : bool
        Exact coverage rule (True) or the first-order curvature correction only.

    Returns
    -------
    mean : (2,) float64
        Mean feasible centre, NaN if the feasible set is empty.
    radius : float
        Mean feasible radius.
    std : float
        RMS per-axis standard deviation of the feasible centres.
    """
    centre = _most_feasible(inner, outer, np.asarray(centre_in, dtype=np.float64), exact=exact)
    if centre is None:
        if not exact:  # the first-order rule may miss a tiny feasible set
            return feasible_mean(inner, outer, centre_in, grid=grid, exact=True)
        return np.full(2, np.nan), np.nan, np.nan
    reach = _extent(inner, outer, centre, exact=False)
    if reach < 1e-3:
        reach = _extent(inner, outer, centre, exact=True)
    half = 1.15 * reach + 0.01
    inner, outer = _may_bind(inner, outer, centre, np.sqrt(2.0) * half)
    t = (np.arange(grid) - 0.5 * (grid - 1)) * (2.0 * half / grid)
    cx = np.repeat(centre[0] + t, grid)
    cy = np.tile(centre[1] + t, grid)
    r_lo, r_hi = _limits(inner, outer, cx, cy, exact=exact)
    w = np.maximum(r_hi - r_lo, 0.0)
    total = w.sum()
    if not total > 0:
        if not exact:
            return feasible_mean(inner, outer, centre_in, grid=grid, exact=True)
        return np.full(2, np.nan), np.nan, np.nan
    mx = (w @ cx) / total
    my = (w @ cy) / total
    radius = (w @ (0.5 * (r_lo + r_hi))) / total
    var = (w @ ((cx - mx) ** 2 + (cy - my) ** 2)) / (2.0 * total)
    return np.array([mx, my]), float(radius), float(np.sqrt(var))


def bewri(ctx):
    """BEWRI centre estimate of every blob (per-blob loop; see the module docstring).

    Options
    -------
    grid : int, default 24
        Integration grid points per axis (>= 4).
    exact : bool, default False
        Use the exact half-coverage rule; False: the first-order curvature correction.

    Returns
    -------
    xy : (B, 2) float64
    quality : dict
        ``fit_radius`` (mean feasible radius), ``posterior_std`` (RMS per-axis std of the
        feasible centres), ``infeasible`` (bool: empty feasible set; then the centroid,
        ``fit_radius = sqrt(area/π)`` and ``posterior_std`` NaN).
    """
    opts = _options(ctx, {"grid": 24, "exact": False}, "bewri")
    grid = opts["grid"]
    if not isinstance(grid, (int, np.integer)) or grid < 4:
        raise InputError(f"bewri option grid must be an integer >= 4; got {grid!r}")
    exact = bool(opts["exact"])
    base, _ = centroid(ctx)
    n = ctx.n_blobs
    bp = boundary_pixels(ctx.segments)
    start, _, _ = ring_search(bp, base)
    xy = base.copy()
    radius = np.sqrt(ctx.segments.blob_areas() / np.pi)
    std = np.full(n, np.nan)
    infeasible = np.ones(n, dtype=bool)
    for k in range(n):
        if not np.isfinite(start[k, 0]):
            continue
        inner = bp.inner[bp.inner_ptr[k] : bp.inner_ptr[k + 1]]
        outer = bp.outer[bp.outer_ptr[k] : bp.outer_ptr[k + 1]]
        mean, r, s = feasible_mean(inner, outer, start[k], grid=grid, exact=exact)
        if np.isfinite(mean[0]):
            xy[k], radius[k], std[k], infeasible[k] = mean, r, s, False
    return xy, {"fit_radius": radius, "posterior_std": std, "infeasible": infeasible}
