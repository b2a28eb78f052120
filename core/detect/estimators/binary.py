"""Centre estimators for binary (above-threshold) marker images (paper section 2.2).

They see only the comparator's run-length segments ``(Y, X2, dX)`` of each blob.

``centroid``
    the geometric centroid, equation (1);
``circle_fit`` (``circle``)
    Kåsa's linear least-squares circle through the pixel-edge points at the ends of the
    runs (the real-time variant of the circle fit of ref. 15);
``ring_fit`` (``ring``)
    the circle that fits best between the centres of the inner and of the outer boundary
    pixels (minimax: the largest margin), whose violation measures distortion (ref. 16);
``bewri`` (:mod:`core.detect.estimators.bewri`, built on :func:`ring_search`)
    Best Estimate Without Radius Information: the mean of all disks that rasterise to the
    observed blob (refs. 15, 16).

Rasterisation model
-------------------
``ring`` and ``bewri`` invert the forward model of :mod:`.coverage`: a pixel is above
threshold iff the disk covers more than half of it (the comparator at half the plateau,
fill factor 1, no blur). To first order that is "the pixel centre lies inside the circle",
so the circle must pass between the centres of the inner boundary pixels (inside) and of
the outer boundary pixels (outside); ``bewri`` also applies the exact coverage rule.

Quality keys (besides the caller's ``area``, ``radius``, ``border``)
---------------------------------------------------------------------
``fit_radius``
    the method's radius estimate (px) — ``circle``, ``ring``, ``bewri``;
``distortion``
    px: RMS radial residual of the edge points (``circle``); the amount by which no circle
    fits between inner and outer boundary pixel centres, ``max(0, −ring_width)``
    (``ring``); 0 for a disk image in the noise-free model;
``ring_width``
    px, ``ring``: the largest margin ``min_out |q − c| − max_in |p − c|``; negative when
    the blob is not a digitised disk;
``circularity``
    ``ring``: ``min(1, min_out |q − c| / max_in |p − c|)`` at the fitted centre: 1 for
    any digitised disk, about b/a for an ellipse, about 0.5 for a half disk;
``posterior_std``
    px, ``bewri``: RMS per-axis standard deviation of the centre over the feasible set;
``infeasible``
    bool, ``bewri``: no disk rasterises to this blob (touching or distorted markers);
    its centre is then the ``centroid`` and ``fit_radius`` ``sqrt(area/π)``;
``outside_prior``
    bool, ``bewri`` with its ``radius_range`` option: only disks outside that radius range
    rasterise to this blob (their mean is returned).
"""

from __future__ import annotations

import numpy as np

from ... import jit
from ...errors import InputError
from .boundary import boundary_pixels, edge_points

__all__ = ["centroid", "circle_fit", "ring_fit", "ring_search", "shape_representatives"]


def _options(ctx, defaults: dict, method: str) -> dict:
    """``defaults`` updated from ``ctx.options``; unknown names raise InputError."""
    unknown = sorted(set(ctx.options) - set(defaults))
    if unknown:
        allowed = ", ".join(defaults) if defaults else "none"
        raise InputError(
            f"unknown option(s) {', '.join(unknown)} for method {method!r}; "
            f"its options are: {allowed}"
        )
    return {**defaults, **ctx.options}


def centroid(ctx):
    """1-bit geometric centroid, equation (1) of the paper.

    ``X0 = Σ (X2_i − dX_i/2) dX_i / Σ dX_i`` and ``Y0 = Σ Y_i dX_i / Σ dX_i`` over the
    blob's segments, with the mid-segment in pixel-centre coordinates
    ``(X1 + X2)/2 = X2 + 1/2 − dX/2`` (see :mod:`core.detect.segments`).

    Returns
    -------
    xy : (B, 2) float64
    quality : dict
        Empty: the common figures (area, radius) are added by the caller.
    """
    seg = ctx.segments
    n = seg.n_blobs
    w = seg.dx.astype(np.float64)
    xm = seg.x2 + 0.5 - 0.5 * w
    area = np.bincount(seg.blob, weights=w, minlength=n)
    x0 = np.bincount(seg.blob, weights=xm * w, minlength=n) / area
    y0 = np.bincount(seg.blob, weights=seg.y * w, minlength=n) / area
    return np.column_stack([x0, y0]), {}


