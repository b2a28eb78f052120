"""Interpolated-boundary centres on grey-scale video (paper section 2.3, fig. 4).

``interpolated``
    sub-pixel ends of the runs above the crossing level, X from the rows' chords and Y
    from the columns' chords, each the length-weighted mean of the chord midpoints as in
    equation (1).
``interpolated_rows``
    the same X; Y from equation (1) (length-weighted row numbers of the row chords).

Levels and fills as in :mod:`core.detect.estimators.grey`. Three implementations give the same
results to rounding: on the flat pixels of the general path (vectorised over blobs), on
the dense windows of the one-pass path (array code), and the compiled kernel of
:mod:`core.detect.kernels.windows` on those windows (used where numba is installed).

References
----------
E. H. Furnée, A. Jobbágy, J. C. Sabel, H. L. J. van Veenendaal, F. Martin,
D. C. W. G. Andriessen: "Marker-referred movement measurement with grey-scale coordinate
extraction for high-resolution real-time 3D at 100 Hz", section 2.3 (equation (1),
fig. 4).
"""

from __future__ import annotations

import numpy as np

from ...errors import InputError
from .grey import _check_options, _clipped_fills, _pixels

__all__ = ["interpolated", "interpolated_rows"]

#: Empty cells kept around each blob's bounding box in the neighbour grid.
_PAD = 2

def _grid_cells(px):
    """Cells of the pixels in a zero-padded grid, one block per blob.

    Each blob's bounding box, grown by ``_PAD`` pixels, becomes a block of one grid, so a
    pixel's neighbours along its row and column are the cells ``± 1`` and ``± stride``;
    unstored pixels are empty cells. Blocks are of equal size (the largest box) unless
    that would waste much memory (one very large blob), then of each blob's own size.

    Returns
    -------
    cell : (P,) int64
    stride : int or (P,) int64
        Row stride of each pixel's block.
    size : int
        Number of cells.
    """
    x = px.x.astype(np.int64, copy=False)
    y = px.y.astype(np.int64, copy=False)
    blob, start = px.blob, px.ptr[:-1]
    x_min = np.minimum.reduceat(x, start)
    y_min = y[start]  # pixels are sorted by row within a blob
    widths = np.maximum.reduceat(x, start) - x_min + (2 * _PAD + 1)
    heights = y[px.ptr[1:] - 1] - y_min + (2 * _PAD + 1)
    width, height = int(widths.max()), int(heights.max())
    if px.n_blobs * width * height <= 8 * len(x) + 4096:
        size = px.n_blobs * width * height
        corner = np.arange(px.n_blobs) * (width * height) - (y_min - _PAD) * width - (
            x_min - _PAD)
        return corner[blob] + y * width + x, width, size
    areas = widths * heights
    corner = np.cumsum(areas) - areas - (y_min - _PAD) * widths - (x_min - _PAD)
    stride = widths[blob]
    return corner[blob] + y * stride + x, stride, int(areas.sum())


def _run_ends(cell, step, pos, above, grid_above, fill, grid_fill, linear=None):
    """Sub-pixel ends of the runs above the crossing level along one direction.

    ``cell ± step`` are the neighbours along the line in the grid of :func:`_grid_cells`
    (``grid_above``: stored and above the level; ``grid_fill``: fills, 0 where not
    stored); ``pos`` is the pixel coordinate along the line. See :func:`interpolated` for
    the edge models; ``linear = (value, level, grid_value)`` selects linear interpolation
    (``grid_value`` NaN where not stored).

    Returns
    -------
    s, e : (R,) int64
        Pixel index of each run's first and last pixel (starts and ends are not paired).
    lo, hi : (R,) float64
        The sub-pixel start of the run at ``s`` and end of the run at ``e``.
    """
    s = np.flatnonzero(above & ~grid_above[cell - step])
    e = np.flatnonzero(above & ~grid_above[cell + step])
    cs, ce = cell[s], cell[e]
    ss = step if np.isscalar(step) else step[s]
    se = step if np.isscalar(step) else step[e]
    if linear is None:
        lo = pos[s] + 0.5 - (fill[s] + grid_fill[cs - ss] + grid_fill[cs - 2 * ss])
        hi = pos[e] - 0.5 + (fill[e] + grid_fill[ce + se] + grid_fill[ce + 2 * se])
        return s, e, lo, hi
    v, level, grid_v = linear
    a, b = grid_v[cs - ss], grid_v[ce + se]
    vs, ve = v[s], v[e]
    with np.errstate(divide="ignore", invalid="ignore"):
        lo = np.where(np.isnan(a), pos[s] - 0.5, pos[s] - (vs - level[s]) / (vs - a))
        hi = np.where(np.isnan(b), pos[e] + 0.5, pos[e] + (ve - level[e]) / (ve - b))
    return s, e, lo, hi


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


