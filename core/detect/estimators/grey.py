"""Centre estimators on grey-scale video (paper section 2.3, fig. 4).

They work on the grey values the camera's data selector stores around each blob
(:func:`core.detect.selection.select_pixels`, reached through ``ctx.pixels()``): CSR arrays of
pixels sorted by blob, then in raster order. Everything is vectorised over blobs
(``np.add.reduceat`` / ``np.bincount`` over those arrays, and one zero-padded grid of
per-blob blocks for the neighbours along rows and columns); there is no loop over blobs.
Where the blobs were cut out as windows in one pass (``ctx.windows_native``),
``weighted`` and ``interpolated`` work on the dense windows instead (same results, to
rounding), which saves deriving the flat pixels.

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
``interpolated``, ``interpolated_rows``
    in :mod:`core.detect.estimators.interpolated`.

References
----------
E. H. Furnée, A. Jobbágy, J. C. Sabel, H. L. J. van Veenendaal, F. Martin,
D. C. W. G. Andriessen: "Marker-referred movement measurement with grey-scale coordinate
extraction for high-resolution real-time 3D at 100 Hz", section 2.3 (equation (1),
fig. 4) and section 3 (the data selector).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ...errors import InputError

__all__ = ["weighted", "weighted_boundary"]


def _check_options(ctx, allowed: tuple[str, ...], name: str) -> dict:
    unknown = sorted(set(ctx.options) - set(allowed))
    if unknown:
        hint = f"its options are: {', '.join(allowed)}" if allowed else "it takes no options"
        raise InputError(
            f"unknown option(s) {', '.join(map(repr, unknown))} for the {name!r} estimator; "
            f"{hint}"
        )
    return ctx.options


def _pixels(ctx):
    """The selected pixels; in ``"boundary"`` mode with the skipped interior restored.

    The boundary selector stores the above-level pixels that have a 4-neighbour below the
    level, plus the below-level ring. A gap on a row between two stored above-level pixels
    of one blob is therefore interior (every pixel in it is above the level with all four
    neighbours above it): it is filled with pixels at the blob's plateau (fill 1). This is
    the paper's boundary method, which "skips (most of) the interior points"; it is exact
    where the interior pixels are fully covered.
    """
    px = ctx.pixels()
    if px.mode != "boundary" or len(px) == 0:
        return px
    b, y, x = px.blob, px.y, px.x
    gap = (b[1:] == b[:-1]) & (y[1:] == y[:-1]) & (x[1:] > x[:-1] + 1)
    i = np.flatnonzero(gap & px.above[:-1] & px.above[1:])
    if len(i) == 0:
        return px
    lengths = x[i + 1] - x[i] - 1
    first = np.repeat(i, lengths)
    step = np.arange(int(lengths.sum())) - np.repeat(np.cumsum(lengths) - lengths, lengths) + 1
    at = np.repeat(i + 1, lengths)  # inserted in order before pixel i + 1: raster order kept
    blob = np.insert(b, at, b[first])
    return replace(
        px,
        y=np.insert(y, at, y[first]),
        x=np.insert(x, at, x[first] + step),
        value=np.insert(px.value, at, px.plateau[b[first]]),
        blob=blob,
        ptr=np.searchsorted(blob, np.arange(px.n_blobs + 1)),
        above=np.insert(px.above, at, True),
    )


def _fills(px):
    """Per-pixel weight ``max(v − B, 0)``, the blob contrast ``P − B`` and the fill (each
    per-pixel array made in place: one temporary at a time on crowded frames)."""
    contrast = px.plateau - px.background
    w = px.background[px.blob]
    np.subtract(px.value, w, out=w)
    np.maximum(w, 0.0, out=w)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(contrast > 0, 1.0 / contrast, 0.0)
    fill = scale[px.blob]
    fill *= w
    return w, contrast, fill


def _clipped_fills(px):
    """Fills ``(v − B)/(P − B)`` clipped to [0, 1] (0 for blobs without contrast)."""
    contrast = px.plateau - px.background
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(contrast > 0, 1.0 / contrast, 0.0)
    fill = px.value * inv[px.blob]
    fill -= (px.background * inv)[px.blob]
    return np.clip(fill, 0.0, 1.0, out=fill)


def _blob_sums(values, ptr):
    """Sum of ``values`` over each blob's slice ``ptr[k]:ptr[k+1]`` (``np.add.reduceat``,
    much faster than ``np.bincount`` on sorted groups; empty blobs give 0)."""
    ext = np.zeros(len(values) + 1)
    ext[:-1] = values
    out = np.add.reduceat(ext, ptr[:-1])
    out[ptr[1:] == ptr[:-1]] = 0.0
    return out


def _weighted_mean(px, w, x, y):
    total = _blob_sums(w, px.ptr)
    with np.errstate(divide="ignore", invalid="ignore"):
        x0 = _blob_sums(w * x, px.ptr) / total
        y0 = _blob_sums(w * y, px.ptr) / total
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
    if ctx.windows_native:
        return _weighted_windows(ctx)
    px = _pixels(ctx)
    w, contrast, _ = _fills(px)
    xy, total = _weighted_mean(px, w, px.x, px.y)
    return xy, {"peak": contrast, "sum": total}


def _cell_coords(size):
    """``(3, S²)`` column, row and 1 of each cell of an ``S × S`` window, flattened."""
    cells = np.empty((3, size, size))
    cells[0] = np.arange(size, dtype=np.float64)
    cells[1] = cells[0, 0][:, None]
    cells[2] = 1.0
    return cells.reshape(3, -1)


def _weighted_windows(ctx):
    """:func:`weighted` on the dense windows (compiled where numba is, else
    :func:`_weighted_arrays`)."""
    n = ctx.n_blobs
    xy = np.full((n, 2), np.nan)
    total, contrast = np.zeros(n), np.zeros(n)
    from ..kernels import windows as compiled  # imports numba: only once a grey estimator runs

    centres = compiled.weighted_windows if compiled.AVAILABLE else _weighted_arrays
    for win in ctx.windows():
        xy[win.blob], total[win.blob] = centres(win)
        contrast[win.blob] = win.plateau - win.background
    return xy, {"peak": contrast, "sum": total}


def _weighted_arrays(win):
    """Weighted centroids ``(K, 2)`` (NaN without weight) and ``Σ w`` ``(K,)`` of a window
    stack: one weight array and one product with the cells' coordinates."""
    k = len(win.blob)
    w = win.values.reshape(k, -1).astype(np.float64)
    w -= win.background[:, None]
    np.maximum(w, 0.0, out=w)
    w *= win.selected.reshape(k, -1)
    sums = np.einsum("ij,kj->ik", w, _cell_coords(win.size))
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = np.where(sums[:, 2:] > 0, win.origin + sums[:, :2] / sums[:, 2:], np.nan)
    return xy, sums[:, 2]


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
    px = _pixels(ctx)
    w, contrast, fill = _fills(px)
    data = ctx.image.data
    n = px.n_blobs
    from ..kernels import windows as compiled  # imports numba: only once grey values are read

    if compiled.AVAILABLE:
        moved = compiled.moved_sums(data, px.y, px.x, px.blob, px.background, fill, w, n)
    else:
        moved = _moved_by_arrays(data, px, w, fill)
    del fill
    xy, total = _weighted_mean(px, w, px.x, px.y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xy += (moved / total).T  # NaN stays NaN where no weight
    return xy, {"peak": contrast, "sum": total}


def _moved_by_arrays(data, px, w, fill):
    """:func:`core.detect.kernels.windows.moved_sums` by the array code, a chunk of pixels
    at a time."""
    n = px.n_blobs
    moved = np.zeros((2, n))  # Σ w·(dx, dy) of each blob's moved pixels
    step = max(_MIN_CHUNK, data.size // _PIXELS_PER_CHUNK_PIXEL)  # bounded temporaries
    for start in range(0, len(fill), step):
        # only partly filled pixels move; full and empty ones keep their centres
        chunk = fill[start:start + step]
        at = start + np.flatnonzero((chunk > 0.0) & (chunk < 1.0))
        dx, dy = _edge_shift(data, px.y[at], px.x[at], px.background[px.blob[at]], fill[at])
        moved[0] += np.bincount(px.blob[at], w[at] * dx, n)
        moved[1] += np.bincount(px.blob[at], w[at] * dy, n)
    return moved


#: Selected pixels :func:`weighted_boundary` looks at a time: one per this many frame
#: pixels, and at least :data:`_MIN_CHUNK` (its temporaries, some 15 float64 arrays of
#: this length, stay below half the frame's bytes).
_PIXELS_PER_CHUNK_PIXEL, _MIN_CHUNK = 256, 1 << 12


def _edge_shift(data, y, x, bg, fill):
    """The shift ``m n`` of the covered part's centroid of partly filled pixels ``(y, x)``
    (see :func:`weighted_boundary`; neighbours outside the image read ``bg``)."""
    h, wd = data.shape
    flat = data.ravel()
    at = y * wd + x
    edge = (x == 0) | (x == wd - 1) | (y == 0) | (y == h - 1)

    def nb(step, off_image):
        v = flat.take(at + step, mode="clip").astype(np.float64)
        if edge.any():
            v = np.where(off_image, bg, v)
        return v

    gx = nb(1, x == wd - 1) - nb(-1, x == 0)
    gy = nb(wd, y == h - 1) - nb(-wd, y == 0)
    norm = np.sqrt(gx * gx + gy * gy)
    with np.errstate(divide="ignore", invalid="ignore"):
        nx = np.where(norm > 0, gx / norm, 0.0)
        ny = np.where(norm > 0, gy / norm, 0.0)
    ax, ay = np.abs(nx), np.abs(ny)
    m = _covered_offset(fill, np.maximum(ax, ay), np.minimum(ax, ay))
    return m * nx, m * ny