def circle_fit(ctx):
    """Linear least-squares (Kåsa) circle fit to the blob's pixel-edge points.

    The boundary points are the ends of the runs at pixel edges, ``(X1 − 1/2, Y)`` and
    ``(X2 + 1/2, Y)`` for the horizontal runs (equation (1)'s convention) and
    ``(X, Y1 − 1/2)``, ``(X, Y2 + 1/2)`` for the vertical runs of the blob
    (:func:`~core.detect.estimators.boundary.edge_points`). Under the half-coverage rule a run
    ends at the last pixel whose centre is inside the circle, so the circle crosses the
    row between ``X2`` and ``X2 + 1``: the pixel edge ``X2 + 1/2`` is the unbiased guess,
    whereas boundary pixel centres sit half a pixel inside (their radius is biased by
    −1/2 px and their centre error is larger in the simulation). Vertical runs give the
    top and bottom of the blob the same weight as its sides; without them the fit would
    see the rows' ends only.

    Kåsa's fit minimises ``Σ (x² + y² + D x + E y + F)²`` (linear in ``D, E, F``); the
    centre is ``(−D/2, −E/2)`` and ``r² = (D² + E²)/4 − F``. The normal-equation sums are
    accumulated per blob with ``np.bincount`` (in coordinates relative to the blob's
    centroid, for conditioning) and the ``B`` 3 × 3 systems solved at once.

    Options
    -------
    columns : bool, default True
        Use the vertical runs' ends too (False: the rows' only, as the hardware sees them).

    Returns
    -------
    xy : (B, 2) float64
        Circle centres; the centroid for blobs with too few points to fit (e.g. a one-row
        blob without ``columns``).
    quality : dict
        ``fit_radius`` (B,), ``distortion`` (B,): RMS radial residual of the edge points.
    """
    opts = _options(ctx, {"columns": True}, "circle")
    seg = ctx.segments
    n = seg.n_blobs
    base, _ = centroid(ctx)
    pts, b = edge_points(seg, columns=bool(opts["columns"]))
    u = pts[:, 0] - base[b, 0]
    v = pts[:, 1] - base[b, 1]
    z = u * u + v * v

    def s(w):
        return np.bincount(b, weights=w, minlength=n)

    count = np.bincount(b, minlength=n).astype(np.float64)
    su, sv, suu, svv, suv = s(u), s(v), s(u * u), s(v * v), s(u * v)
    a = np.empty((n, 3, 3))
    a[:, 0] = np.column_stack([suu, suv, su])
    a[:, 1] = np.column_stack([suv, svv, sv])
    a[:, 2] = np.column_stack([su, sv, count])
    rhs = -np.column_stack([s(u * z), s(v * z), s(z)])
    scale = np.maximum(suu + svv, 1.0)
    ok = (count >= 3) & (np.abs(np.linalg.det(a)) > 1e-9 * scale**2 * np.maximum(count, 1))
    a[~ok] = np.eye(3)
    rhs[~ok] = 0.0
    d, e, f = np.linalg.solve(a, rhs[..., None])[..., 0].T
    r2 = 0.25 * (d * d + e * e) - f
    ok &= r2 > 0
    cx, cy = -0.5 * d, -0.5 * e
    radius = np.sqrt(np.where(ok, r2, np.nan))
    resid = np.hypot(u - cx[b], v - cy[b]) - radius[b]
    rms = np.sqrt(s(np.nan_to_num(resid) ** 2) / np.maximum(count, 1))
    xy = np.where(ok[:, None], base + np.column_stack([cx, cy]), base)
    return xy, {"fit_radius": radius, "distortion": np.where(ok, rms, np.nan)}


def _padded(points, ptr, blobs):
    """``(len(blobs), M, 2)`` copies of the CSR ``points`` of ``blobs`` (short rows repeat
    their first point; blobs without points get zeros)."""
    counts = ptr[blobs + 1] - ptr[blobs]
    m = max(int(counts.max(initial=0)), 1)
    if len(points) == 0:
        return np.zeros((len(blobs), m, 2))
    j = np.minimum(np.arange(m)[None, :], np.maximum(counts, 1)[:, None] - 1)
    return points[np.minimum(ptr[blobs, None] + j, len(points) - 1)]