class _Levels:
    """Per-blob background and plateau of the windows (what :func:`_crossing_levels`
    reads)."""

    def __init__(self, windows, n):
        self.n_blobs = n
        if len(windows) == 1 and len(windows[0].blob) == n:  # one stack (in blob order)
            self.background, self.plateau = windows[0].background, windows[0].plateau
            return
        self.background, self.plateau = np.zeros(n), np.zeros(n)
        for win in windows:
            self.background[win.blob] = win.background
            self.plateau[win.blob] = win.plateau


def _interpolated(ctx, name, *, column_y: bool):
    opts = ctx.options
    n = ctx.n_blobs
    windows = ctx.windows() if ctx.windows_native else None
    px = _Levels(windows, n) if windows is not None else _pixels(ctx)
    level = _crossing_levels(ctx, px, name)
    edge = opts.get("edge", "area")
    if edge not in ("area", "linear"):
        raise InputError(f"{name!r}: edge must be 'area' or 'linear'; got {edge!r}")
    if windows is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            from ..kernels import (
                windows as compiled,  # imports numba: only once a grey estimator runs
            )

            if compiled.AVAILABLE:
                xy, radius, rms = _compiled_centres(windows, level, n, column_y,
                                                    edge == "linear")
            else:
                xy, radius, rms = _window_centres(windows, level, n, column_y,
                                                  edge == "linear")
            circularity = 1.0 - rms / radius
        return xy, {"edge_radius": radius, "edge_rms": rms, "circularity": circularity,
                    "crossing_level": level}
    blob, y, x, v = px.blob, px.y, px.x, px.value
    if len(v) == 0:
        nan = np.full(n, np.nan)
        return np.full((n, 2), np.nan), {
            "edge_radius": nan, "edge_rms": nan, "circularity": nan, "crossing_level": level}
    lev = level[blob]
    above = v > lev
    cell, stride, size = _grid_cells(px)
    grid_above = np.zeros(size, dtype=bool)
    grid_above[cell] = above
    fill = _clipped_fills(px)
    grid_fill = np.zeros(size)
    grid_fill[cell] = fill
    linear = None
    if edge == "linear":
        grid_v = np.full(size, np.nan)
        grid_v[cell] = v
        linear = (v, lev, grid_v)
    rs, re_, rlo, rhi = _run_ends(cell, 1, x, above, grid_above, fill, grid_fill, linear)
    cs, ce, clo, chi = _run_ends(cell, stride, y, above, grid_above, fill, grid_fill, linear)
    rows = (blob[rs], y[rs], x[rs], rlo), (blob[re_], y[re_], x[re_], rhi)
    cols = (blob[cs], y[cs], x[cs], clo), (blob[ce], y[ce], x[ce], chi)
    return _centres_from_run_ends(n, rows, cols, column_y, level)


def _comparable(level, dtype):
    """``(K,)`` bounds ``b`` with ``v > b`` equal to ``v > level`` for values ``v`` of
    ``dtype``: for unsigned integers ``floor(level)`` in a type that holds it, which
    spares converting every value to float for the comparison."""
    if dtype.kind != "u":
        return level
    bound = np.floor(level)
    if bound.min() >= 0 and bound.max() <= np.iinfo(dtype).max:
        return bound.astype(dtype)
    return np.clip(bound, -1, np.iinfo(dtype).max + 1).astype(np.int64)


def _compiled_centres(windows, level, n, column_y, linear):
    """:func:`_window_centres` by the compiled kernel of :mod:`core.detect.kernels.windows`."""
    from ..kernels import windows as compiled

    xy = np.full((n, 2), np.nan)
    radius, rms = np.full(n, np.nan), np.full(n, np.nan)
    for win in windows:
        xy[win.blob], radius[win.blob], variance = compiled.interpolated_windows(
            win, level[win.blob], linear=linear, column_y=column_y)
        rms[win.blob] = np.sqrt(np.maximum(variance, 0.0))
    return xy, radius, rms


