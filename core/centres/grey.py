"""Centre estimators on grey-scale video (paper section 2.3, fig. 4).

They work on the grey values the camera's data selector stores around each blob
(:func:`core.selection.select_pixels`, reached through ``ctx.pixels()``): CSR arrays of
pixels sorted by blob, then in raster order. Everything is vectorised over blobs with
``np.bincount`` / ``np.add.reduceat`` on those arrays; there is no loop over blobs.

Levels, per blob ``k`` (raw counts): the background ``B_k`` (given as ``ctx.background``
or estimated by the selector from the blob's ring of below-level pixels) and the plateau
``P_k`` (the brightest selected value). The *fill* of a pixel is
``f = (v − B_k) / (P_k − B_k)``: the fraction of the pixel the marker covers for a sharp,
uniformly bright marker image integrated over the pixel area.

Estimators
----------
``weighted``
    amplitude-weighted centroid, weights ``max(v − B_k, 0)``.
``weighted_boundary``
    the same with each partly filled pixel's position moved to the centroid of its
    covered part (a straight-edge model from nearest-neighbour amplitudes).
``interpolated``
    interpolated-boundary centre (fig. 4): sub-pixel run ends where the video crosses the
    crossing level, X from the rows' chords and Y from the columns' chords, each the
    length-weighted mean of the chord midpoints as in equation (1).
``interpolated_rows``
    the same X; Y from equation (1) (length-weighted row numbers of the row chords).

References
----------
Furnée, Jobbágy, Sabel, van Veenendaal, Martin, Andriessen: "Marker-referred movement
measurement with grey-scale coordinate extraction for high-resolution real-time 3-D at
100 Hz", Proc. SPIE 3173 (1997), section 2.3 and fig. 4.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

__all__ = ["weighted", "weighted_boundary", "interpolated", "interpolated_rows"]


def _check_options(ctx, allowed: tuple[str, ...], name: str) -> dict:
    unknown = sorted(set(ctx.options) - set(allowed))
    if unknown:
        hint = f"its options are: {', '.join(allowed)}" if allowed else "it takes no options"
        raise InputError(
            f"unknown option(s) {', '.join(map(repr, unknown))} for the {name!r} estimator; "
            f"{hint}"
        )
    return ctx.options


def _fills(px):
    """Per-pixel weight ``max(v − B, 0)``, the blob contrast ``P − B`` and the fill."""
    bg = px.background[px.blob]
    contrast = px.plateau - px.background
    w = np.maximum(px.value - bg, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(contrast > 0, 1.0 / contrast, 0.0)
    return w, contrast, w * scale[px.blob]


def _weighted_mean(px, w, x, y, n):
    total = np.bincount(px.blob, weights=w, minlength=n)
    with np.errstate(divide="ignore", invalid="ignore"):
        x0 = np.bincount(px.blob, weights=w * x, minlength=n) / total
        y0 = np.bincount(px.blob, weights=w * y, minlength=n) / total
    bad = ~(total > 0)
    x0[bad] = np.nan
    y0[bad] = np.nan
    return np.column_stack([x0, y0]), total


def weighted(ctx):
    """Amplitude-weighted centroid of the selected pixels, background subtracted.

    ``x0 = Σ w_i x_i / Σ w_i`` (likewise ``y0``) over the blob's selected pixels with
    ``w_i = max(v_i − B, 0)``: for a sharp marker image integrated over the pixel area this
    is the centroid of the marker's area with every pixel's covered part placed at the
    pixel centre. It needs the partly covered edge pixels, so use a selection that keeps
    them (``"neighbours"``, the default). Takes no options.

    Returns
    -------
    xy : (B, 2) float64
    quality : dict
        ``peak`` — plateau minus background (raw counts); ``sum`` — ``Σ w`` (the marker's
        integrated brightness above background).
    """
    _check_options(ctx, (), "weighted")
    px = ctx.pixels()
    w, contrast, _ = _fills(px)
    xy, total = _weighted_mean(px, w, px.x, px.y, ctx.n_blobs)
    return xy, {"peak": contrast, "sum": total}


def _covered_offset(fill, a, b):
    """Distance along the edge normal from a pixel's centre to its covered part's centroid.

    Model: a straight edge with unit normal ``n = (nx, ny)`` (pointing into the marker)
    cuts the unit pixel so that the covered part ``{p : n·(p − centre) ≥ t}`` has area
    ``fill``. The projection ``s = n·(p − centre)`` of a uniform point of the square has
    a trapezoidal density (the convolution of uniforms of widths ``a = max(|nx|, |ny|)``
    and ``b = min(|nx|, |ny|)``): support ``±c``, ``c = (a + b)/2``, flat top ``±e``,
    ``e = (a − b)/2``. The covered part's centroid is ``E[s | s ≥ t]``:

    * ``fill ≤ b/(2a)`` (the edge cuts a corner): ``c − (2/3) √(2 a b fill)``;
    * ``b/(2a) < fill ≤ 1/2``: the corner triangle (mass ``b/(2a)``, mean ``e + b/3``)
      plus the flat part ``[t, e]`` with ``t = e − a (fill − b/(2a))``;
    * ``fill > 1/2``: by symmetry ``(1 − fill) m(1 − fill) / fill``, since the whole square's
      mean is 0.

    For an axis-aligned edge this is the strip result ``(1 − fill)/2``.
    """
    f = np.clip(fill, 0.0, 1.0)
    small = f <= 0.5
    g = np.where(small, f, 1.0 - f)
    c = 0.5 * (a + b)
    e = 0.5 * (a - b)
    f1 = np.where(a > 0, 0.5 * b / np.maximum(a, 1e-300), 0.0)
    corner = g <= f1
    m_corner = c - (2.0 / 3.0) * np.sqrt(2.0 * a * b * g)
    t = e - a * (g - f1)
    with np.errstate(divide="ignore", invalid="ignore"):
        m_flat = (f1 * (e + b / 3.0) + (g - f1) * 0.5 * (t + e)) / g
    m = np.where(corner, m_corner, m_flat)
    m = np.where(g > 0, m, c)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(small, m, g * m / f)
    return np.where(f > 0, out, 0.0)


def weighted_boundary(ctx):
    """Amplitude-weighted centroid with the boundary pixels' midpoints corrected.

    The paper's most accurate amplitude weighting: "correcting the individual boundary
    pixel midpoints on the basis of video amplitudes on nearest neighbours". A partly
    covered pixel's covered part is not centred on the pixel; its centroid lies toward the
    brighter side. Model (per pixel, from its fill ``f`` and its four nearest neighbours):

    * the edge is straight, its normal ``n`` the direction of the central-difference
      gradient ``(v[y, x+1] − v[y, x−1], v[y+1, x] − v[y−1, x])`` (toward the brighter
      neighbours; neighbours outside the image count as background);
    * the covered part has area ``f`` and its centroid sits at ``m(f, n)·n`` from the pixel
      centre (see :func:`_covered_offset`; ``(1 − f)/2`` for an axis-aligned edge, 0 for a
      full pixel);

    then ``x0 = Σ w_i (x_i + m_i n_x,i) / Σ w_i`` (likewise ``y0``). For an exact model this
    is the centroid of the marker's area itself. Neighbour amplitudes are read from the
    image; in the camera the neighbours mode stores them. Takes no options.

    Returns
    -------
    xy : (B, 2) float64
    quality : dict
        ``peak``, ``sum`` as for :func:`weighted`.
    """
    _check_options(ctx, (), "weighted-boundary")
    px = ctx.pixels()
    w, contrast, fill = _fills(px)
    data = ctx.image.data
    h, wd = data.shape
    y, x = px.y, px.x
    bg = px.background[px.blob]

    def nb(dy, dx):
        qy, qx = y + dy, x + dx
        inside = (qy >= 0) & (qy < h) & (qx >= 0) & (qx < wd)
        v = data[np.clip(qy, 0, h - 1), np.clip(qx, 0, wd - 1)].astype(np.float64)
        return np.where(inside, v, bg)

    gx = nb(0, 1) - nb(0, -1)
    gy = nb(1, 0) - nb(-1, 0)
    norm = np.hypot(gx, gy)
    with np.errstate(divide="ignore", invalid="ignore"):
        nx = np.where(norm > 0, gx / norm, 0.0)
        ny = np.where(norm > 0, gy / norm, 0.0)
    ax, ay = np.abs(nx), np.abs(ny)
    m = _covered_offset(fill, np.maximum(ax, ay), np.minimum(ax, ay))
    xy, total = _weighted_mean(px, w, x + m * nx, y + m * ny, ctx.n_blobs)
    return xy, {"peak": contrast, "sum": total}


def _chords(blob, line, pos, value, level, fill=None):
    """Sub-pixel chords of the runs above ``level`` along ``pos`` within each ``line``.

    Inputs are ``(P,)`` arrays sorted by ``(blob, line, pos)``; ``level`` is per pixel.
    Each run's ends are found from its last pixel above the level and the stored pixels
    outward of it on the same line (see :func:`interpolated` for the two edge models:
    ``fill`` given → the area model, None → linear interpolation). Where an outer
    neighbour was not stored (image edge, a pixel of a touching blob, a sparse selection
    mode) it counts as background; with the linear model the run then ends at the pixel
    edge ``pos ± 1/2``.

    Returns
    -------
    run_blob, run_line : (R,) int64
    lo, hi : (R,) float64
        Sub-pixel start and end of every run.
    """
    n = len(value)
    above = value > level
    adj = np.zeros(n + 1, dtype=bool)  # adj[i]: pixels i-1 and i are neighbours on a line
    adj[1:n] = (blob[1:] == blob[:-1]) & (line[1:] == line[:-1]) & (pos[1:] == pos[:-1] + 1)
    has_prev, has_next = adj[:n], adj[1:]
    prev_above = np.zeros(n, dtype=bool)
    prev_above[1:] = above[:-1]
    next_above = np.zeros(n, dtype=bool)
    next_above[:-1] = above[1:]
    s = np.flatnonzero(above & ~(has_prev & prev_above))
    e = np.flatnonzero(above & ~(has_next & next_above))
    p1 = np.maximum(s - 1, 0)  # s - 1 is valid wherever has_prev[s]
    n1 = np.minimum(e + 1, n - 1)
    if fill is None:
        vs, ve = value[s], value[e]
        with np.errstate(divide="ignore", invalid="ignore"):
            lo = np.where(has_prev[s], pos[s] - (vs - level[s]) / (vs - value[p1]),
                          pos[s] - 0.5)
            hi = np.where(has_next[e], pos[e] + (ve - level[e]) / (ve - value[n1]),
                          pos[e] + 0.5)
        return blob[s], line[s], lo, hi
    f = np.clip(fill, 0.0, 1.0)
    ok1 = has_prev[s]
    ok2 = ok1 & has_prev[p1] & (s >= 2)
    lo_sum = f[s] + np.where(ok1, f[p1], 0.0) + np.where(ok2, f[np.maximum(s - 2, 0)], 0.0)
    ok1 = has_next[e]
    ok2 = ok1 & has_next[n1] & (e + 2 < n)
    hi_sum = f[e] + np.where(ok1, f[n1], 0.0) + np.where(ok2, f[np.minimum(e + 2, n - 1)], 0.0)
    return blob[s], line[s], pos[s] + 0.5 - lo_sum, pos[e] - 0.5 + hi_sum


def _crossing_levels(ctx, px, name):
    opts = _check_options(ctx, ("crossing_level", "crossing_fraction", "edge"), name)
    level = opts.get("crossing_level")
    fraction = opts.get("crossing_fraction", 0.5)
    if level is not None and "crossing_fraction" in opts:
        raise InputError(
            f"give either crossing_level or crossing_fraction to {name!r}, not both"
        )
    if level is not None:
        level = float(level)
        if not np.isfinite(level):
            raise InputError(f"crossing_level must be a finite level in raw counts; got {level}")
        return np.full(px.n_blobs, level)
    fraction = float(fraction)
    if not 0.0 < fraction < 1.0:
        raise InputError(
            f"crossing_fraction must lie strictly between 0 (background) and 1 (plateau); "
            f"got {fraction}"
        )
    return px.background + fraction * (px.plateau - px.background)


def _interpolated(ctx, name, *, column_y: bool):
    px = ctx.pixels()
    n = ctx.n_blobs
    level = _crossing_levels(ctx, px, name)
    lev = level[px.blob]
    # rows: the selection is already sorted by (blob, y, x)
    edge = ctx.options.get("edge", "area")
    if edge not in ("area", "linear"):
        raise InputError(f"{name!r} edge must be 'area' or 'linear'; got {edge!r}")
    fill = _fills(px)[2] if edge == "area" else None
    rb, ry, rlo, rhi = _chords(px.blob, px.y, px.x, px.value, lev, fill)
    rlen = np.maximum(rhi - rlo, 0.0)
    rmid = 0.5 * (rlo + rhi)
    sum_r = np.bincount(rb, weights=rlen, minlength=n)
    with np.errstate(divide="ignore", invalid="ignore"):
        x0 = np.bincount(rb, weights=rlen * rmid, minlength=n) / sum_r
    # columns: the same pixels sorted by (blob, x, y)
    order = np.lexsort((px.y, px.x, px.blob))
    cb, cx, clo, chi = _chords(px.blob[order], px.x[order], px.y[order], px.value[order],
                               lev[order], None if fill is None else fill[order])
    clen = np.maximum(chi - clo, 0.0)
    cmid = 0.5 * (clo + chi)
    with np.errstate(divide="ignore", invalid="ignore"):
        if column_y:
            sum_c = np.bincount(cb, weights=clen, minlength=n)
            y0 = np.bincount(cb, weights=clen * cmid, minlength=n) / sum_c
        else:
            y0 = np.bincount(rb, weights=rlen * ry, minlength=n) / sum_r
    xy = np.column_stack([x0, y0])
    xy[~np.isfinite(xy).all(axis=1)] = np.nan
    # quality: distances of the interpolated edge points from the centre
    ex = np.concatenate([rlo, rhi, cx, cx])
    ey = np.concatenate([ry, ry, clo, chi])
    eb = np.concatenate([rb, rb, cb, cb])
    d = np.hypot(ex - xy[eb, 0], ey - xy[eb, 1])
    cnt = np.bincount(eb, minlength=n)
    with np.errstate(divide="ignore", invalid="ignore"):
        radius = np.bincount(eb, weights=d, minlength=n) / cnt
        rms = np.sqrt(np.bincount(eb, weights=(d - radius[eb]) ** 2, minlength=n) / cnt)
        circularity = 1.0 - rms / radius
    return xy, {
        "edge_radius": radius,
        "edge_rms": rms,
        "circularity": circularity,
        "crossing_level": level,
    }


def interpolated(ctx):
    """Interpolated-boundary centre (paper fig. 4), X from rows and Y from columns.

    On every line of the blob's selected pixels, each run above the crossing level gets
    sub-pixel ends by linear interpolation between its last pixel above the level and the
    first below (fig. 4's ``a, b`` and ``c, d``); ``X1, X2`` are these crossings. Then, as
    in equation (1), ``X0 = Σ (X1 + X2)/2 · (X2 − X1) / Σ (X2 − X1)`` over the rows' runs,
    and ``Y0`` the same over vertical runs built from the same pixels sorted by column
    (the paper's "vertical segments across the pixel grid"). All runs at the crossing level
    count, not only the comparator's. Needs the runs' outer neighbours: use the
    ``"neighbours"`` selection (the default).

    Options
    -------
    crossing_fraction : float, default 0.5
        Crossing level as a fraction of the way from each blob's background to its
        plateau.
    crossing_level : float, optional
        A fixed crossing level in raw counts for every blob (instead of the fraction).

    Returns
    -------
    xy : (B, 2) float64
    quality : dict
        ``edge_radius`` — mean distance of the interpolated edge points (the chord ends)
        from the centre; ``edge_rms`` — their RMS deviation from that circle;
        ``circularity`` — ``1 − edge_rms / edge_radius`` (1 for a perfect disk);
        ``crossing_level`` — the level used (raw counts).
    """
    return _interpolated(ctx, "interpolated", column_y=True)


def interpolated_rows(ctx):
    """Interpolated-boundary X (as :func:`interpolated`) with equation (1)'s Y.

    ``Y0 = Σ Y_i (X2_i − X1_i) / Σ (X2_i − X1_i)`` over the interpolated row chords.
    Options and quality as for :func:`interpolated`.
    """
    return _interpolated(ctx, "interpolated-rows", column_y=False)