def ring_search(bp, start, *, half_width=1.0, levels=9, n=7, chunk=400_000,
                compiled: bool = jit.AVAILABLE):
    """Largest-margin ring between inner and outer boundary pixel centres, for all blobs.

    Maximises ``g(c) = min_out |q − c| − max_in |p − c|`` over the centre ``c`` by a
    shrinking ``n × n`` grid search around ``start`` (each level keeps the best grid point
    and shrinks the grid by 3/8; the search reaches about 1.6 ``half_width`` from
    ``start``), blob by blob in compiled code where numba is installed (``compiled``),
    else vectorised over blobs of similar size at a time; both give the same numbers
    (the compiled search runs once per shape: blobs with the same boundary pixels and
    start up to a whole-pixel shift get the first one's result shifted, to rounding).
    ``g`` is close to concave near the centre of a blob, so the search does not get
    stuck. Ties keep the grid's centre, so a symmetric blob keeps its symmetric centre
    exactly.

    Parameters
    ----------
    bp : BoundaryPixels
    start : (B, 2) float64
        Starting centres (e.g. the centroids), within about ``half_width`` of the optimum.

    Returns
    -------
    centre : (B, 2) float64
        NaN for blobs without inner or outer boundary pixels.
    r_in, r_out : (B,) float64
        ``max_in |p − c|`` and ``min_out |q − c|`` at the centre.
    """
    nb = len(start)
    t = np.linspace(-1.0, 1.0, n)
    offs = np.column_stack([np.repeat(t, n), np.tile(t, n)])
    centre = np.array(start, dtype=np.float64).reshape(nb, 2)
    empty = (np.diff(bp.inner_ptr) == 0) | (np.diff(bp.outer_ptr) == 0)
    if compiled:
        r_in = np.full(nb, np.nan)
        r_out = np.full(nb, np.nan)
        rep, origin = shape_representatives(bp, centre)
        alone = rep == np.arange(nb)
        _ring_search_blobs(bp.inner, bp.inner_ptr, bp.outer, bp.outer_ptr, offs,
                           float(half_width), int(levels), alone & ~empty, centre, r_in,
                           r_out)
        copies = np.flatnonzero(~alone)
        centre[copies] = centre[rep[copies]] - origin[rep[copies]] + origin[copies]
        r_in[copies], r_out[copies] = r_in[rep[copies]], r_out[rep[copies]]
    else:
        r_in, r_out = _ring_search_arrays(bp, centre, offs, half_width, levels, chunk)
    centre[empty] = np.nan
    r_in[empty] = np.nan
    r_out[empty] = np.nan
    return centre, r_in, r_out


def _ring_radii2(inner, i0, i1, outer, o0, o1, x, y):
    """Squared distances from ``(x, y)`` to the farthest inner boundary pixel
    ``inner[i0:i1]`` and to the nearest outer one ``outer[o0:o1]`` (compiled)."""
    far = -np.inf
    for p in range(i0, i1):
        dx = inner[p, 0] - x
        dy = inner[p, 1] - y
        far = max(far, dx * dx + dy * dy)
    near = np.inf
    for q in range(o0, o1):
        dx = outer[q, 0] - x
        dy = outer[q, 1] - y
        near = min(near, dx * dx + dy * dy)
    return far, near


def _binding(points, i0, i1, x, y, reach, farthest, keep):
    """Indices (into ``keep``, returned count) of ``points[i0:i1]`` that can be the farthest
    (nearest) from a centre within ``reach`` of ``(x, y)``: distances change by at most
    ``reach``, so only points within ``2 reach`` of the extreme at ``(x, y)`` can bind."""
    best = -np.inf if farthest else np.inf
    for p in range(i0, i1):
        d = np.sqrt((points[p, 0] - x) ** 2 + (points[p, 1] - y) ** 2)
        best = max(best, d) if farthest else min(best, d)
    n = 0
    for p in range(i0, i1):
        d = np.sqrt((points[p, 0] - x) ** 2 + (points[p, 1] - y) ** 2)
        if (d >= best - 2.0 * reach - 1e-9) if farthest else (d <= best + 2.0 * reach + 1e-9):
            keep[n] = p
            n += 1
    return n


