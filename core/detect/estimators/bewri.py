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
:func:`core.detect.estimators.coverage.pixel_coverage` (derivative: the chord ``ℓ``, then
the numerical derivative where that converges slowly; to |coverage − 1/2| < 1e-9), for the
pixels that can bind somewhere on the grid (within 0.08 px of the extreme), which makes the
feasible set that of the exact comparator rule. The default is the first-order rule: on
the wide draw of the tests both give the same centres to a few 1e-4 px, and the exact rule
costs 5-8 times as much (the first-order search and integration run compiled where numba
is installed, :func:`core.detect.kernels.feasible.first_order_mean`, some 120 µs a marker
image of radius 4.5 px; the exact rule in numpy).

Radius prior
------------
Without radius information (the default) every radius is equally likely. With
``radius_range=(lo, hi)`` the prior is uniform on ``[lo, hi]``: ``L(c)`` becomes
``max(0, min(r_hi, hi) − max(r_lo, lo))``, which matters for the blobs whose feasible radii
straddle an end of the range (up to 0.07 px on one centre). When the images' radii are
drawn uniformly from that range, the mean is the exact posterior mean, the best any
estimator can do from the binary image (checked against a brute-force posterior in the
tests): the binary limit.

Integration
-----------
``S`` is small (a few hundredths to tenths of a pixel across). Its extent is found along
16 rays from the ring-fit centre (:func:`~core.detect.estimators.binary.ring_search`, where
``L`` is largest): bracketed at the distances ``2 / 2**k`` px, then bisected; then ``L`` is
integrated by the midpoint rule on a ``grid × grid`` square grid centred on that point.
The grid is symmetric about its centre, so a blob with the symmetries of the pixel grid (a
disk centred on a pixel centre or corner) gets that centre to rounding error. When no grid
point is feasible (``S`` empty: touching, merged, distorted or partly hidden markers) the
blob is flagged ``infeasible`` and its centroid is returned.

Cost
----
A blob no disk can rasterise to is recognised before any search: the ring-fit margin
``g(c) = min_out |q − c| − max_in |p − c|`` bounds ``r_hi(c) − r_lo(c) ≤ g(c) + 1/√2`` (a
disk that does not reach a pixel's centre covers at most half of it, one of radius
``d + 1/√2`` all of it, and both rules lie between), ``g`` changes by at most twice the
distance moved, and every centre the search of the feasible set tries lies within
``1/√2`` px of the ring-fit centre, so a blob whose margin there is below
:data:`HOPELESS_MARGIN` is infeasible under either rule and any radius prior: it gets its
centroid at once (on a frame of lamps and halos, 84 of 3 792 blobs). Where the compiled
first-order search finds no feasible centre, a finer certificate
(:func:`_certainly_infeasible`: ``d <= ρ <= sqrt(d² + 1/2)`` for both rules, checked cell
by cell over the search region) spares most of the exact rule's search, which costs some
10 ms a blob. Blobs of the same shape (the same inner and outer boundary pixels and ring
centre up to a shift by whole pixels) have the same feasible set shifted, so each shape
is integrated once per frame and its result shifted to the others (to rounding: 1e-13 px);
frames of noise or speckles are mostly blobs of a few shapes (5 000 speckles: 92). The
searches share the frame's budget (:mod:`.budget`, ``fit_budget``: a unit a boundary pixel
searched compiled, some 2 µs, 256 by the array code; by default 0.003 a pixel: 5 760 on
a 1600 × 1200 frame, some 90 marker images of radius 4.5, 920 on a VGA frame, some 14; at
least 512 whatever the frame's size, a small frame's 8 marker images, some 1 ms; less 2.5 a
blob, and at least 0.0005 a pixel), largest shapes first; where it runs out the rest keep
their centroids, ``fitted`` False (``exact``: no budget). The blobs the budget cannot reach
(each search costs at least two boundary pixels a row and a column of its box) are not
looked at, not even for their boundary pixels: on a VGA frame of 800 speckles that was
the search's front end, 0.8 of an OpenCV pass.