def _window_centres(windows, level, n, column_y, linear):
    """:func:`_run_ends` and :func:`_centres_from_run_ends` on dense windows, in one pass.

    On a window stack flattened to ``(K S S,)`` a cell's row neighbours are at ``± 1`` and
    its column neighbours at ``± S``; the windows' empty margin (see
    :class:`~core.detect.blobs.BlobWindows`) keeps the two cells beyond each run end inside the
    window or empty. The four kinds of run end (row starts and ends, column starts and
    ends) are found as one array and summed per window and direction with signed weights
    (``+`` at ends, ``-`` at starts), in window coordinates. Returns ``xy`` ``(n, 2)`` and
    the edge points' mean distance from the centre and its RMS deviation, ``(n,)`` each.
    """
    xy = np.full((n, 2), np.nan)
    radius, rms = np.full(n, np.nan), np.full(n, np.nan)
    for win in windows:
        k, s = len(win.blob), win.size
        cells = k * s * s
        values = win.values.reshape(-1)
        sel = win.selected.reshape(-1)
        lev = level[win.blob]
        padded = np.zeros(cells + 2 * s, dtype=bool)  # above the level, s empty cells around
        above = padded[s:-s]
        np.greater(win.values.reshape(k, -1), _comparable(lev, values.dtype)[:, None],
                   out=above.reshape(k, -1))
        above &= sel
        steps = np.array([-1, 1, -s, s])  # row starts, row ends, column starts, column ends
        ends = np.empty((4, cells), dtype=bool)
        for j, step in enumerate(steps):  # the end cell is above, the one beyond it is not
            np.greater(above, padded[s + step:s + step + cells], out=ends[j])
        i = np.flatnonzero(ends)  # (integer division by a scalar is fast, divmod is not)
        # the kinds come in blocks, in order: their bounds, then per point what its kind gives
        counts = np.diff(np.searchsorted(i, np.arange(5) * cells))
        i -= np.repeat(np.arange(4) * cells, counts)
        line = i // s
        c = i - line * s
        window = line // s
        r = line - window * s
        rows = counts[0] + counts[1]
        along = np.concatenate([c[:rows], r[rows:]])
        across = np.concatenate([r[:rows], c[rows:]])
        sign = np.repeat([-1.0, 1.0, -1.0, 1.0], counts)
        step = np.repeat(steps, counts)
        if linear:
            v = values[i].astype(np.float64)
            beyond = i + step
            with np.errstate(divide="ignore", invalid="ignore"):
                sub = np.where(sel[beyond], along + sign * (v - lev[window]) / (v - values[beyond]),
                               along + 0.5 * sign)
        else:
            # fills (as _clipped_fills) of the run's end cell and the two beyond it
            contrast = win.plateau - win.background
            inv = 1.0 / np.where(contrast > 0, contrast, np.inf)
            near = i + step * np.array([[0], [1], [2]])
            if values.dtype.kind == "u" and win.background.min() >= 0:
                # unselected cells read as 0, at most the background: no fill
                f = (values * sel)[near] - win.background[window]
                f *= inv[window]
            else:
                f = values[near] - win.background[window]
                f *= inv[window]
                f *= sel[near]
            np.maximum(f, 0.0, out=f)
            np.minimum(f, 1.0, out=f)
            sub = f.sum(axis=0)
            sub -= 0.5
            sub *= sign
            sub += along
        # equation (1) with sub-pixel ends: Σ mid·len = Σ (hi² − lo²)/2, Σ len = Σ hi − Σ lo
        key = window + np.repeat([0, 0, k, k], counts)
        signed = sign * sub
        chord = np.bincount(key, weights=signed, minlength=2 * k)
        centre = 0.5 * np.bincount(key, weights=signed * sub, minlength=2 * k) / chord
        if not column_y:  # Y of the rows' chords
            centre[k:] = np.bincount(key, weights=signed * across, minlength=2 * k)[:k] / chord[:k]
        local = centre.reshape(2, k).T
        bad = ~np.isfinite(local).all(axis=1)
        # quality: distances of the interpolated edge points (all run ends) from the centre
        d = np.hypot(sub - centre[key], across - np.concatenate([centre[k:], centre[:k]])[key])
        d2 = d * d
        count = np.bincount(window, minlength=k)
        mean = np.bincount(window, weights=d, minlength=k) / count
        var = np.bincount(window, weights=d2, minlength=k) / count - mean * mean
        mean[bad] = var[bad] = np.nan
        local[bad] = np.nan
        xy[win.blob] = local + win.origin
        radius[win.blob] = mean
        rms[win.blob] = np.sqrt(np.maximum(var, 0.0))
    return xy, radius, rms