def _grid_radii2(points, keep, n_keep, gx, gy, farthest, out):
    """``out[a, b]``: the largest (``farthest``) or smallest squared distance from the grid
    point ``(gx[a], gy[b])`` to the points ``points[keep[:n_keep]]``, each ``dx² + dy²``
    as :func:`_ring_radii2` sums it; the squares along each axis are computed once per
    point, not once per grid point."""
    n = len(gx)
    out[:, :] = -np.inf if farthest else np.inf
    sx = np.empty(n)
    sy = np.empty(n)
    for k in range(n_keep):
        px, py = points[keep[k], 0], points[keep[k], 1]
        for a in range(n):
            sx[a] = (px - gx[a]) * (px - gx[a])
            sy[a] = (py - gy[a]) * (py - gy[a])
        for a in range(n):
            for b in range(n):
                d = sx[a] + sy[b]
                out[a, b] = max(out[a, b], d) if farthest else min(out[a, b], d)


def _ring_search_blobs(inner, inner_ptr, outer, outer_ptr, offs, half_width, levels, todo,
                       centre, r_in, r_out):
    """:func:`ring_search` of the blobs ``todo`` (compiled): ``centre``, ``r_in``, ``r_out``
    in place, the same arithmetic as :func:`_ring_search_arrays`. Each level's grid is
    searched over the pixels that can bind within its reach (:func:`_binding`): the same
    extremes, fewer distances. ``offs`` is the ``n × n`` grid, x slowest."""
    mid = offs.shape[0] // 2
    n = int(round(np.sqrt(offs.shape[0])))
    tx = np.empty(n)
    ty = np.empty(n)
    for a in range(n):
        tx[a] = offs[a * n, 0]
        ty[a] = offs[a, 1]
    gx = np.empty(n)
    gy = np.empty(n)
    far = np.empty((n, n))
    near = np.empty((n, n))
    longest = 1
    for k in range(centre.shape[0]):
        longest = max(longest, inner_ptr[k + 1] - inner_ptr[k], outer_ptr[k + 1] - outer_ptr[k])
    kin = np.empty(longest, np.int64)
    kout = np.empty(longest, np.int64)
    spread = 0.0  # the largest offset of a grid point from the grid's centre
    for j in range(offs.shape[0]):
        spread = max(spread, np.sqrt(offs[j, 0] ** 2 + offs[j, 1] ** 2))
    for k in range(centre.shape[0]):
        if not todo[k]:
            continue
        i0, i1, o0, o1 = inner_ptr[k], inner_ptr[k + 1], outer_ptr[k], outer_ptr[k + 1]
        cx, cy = centre[k, 0], centre[k, 1]
        h = half_width
        for _ in range(levels):
            n_in = _binding(inner, i0, i1, cx, cy, h * spread, True, kin)
            n_out = _binding(outer, o0, o1, cx, cy, h * spread, False, kout)
            for a in range(n):
                gx[a] = cx + h * tx[a]
                gy[a] = cy + h * ty[a]
            _grid_radii2(inner, kin, n_in, gx, gy, True, far)
            _grid_radii2(outer, kout, n_out, gx, gy, False, near)
            g_best, g_mid = -np.inf, -np.inf
            bx, by = cx, cy
            for j in range(offs.shape[0]):
                a, b = j // n, j % n
                g = np.sqrt(near[a, b]) - np.sqrt(far[a, b])
                if j == mid:
                    g_mid = g
                if g > g_best:  # the first maximum, as argmax
                    g_best, bx, by = g, gx[a], gy[b]
            if g_mid >= g_best - 1e-12:
                bx, by = cx + h * offs[mid, 0], cy + h * offs[mid, 1]
            cx, cy = bx, by
            h *= 0.375
        far2, near2 = _ring_radii2(inner, i0, i1, outer, o0, o1, cx, cy)
        centre[k, 0], centre[k, 1] = cx, cy
        r_in[k], r_out[k] = np.sqrt(far2), np.sqrt(near2)