Limits
------
For a blob touching the image edge the pixels beyond it are unobserved, so the feasible
set is unbounded (larger disks further out fit too); the mean is then taken over the part
within about 2.3 px of the ring-fit centre and is biased (the caller's ``border`` flag
marks these blobs; ``radius_range`` bounds the set). The mean is optimal for the prior it
assumes: for radii drawn uniformly in 2.5–3.5, 4.5–5.5 and 9.5–10.5 px it reaches 0.82,
0.65 and 0.545 × the centroid's error (0.815, 0.645, 0.54 with the range as prior, the
binary limit); for one known fixed radius a mean over that radius alone would do better
(0.71 × centroid at radius 3, against 0.81 without the radius), and at radius 1.5 the
estimate does not beat the centroid (0.135 against 0.133 px).
"""

from __future__ import annotations

import numpy as np

from ... import jit
from ...errors import InputError
from ..kernels.feasible import first_order_mean
from .binary import _options, centroid, ring_search, shape_representatives
from .boundary import boundary_pixels
from .budget import frame_budget
from .coverage import pixel_coverage

__all__ = ["FIT_BUDGET", "HOPELESS_MARGIN", "bewri", "feasible_mean"]

_R_MIN = np.sqrt(0.5 / np.pi)  # the smallest radius that covers half a pixel: πr² = 1/2
_RAYS = np.exp(1j * np.pi * np.arange(16) / 8)
_RAY_XY = np.column_stack([_RAYS.real, _RAYS.imag])
_NO_PRIOR = (0.0, np.inf)  # no radius information: every radius a disk can have
#: the bracketing distances of :func:`_extent`: 2 px down to 2 / 2**11 px
_STEPS = 2.0 * 0.5 ** np.arange(12)
#: ring-fit margin (px) below which no disk rasterises to the blob: the bound of the module
#: docstring's Cost section is 2.13 px; 2.5 leaves room for the exact rule's rounding
HOPELESS_MARGIN = -2.5
#: Default ``fit_budget``: boundary pixels searched per pixel of the frame (see Cost).
FIT_BUDGET = 0.003
#: Search units of a frame whatever its size (some 8 marker images of radius 4.5: a
#: constant of the frame's cost, some 1 ms, which a frame of fewer than 170 000 pixels adds
#: to its share of 3 OpenCV passes), less :data:`BLOB_UNITS` a blob (the front end's 5 µs,
#: at 2 µs a unit), and at least per pixel (960, some 15 marker images, at 1600 × 1200); an
#: array-code boundary pixel costs 256
MIN_SEARCH_UNITS, LEAST_SEARCH_RATE, BLOB_UNITS, ARRAY_SEARCH_COST = 512, 5e-4, 2.5, 256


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


def _rho(dx, dy):
    """First-order ``ρ`` of one pixel at offset ``(dx, dy)`` from the centre, as
    :func:`_half_radius` computes it (compiled)."""
    m = max(abs(dx), abs(dy))
    d2 = dx * dx + dy * dy
    d = np.sqrt(d2)
    ell2 = d2 / max(m * m, 1e-24) if d2 > 1e-24 else 1.0
    return max(d + ell2 / (24.0 * max(d, 0.5)), _R_MIN)


def _first_order_limits(inner, outer, cx, cy, lo, hi):
    """``r_lo, r_hi`` (G,) of :func:`_limits` with the first-order rule, compiled: the
    extremes without the (G, M) arrays."""
    g = cx.shape[0]
    r_lo = np.empty(g)
    r_hi = np.empty(g)
    for i in range(g):
        top = -np.inf
        for p in range(inner.shape[0]):
            top = max(top, _rho(inner[p, 0] - cx[i], inner[p, 1] - cy[i]))
        bottom = np.inf
        for q in range(outer.shape[0]):
            bottom = min(bottom, _rho(outer[q, 0] - cx[i], outer[q, 1] - cy[i]))
        r_lo[i] = max(top, lo)
        r_hi[i] = min(bottom, hi)
    return r_lo, r_hi


def _certainly_infeasible(inner, outer, x0, y0, reach=0.5, cells=21):
    """Whether no disk of either rule rasterises to the blob with its centre within
    ``reach`` (per axis) of ``(x0, y0)``: the region every centre :func:`_most_feasible`
    tries lies in (compiled).

    A pixel at distance ``d`` from the centre is covered by more than half only by disks
    of radius above ``d`` (the disk must reach past the line through the pixel's centre)
    and is covered by half at least by one of radius ``sqrt(d² + 1/2)`` (which holds the
    half of the pixel on the centre's side of that line: its points ``x`` have
    ``|x − c|² <= 1/2 + d²``); the first-order ``ρ`` lies between too. So ``r_hi − r_lo <=
    sqrt(near² + 1/2) − far`` (nearest outer and farthest inner pixel centres). On a
    ``cells × cells`` grid of cell centres over the region, distances move by the cell's
    half-diagonal ``e`` at most within a cell, so a cell with ``sqrt((near + e)² + 1/2) −
    far + e < 0`` holds no feasible centre."""
    step = 2.0 * reach / cells
    e = 0.5 * step * np.sqrt(2.0)
    for i in range(cells):
        for j in range(cells):
            x = x0 - reach + (i + 0.5) * step
            y = y0 - reach + (j + 0.5) * step
            far = 0.0
            for p in range(inner.shape[0]):
                far = max(far, (inner[p, 0] - x) ** 2 + (inner[p, 1] - y) ** 2)
            near = np.inf
            for q in range(outer.shape[0]):
                near = min(near, (outer[q, 0] - x) ** 2 + (outer[q, 1] - y) ** 2)
            if np.sqrt((np.sqrt(near) + e) ** 2 + 0.5) - np.sqrt(far) + e >= 0.0:
                return False
    return True


jit.compile_kernels(globals(), ["_rho", "_first_order_limits", "_certainly_infeasible"])


def _limits(inner, outer, cx, cy, *, exact: bool, prior=_NO_PRIOR, tol: float = 0.08,
            compiled: bool = jit.AVAILABLE):
    """``r_lo, r_hi`` (G,) at grid centres, within the radius prior ``(lo, hi)``; exact
    only for the pixels that may bind. The first-order rule runs compiled where numba is
    installed (``compiled``), else on (G, M) arrays."""
    if compiled and not exact:
        return _first_order_limits(inner, outer, cx, cy, float(prior[0]), float(prior[1]))
    lo = _half_radius(inner, cx, cy, exact=False)
    hi = _half_radius(outer, cx, cy, exact=False)
    r_lo, r_hi = lo.max(axis=1), hi.min(axis=1)
    if exact:
        near = r_hi - r_lo > -2 * tol
        if near.any():
            bind_in = (lo[near] >= r_lo[near, None] - tol).any(axis=0)
            bind_out = (hi[near] <= r_hi[near, None] + tol).any(axis=0)
            exact_in = _half_radius(inner[bind_in], cx, cy, exact=True).max(axis=1)
            exact_out = _half_radius(outer[bind_out], cx, cy, exact=True).min(axis=1)
            r_lo = np.maximum(r_lo - tol, exact_in)
            r_hi = np.minimum(r_hi + tol, exact_out)
    return np.maximum(r_lo, prior[0]), np.minimum(r_hi, prior[1])


def _extent(inner, outer, centre, *, exact: bool, prior=_NO_PRIOR, steps: int = 6):
    """Largest distance from ``centre`` along 16 rays at which ``L > 0``.

    Each ray is bracketed first, at the distances ``2 / 2**k`` (k = 0 … 11) at once: the
    feasible part of a ray from a feasible point is an interval ``[0, T)`` and ``T`` lies
    between the largest feasible distance and the one above it. ``steps`` bisections then
    refine the bracket, with only the pixels that can bind within it (:func:`_may_bind`).
    Returns the largest upper end: at most ``2**-steps`` of the bracket above ``T``, and
    ``2 / 2**11`` when even that distance is infeasible on every ray."""
    t = _STEPS[None, :]
    cx = (centre[0] + t * _RAYS.real[:, None]).ravel()
    cy = (centre[1] + t * _RAYS.imag[:, None]).ravel()
    r_lo, r_hi = _limits(inner, outer, cx, cy, exact=exact, prior=prior)
    ok = (r_hi > r_lo).reshape(len(_RAYS), len(_STEPS))
    # first feasible step along each ray (len(_STEPS) if none)
    k = np.where(ok.any(axis=1), ok.argmax(axis=1), len(_STEPS))
    hi = np.where(k > 0, 2.0 * 0.5 ** (k - 1.0), _STEPS[0])
    lo = np.where(k < len(_STEPS), 0.5 * hi, 0.0)
    hi = np.where(k == len(_STEPS), _STEPS[-1], hi)
    inner, outer = _may_bind(inner, outer, centre, float(hi.max()))
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        cx = centre[0] + mid * _RAYS.real
        cy = centre[1] + mid * _RAYS.imag
        r_lo, r_hi = _limits(inner, outer, cx, cy, exact=exact, prior=prior)
        feasible = r_hi > r_lo
        lo = np.where(feasible, mid, lo)
        hi = np.where(feasible, hi, mid)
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


def _most_feasible(inner, outer, centre, *, exact: bool, prior=_NO_PRIOR, levels: int = 8):
    """``centre`` if feasible, else the maximiser of ``r_hi − r_lo`` nearby if that is
    positive (shrinking 7 × 7 grid search), else None."""
    r_lo, r_hi = _limits(inner, outer, centre[:1], centre[1:], exact=exact, prior=prior)
    if r_hi[0] > r_lo[0]:
        return centre
    t = np.linspace(-1.0, 1.0, 7)
    ox, oy = np.repeat(t, 7), np.tile(t, 7)
    h = 0.3
    for _ in range(levels):
        cx, cy = centre[0] + h * ox, centre[1] + h * oy
        r_lo, r_hi = _limits(inner, outer, cx, cy, exact=exact, prior=prior)
        best = int(np.argmax(r_hi - r_lo))
        centre = np.array([cx[best], cy[best]])
        if r_hi[best] > r_lo[best]:
            return centre
        h *= 0.4
    return None


def feasible_mean(inner, outer, centre_in, *, grid: int = 24, exact: bool = False,
                  radius_range=None):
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
    radius_range : (float, float) or None
        The radius prior: uniform on ``[lo, hi]`` px (None: on every radius).

    Returns
    -------
    mean : (2,) float64
        Mean feasible centre, NaN if the feasible set is empty.
    radius : float
        Mean feasible radius.
    std : float
        RMS per-axis standard deviation of the feasible centres.
    """
    prior = _NO_PRIOR if radius_range is None else tuple(map(float, radius_range))
    centre_in = np.asarray(centre_in, dtype=np.float64)
    centre = _most_feasible(inner, outer, centre_in, exact=exact, prior=prior)
    if centre is None:
        if not exact:  # the first-order rule may miss a tiny feasible set
            return feasible_mean(inner, outer, centre_in, grid=grid, exact=True,
                                 radius_range=radius_range)
        return np.full(2, np.nan), np.nan, np.nan
    reach = _extent(inner, outer, centre, exact=False, prior=prior)
    if reach < 1e-3:
        reach = _extent(inner, outer, centre, exact=True, prior=prior)
    half = 1.15 * reach + 0.01
    inner, outer = _may_bind(inner, outer, centre, np.sqrt(2.0) * half)
    t = (np.arange(grid) - 0.5 * (grid - 1)) * (2.0 * half / grid)
    cx = np.repeat(centre[0] + t, grid)
    cy = np.tile(centre[1] + t, grid)
    r_lo, r_hi = _limits(inner, outer, cx, cy, exact=exact, prior=prior)
    w = np.maximum(r_hi - r_lo, 0.0)
    total = w.sum()
    if not total > 0:
        if not exact:
            return feasible_mean(inner, outer, centre_in, grid=grid, exact=True,
                                 radius_range=radius_range)
        return np.full(2, np.nan), np.nan, np.nan
    mx = (w @ cx) / total
    my = (w @ cy) / total
    radius = (w @ (0.5 * (r_lo + r_hi))) / total
    var = (w @ ((cx - mx) ** 2 + (cy - my) ** 2)) / (2.0 * total)
    return np.array([mx, my]), float(radius), float(np.sqrt(var))


def _radius_range(value):
    """The ``radius_range`` option checked: None or ``(lo, hi)`` with ``0 <= lo < hi``
    (``hi`` may be infinite: a lower bound only)."""
    if value is None:
        return None
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        lo = hi = np.nan
    if not (np.isfinite(lo) and 0.0 <= lo < hi):
        raise InputError(
            f"bewri option radius_range must be (lo, hi) px with 0 <= lo < hi; got {value!r}"
        )
    return lo, hi


def _blob_mean(inner, outer, start, grid, exact, prior, budget):
    """:func:`feasible_mean` of one blob within the radius prior, else without it:
    ``(mean, radius, std, outside_prior)``, or None where the budget ran out."""
    found = _shape_mean(inner, outer, start, grid, exact, prior, budget)
    if found is not None and prior is not None and not np.isfinite(found[0][0]):
        found = _shape_mean(inner, outer, start, grid, exact, None, budget)
        return None if found is None else (*found, bool(np.isfinite(found[0][0])))
    return None if found is None else (*found, False)


def _shape_mean(inner, outer, start, grid, exact, prior, budget):
    """:func:`feasible_mean`, by the compiled first-order code where it applies (numba, the
    first-order rule, a feasible set it finds); None where the ``budget`` is spent."""
    size = len(inner) + len(outer)
    if jit.AVAILABLE and not exact and budget.take(size):
        out = np.empty(4)
        lo, hi = _NO_PRIOR if prior is None else prior
        if first_order_mean(inner, outer, float(start[0]), float(start[1]), int(grid),
                            _R_MIN, float(lo), float(hi), _RAY_XY, _STEPS, out):
            return out[:2].copy(), float(out[2]), float(out[3])
    elif jit.AVAILABLE and not exact:  # the budget is spent
        return None
    if jit.AVAILABLE and _certainly_infeasible(inner, outer, float(start[0]), float(start[1])):
        return np.full(2, np.nan), np.nan, np.nan
    if not budget.take(ARRAY_SEARCH_COST * size):
        return None
    return feasible_mean(inner, outer, start, grid=grid, exact=exact, radius_range=prior)


def _within_reach(seg, radius, units):
    """``(B,)`` bool: the blobs the search can reach with ``units`` in the order of
    :func:`_search` (largest first). Each blob a search takes costs at least its inner
    and outer boundary pixels, two a column and two a row of its box at least (one for a
    blob at the image edge, whose pixels beyond are unobserved); the blobs past the point
    where those alone exceed the budget are not looked at (their boundary pixels are not
    even listed: on a frame of thousands of speckles most of the search's front end)."""
    n = len(radius)
    if not np.isfinite(units) or n == 0:
        return np.ones(n, dtype=bool)
    box = seg.blob_bboxes()
    least = 2 * np.maximum(box[:, 2] - box[:, 0], box[:, 3] - box[:, 1]) + 2
    least = np.where(seg.touches_border(), 1, least)
    order = np.argsort(-radius, kind="stable")
    reach = int(np.searchsorted(np.cumsum(least[order]), units, side="right")) + 1
    within = np.zeros(n, dtype=bool)
    within[order[:reach]] = True
    return within


def _search(seg, base, radius, grid, exact, prior, budget):
    """The BEWRI search of the blobs of ``seg`` (their centroids ``base`` (B, 2) and area
    radii ``radius`` (B,)): ``(xy, radius, std, infeasible, outside_prior, undecided)``,
    each (B, ...), the budget spent largest shape first (see :func:`bewri`)."""
    n = seg.n_blobs
    bp = boundary_pixels(seg)
    start, r_in, r_out = ring_search(bp, base)
    xy = base.copy()
    radius = radius.copy()
    std = np.full(n, np.nan)
    infeasible = np.ones(n, dtype=bool)
    outside = np.zeros(n, dtype=bool)
    hopeless = ~(r_out - r_in >= HOPELESS_MARGIN)  # NaN too: no inner or outer pixels
    rep, origin = shape_representatives(bp, start)
    first = rep == np.arange(n)
    searched = np.flatnonzero(first & ~hopeless)
    undecided = np.zeros(n, dtype=bool)
    order = searched[np.argsort(-radius[searched], kind="stable")]  # marker images first
    for i, k in enumerate(order):
        inner = bp.inner[bp.inner_ptr[k] : bp.inner_ptr[k + 1]]
        outer = bp.outer[bp.outer_ptr[k] : bp.outer_ptr[k + 1]]
        found = _blob_mean(inner, outer, start[k], grid, exact, prior, budget)
        if found is None:  # the budget is spent: this blob and the smaller ones undecided
            undecided[order[i:]] = True
            break
        mean, r, s, off_prior = found
        if np.isfinite(mean[0]):
            xy[k], radius[k], std[k], infeasible[k], outside[k] = mean, r, s, False, off_prior
    undecided = undecided[rep]
    infeasible[undecided] = False
    copies = np.flatnonzero(~first & ~infeasible[rep] & ~undecided)  # others: centroids
    of = rep[copies]
    xy[copies] = xy[of] - origin[of] + origin[copies]
    radius[copies], std[copies], outside[copies] = radius[of], std[of], outside[of]
    infeasible[copies] = False
    return xy, radius, std, infeasible, outside, undecided


def bewri(ctx):
    """BEWRI centre estimate of every blob (per-blob loop; see the module docstring).

    Options
    -------
    grid : int, default 24
        Integration grid points per axis (>= 4).
    exact : bool, default False
        Use the exact half-coverage rule; False: the first-order curvature correction.
    radius_range : (float, float) or None, default None
        Prior range of the marker image radius, px: the feasible set is cut to
        ``lo <= r <= hi`` (uniform prior there). None: no radius information. A blob no
        disk of that range rasterises to, but a disk of another radius does, gets the
        mean without the prior (``outside_prior`` True).
    fit_budget : float, default FIT_BUDGET (inf with ``exact``)
        Boundary pixels searched a frame pixel (Cost); a value given is used as it is.

    Returns
    -------
    xy : (B, 2) float64
    quality : dict
        ``fit_radius`` (mean feasible radius), ``posterior_std`` (RMS per-axis std of the
        feasible centres), ``infeasible`` (bool: empty feasible set; then the centroid,
        ``fit_radius = sqrt(area/π)`` and ``posterior_std`` NaN), ``fitted`` (bool: False
        where the budget ran out or could not reach: the centroid, neither feasible nor
        infeasible); with
        ``radius_range`` also ``outside_prior`` (bool).
    """
    opts = _options(ctx, {"grid": 24, "exact": False, "radius_range": None,
                          "fit_budget": None}, "bewri")
    grid = opts["grid"]
    if not isinstance(grid, (int, np.integer)) or grid < 4:
        raise InputError(f"bewri option grid must be an integer >= 4; got {grid!r}")
    exact = bool(opts["exact"])
    prior = _radius_range(opts["radius_range"])
    n = ctx.n_blobs
    size = ctx.image.data.size
    budget = frame_budget(opts["fit_budget"], size, blobs=n, per_blob=BLOB_UNITS, default=np.inf
                          if exact else FIT_BUDGET, floor=MIN_SEARCH_UNITS, least=LEAST_SEARCH_RATE
                          * size, method="bewri", unit="boundary pixels searched")
    base, _ = centroid(ctx)
    radius = np.sqrt(ctx.segments.blob_areas() / np.pi)
    xy = base.copy()
    std = np.full(n, np.nan)
    infeasible = np.zeros(n, dtype=bool)
    outside = np.zeros(n, dtype=bool)
    undecided = ~_within_reach(ctx.segments, radius, budget.left)
    examined = np.flatnonzero(~undecided)
    seg = ctx.segments if len(examined) == n else ctx.segments.select(~undecided)
    found = _search(seg, base[examined], radius[examined], grid, exact, prior, budget)
    xy[examined], radius[examined], std[examined], infeasible[examined], \
        outside[examined], undecided[examined] = found
    quality = {"fit_radius": radius, "posterior_std": std, "infeasible": infeasible,
               "fitted": ~undecided}
    if prior is not None:
        quality["outside_prior"] = outside
    return xy, quality