def _centres_from_run_ends(n, rows, cols, column_y, level):
    """Equation (1) over the sub-pixel run ends of each blob, and the edge quality."""
    # equation (1) with sub-pixel ends: Σ mid·len = Σ (hi² − lo²)/2, Σ len = Σ hi − Σ lo,
    # so the starts and ends of the runs can be summed separately
    (rbs, rys, _, rlo), (rbe, rye, _, rhi) = rows
    (cbs, _, cxs, clo), (cbe, _, cxe, chi) = cols

    def per_blob(bs, be, w_start, w_end):
        return (np.bincount(be, weights=w_end, minlength=n)
                - np.bincount(bs, weights=w_start, minlength=n))

    with np.errstate(divide="ignore", invalid="ignore"):
        sum_r = per_blob(rbs, rbe, rlo, rhi)
        x0 = 0.5 * per_blob(rbs, rbe, rlo * rlo, rhi * rhi) / sum_r
        if column_y:
            y0 = 0.5 * per_blob(cbs, cbe, clo * clo, chi * chi) / per_blob(cbs, cbe, clo, chi)
        else:
            y0 = per_blob(rbs, rbe, rys * rlo, rye * rhi) / sum_r
        xy = np.column_stack([x0, y0])
        xy[~np.isfinite(xy).all(axis=1)] = np.nan
        # quality: distances of the interpolated edge points (all run ends) from the centre
        eb = np.concatenate([rbs, rbe, cbs, cbe])
        ex = np.concatenate([rlo, rhi, cxs, cxe])
        ey = np.concatenate([rys, rye, clo, chi])
        d2 = (ex - xy[eb, 0]) ** 2 + (ey - xy[eb, 1]) ** 2
        d = np.sqrt(d2)
        cnt = np.bincount(eb, minlength=n)
        radius = np.bincount(eb, weights=d, minlength=n) / cnt
        var = np.bincount(eb, weights=d2, minlength=n) / cnt - radius * radius
        rms = np.sqrt(np.maximum(var, 0.0))
        circularity = 1.0 - rms / radius
    return xy, {
        "edge_radius": radius,
        "edge_rms": rms,
        "circularity": circularity,
        "crossing_level": level,
    }


def interpolated(ctx):
    """Interpolated-boundary centre (paper fig. 4), X from rows and Y from columns.

    On every line of the blob's selected pixels, each run of pixels above the crossing
    level gets sub-pixel ends ``X1, X2`` from its last pixel above the level and the stored
    pixels outward of it (fig. 4's ``a, b`` and ``c, d``). Then, as in equation (1),
    ``X0 = Σ (X1 + X2)/2 · (X2 − X1) / Σ (X2 − X1)`` over the rows' runs, and ``Y0`` the
    same over vertical runs of the same pixels (the paper's "vertical segments across the
    pixel grid"). All runs at the crossing level count, not only the comparator's. Since
    ``Σ mid·len = Σ (X2² − X1²)/2`` the starts and ends are summed separately.

    Edge models (option ``edge``)
    -----------------------------
    ``"linear"``
        The paper's: the crossing of the level by the straight line between the two pixel
        values, ``X2 = x_b + (v_b − level) / (v_b − v_a)``. Pixel values are the marker
        image *integrated over the pixel area*, so across a sharp edge they form a ramp of
        one pixel's width sampled at pixel centres, and the interpolated crossing is off
        the true edge by up to ±0.09 px depending on the edge's sub-pixel phase
        (e.g. 0.083 px for a pixel 3/4 covered). Over a disk's chords this leaves about
        0.02 px RMS at 8 bits, whatever the bit depth.
    ``"area"`` (default)
        Reads the edge off the area-integrated profile instead: with fills
        ``f = (v − B)/(P − B)`` clipped to [0, 1], the run's last pixel ``b`` and the two
        stored pixels beyond it, ``X2 = x_b − 1/2 + f_b + f_{b+1} + f_{b+2}`` (mirrored at
        the start). It is exact for a straight edge whose ramp (one pixel wide, wider on
        slanted edges) lies within those three pixels and whose pixel before ``b`` is
        fully covered; the crossing level then only decides which pixels form the runs.
        Missing neighbours (image edge, another blob's pixel, a sparse selection mode)
        count as empty, so such runs end at the pixel edge.

    Needs the runs' outer neighbours: use the ``"neighbours"`` selection (the default); its
    3 × 3 ring keeps the partly covered pixels below the selection level.

    Options
    -------
    crossing_fraction : float, default 0.5
        Crossing level as a fraction of the way from each blob's background to its
        plateau.
    crossing_level : float, optional
        A fixed crossing level in raw counts for every blob (instead of the fraction).
    edge : {"area", "linear"}
        Edge model (above).

    Returns
    -------
    xy : (B, 2) float64
    quality : dict
        ``edge_radius`` — mean distance of the interpolated edge points (all run ends, both
        directions) from the centre; ``edge_rms`` — their RMS deviation from that circle;
        ``circularity`` — ``1 − edge_rms / edge_radius`` (1 for a perfect disk; simulated
        sharp disks give ≥ 0.97 at radius ≥ 2 with 4 bits or more, about 0.95 at radius 1;
        two overlapping disks 6 px apart, radius 5, give 0.83); ``crossing_level`` — the
        level used (raw counts).
    """
    return _interpolated(ctx, "interpolated", column_y=True)


def interpolated_rows(ctx):
    """Interpolated-boundary X (as :func:`interpolated`) with equation (1)'s Y.

    ``Y0 = Σ Y_i (X2_i − X1_i) / Σ (X2_i − X1_i)`` over the interpolated row chords.
    Options and quality as for :func:`interpolated`.
    """
    return _interpolated(ctx, "interpolated-rows", column_y=False)