def _shape_keys(inner, inner_ptr, outer, outer_ptr, start, keys, origin):
    """A 64-bit hash of each blob's shape (FNV-1a over its boundary pixel counts and
    offsets from ``origin``, the corner of its outer pixels' box, and its start's offset
    in 2**-30 px), and that origin, in place."""
    prime = np.uint64(1099511628211)
    for k in range(len(keys)):
        o0, o1 = outer_ptr[k], outer_ptr[k + 1]
        ox, oy = np.inf, np.inf
        for q in range(o0, o1):
            ox = min(ox, outer[q, 0])
            oy = min(oy, outer[q, 1])
        if o1 == o0:  # no outer pixels: no search either
            ox, oy = 0.0, 0.0
        origin[k, 0], origin[k, 1] = ox, oy
        h = np.uint64(14695981039346656037)
        h = (h ^ np.uint64(inner_ptr[k + 1] - inner_ptr[k])) * prime
        h = (h ^ np.uint64(o1 - o0)) * prime
        for p in range(inner_ptr[k], inner_ptr[k + 1]):
            h = (h ^ np.uint64(np.int64(inner[p, 0] - ox) & 0xFFFFFFFF)) * prime
            h = (h ^ np.uint64(np.int64(inner[p, 1] - oy) & 0xFFFFFFFF)) * prime
        for q in range(o0, o1):
            h = (h ^ np.uint64(np.int64(outer[q, 0] - ox) & 0xFFFFFFFF)) * prime
            h = (h ^ np.uint64(np.int64(outer[q, 1] - oy) & 0xFFFFFFFF)) * prime
        if o1 > o0:
            for a in range(2):
                shift = np.round((start[k, a] - origin[k, a]) * 2.0 ** 30)
                h = (h ^ np.uint64(np.int64(shift) & 0x7FFFFFFFFFFFFFFF)) * prime
        keys[k] = h


def _confirm_shapes(inner, inner_ptr, outer, outer_ptr, start, origin, rep):
    """``rep[k] = k`` where blob ``k`` is not its representative ``rep[k]`` shifted (a hash
    collision): other pixel counts or offsets, or a start offset off by more than 1e-9 px."""
    for k in range(len(rep)):
        r = rep[k]
        if r == k:
            continue
        same = (inner_ptr[k + 1] - inner_ptr[k] == inner_ptr[r + 1] - inner_ptr[r]
                and outer_ptr[k + 1] - outer_ptr[k] == outer_ptr[r + 1] - outer_ptr[r])
        for a in range(2):
            same = same and abs((start[k, a] - origin[k, a])
                                - (start[r, a] - origin[r, a])) <= 1e-9
        same = (same and _same_offsets(inner, inner_ptr, k, r, origin)
                and _same_offsets(outer, outer_ptr, k, r, origin))
        if not same:
            rep[k] = k


def _same_offsets(points, ptr, k, r, origin):
    """Whether blob ``k``'s ``points[ptr[k]:ptr[k + 1]]`` are blob ``r``'s, as many, shifted
    from ``origin[r]`` to ``origin[k]`` (compiled)."""
    for i in range(ptr[k + 1] - ptr[k]):
        p, s = ptr[k] + i, ptr[r] + i
        if (points[p, 0] - origin[k, 0] != points[s, 0] - origin[r, 0]
                or points[p, 1] - origin[k, 1] != points[s, 1] - origin[r, 1]):
            return False
    return True


jit.compile_kernels(globals(), ["_ring_radii2", "_binding", "_grid_radii2", "_ring_search_blobs",
                                 "_shape_keys", "_same_offsets", "_confirm_shapes"])


def shape_representatives(bp, start):
    """For each blob the first blob of its shape (itself if none before it), and the
    blobs' origins (the corner of their outer pixels' box): blobs with the same boundary
    pixels and start up to a whole-pixel shift have the same search, shifted
    (:func:`ring_search`, bewri).

    Returns
    -------
    rep : (B,) int64
    origin : (B, 2) float64
    """
    nb = len(start)
    keys = np.empty(nb, np.uint64)
    origin = np.empty((nb, 2))
    _shape_keys(bp.inner, bp.inner_ptr, bp.outer, bp.outer_ptr, start, keys, origin)
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    rep = first[inverse].astype(np.int64)
    _confirm_shapes(bp.inner, bp.inner_ptr, bp.outer, bp.outer_ptr, start, origin, rep)
    return rep, origin


def _ring_search_arrays(bp, centre, offs, half_width, levels, chunk):
    """:func:`ring_search` vectorised over blobs of similar size (``centre`` in place);
    returns ``r_in, r_out``."""
    nb = len(centre)
    mid = len(offs) // 2
    r_in = np.full(nb, np.nan)
    r_out = np.full(nb, np.nan)
    size = np.maximum(np.diff(bp.inner_ptr), np.diff(bp.outer_ptr))
    order = np.argsort(size, kind="stable")
    lo = 0
    while lo < nb:
        # blobs in increasing size; a chunk holds about `chunk` distance evaluations
        hi = lo + 1
        while hi < nb and (hi - lo + 1) * len(offs) * max(int(size[order[hi]]), 1) <= chunk:
            hi += 1
        blobs = order[lo:hi]
        inner = _padded(bp.inner, bp.inner_ptr, blobs)
        outer = _padded(bp.outer, bp.outer_ptr, blobs)
        rows = np.arange(len(blobs))
        c = centre[blobs]
        h = half_width
        for level in range(levels):
            if level == 2:
                # the search now stays within `reach` of c: drop pixels that cannot bind
                reach = np.sqrt(2.0) * h / (1.0 - 0.375)
                inner = _prune(inner, c, reach, farthest=True)
                outer = _prune(outer, c, reach, farthest=False)
            cand = c[:, None, :] + h * offs
            g = np.sqrt(_dist2(outer, cand).min(axis=2))
            g -= np.sqrt(_dist2(inner, cand).max(axis=2))
            best = np.argmax(g, axis=1)
            best[g[:, mid] >= g[rows, best] - 1e-12] = mid
            c = cand[rows, best]
            h *= 0.375
        r_in[blobs] = np.sqrt(_dist2(inner, c[:, None]).max(axis=2)[:, 0])
        r_out[blobs] = np.sqrt(_dist2(outer, c[:, None]).min(axis=2)[:, 0])
        centre[blobs] = c
        lo = hi
    return r_in, r_out


def _prune(points, c, reach, *, farthest):
    """Padded ``points`` (B, M, 2) without those that cannot be the farthest (nearest)
    from any centre within ``reach`` of ``c`` (B, 2): distances change by at most
    ``reach``, so only points within ``2 reach`` of the extreme at ``c`` can bind."""
    d = np.sqrt(_dist2(points, c[:, None])[:, 0])
    if farthest:
        keep = d >= d.max(axis=1, keepdims=True) - 2.0 * reach - 1e-9
    else:
        keep = d <= d.min(axis=1, keepdims=True) + 2.0 * reach + 1e-9
    order = np.argsort(~keep, axis=1, kind="stable")[:, : max(int(keep.sum(axis=1).max()), 1)]
    order = np.where(np.take_along_axis(keep, order, axis=1), order, order[:, :1])
    return np.take_along_axis(points, order[..., None], axis=1)


def _dist2(points, cand):
    """``(B, G, M)`` squared distances between ``points`` (B, M, 2) and ``cand`` (B, G, 2)."""
    dx = points[:, None, :, 0] - cand[:, :, None, 0]
    dy = points[:, None, :, 1] - cand[:, :, None, 1]
    dx *= dx
    dy *= dy
    dx += dy
    return dx


def ring_fit(ctx):
    """Ring fitting (ref. 16): the circle with the largest margin between the centres of
    the inner boundary pixels and of the first outside pixels.

    Under the half-coverage rule a disk of radius ``r`` at ``c`` has (to first order) every
    pixel centre with ``|p − c| < r`` above threshold and every other below, so the circle
    must pass through the ring between the inner boundary pixel centres ``p`` and the
    outer boundary pixel centres ``q``. The fit is the minimax (Chebyshev) solution

        ``c* = argmax_c  min_q |q − c| − max_p |p − c|``,  ``r = (r_in + r_out) / 2``

    (:func:`ring_search`), an approximation of the centre of the feasible set that
    ``bewri`` averages. The maximal margin ``ring_width`` is positive for a digitised disk;
    when no circle fits (a distorted, elongated, partly hidden or merged marker image)
    it is negative and ``distortion = −ring_width`` measures by how much.

    Returns
    -------
    xy : (B, 2) float64
        Ring centres (the centroid for blobs without outer boundary pixels, e.g. one
        covering the whole image).
    quality : dict
        ``fit_radius``, ``ring_width``, ``distortion``, ``circularity`` — (B,) each; see the
        module docstring.
    """
    _options(ctx, {}, "ring")
    base, _ = centroid(ctx)
    bp = boundary_pixels(ctx.segments)
    c, r_in, r_out = ring_search(bp, base)
    width = r_out - r_in
    bad = ~np.isfinite(c[:, 0])
    c[bad] = base[bad]
    with np.errstate(invalid="ignore", divide="ignore"):
        circ = np.where(r_in > 0, np.minimum(1.0, r_out / r_in), 1.0)
    return c, {
        "fit_radius": 0.5 * (r_in + r_out),
        "ring_width": width,
        "distortion": np.maximum(0.0, -width),
        "circularity": np.where(np.isfinite(width), circ, np.nan),
    }
