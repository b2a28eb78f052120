"""An independent disk simulation for the accuracy tests (no code of ``core``).

The project's own simulation (:mod:`core.synth.disks`) draws with the estimators' forward
model (:mod:`core.detect.estimators.coverage`); a figure measured only there could hold
for that one generator. This module rasterises disks another way: each pixel's coverage is
a supersampled count, ``n × n`` sample points per pixel (at ``(i + 1/2)/n`` of its width
and height), and a point is inside when ``(x − x0)² + (y − y0)² < r²``. The count is taken
per sub-row (the chord of the circle at the row's height, then the sample columns inside
it, by integer arithmetic), which is the same count as testing all ``n²`` points. The
coverage error is below about ``2/n`` per pixel (a few ``1/n²`` per sub-row, and the
sub-rows' midpoint rule).

Pixel convention (docs/architecture.md): the centre of pixel ``[row i, column j]`` is at
``(x, y) = (j, i)``; it spans ``[j − 1/2, j + 1/2] × [i − 1/2, i + 1/2]``.

:func:`wide_draw` lays out a field: ``n`` disks on a square grid of cells far apart, each
with its own centre phase uniform over the pixel and its own radius uniform in
``[r_lo, r_hi]``; :func:`wide_field` renders one (cached: the test modules of a session
share it). :func:`binary_image` is the comparator at half coverage (1 bit),
:func:`grey_image` and :func:`quantise` a ``bits``-bit A/D conversion of
``plateau · coverage`` plus optional read noise.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = ["BANDS", "CASES", "supersampled_coverage", "wide_draw", "wide_field", "band_field",
           "binary_image", "grey_image", "quantise"]

#: the radius bands of the accuracy figures: "radius 3" is drawn uniformly in 2.5–3.5 px
BANDS = {2: (1.5, 2.5), 3: (2.5, 3.5), 4: (3.5, 4.5), 5: (4.5, 5.5), 10: (9.5, 10.5)}
#: cases per figure
CASES = 5000


def supersampled_coverage(shape, centres, radii, *, n: int = 256) -> np.ndarray:
    """Coverage image ``(H, W)`` of disks from ``n × n`` point samples per pixel.

    Every sub-row of every disk at once: the sample columns inside the chord form one
    run of global column indices ``k_lo .. k_hi`` (sample ``k`` at ``x = −1/2 + (k + 1/2)/n``),
    which adds ``n`` to each pixel it spans and the partial counts to its two end pixels.
    Overlapping disks add up (clipped at 1). Returns float64 in [0, 1].
    """
    h, w = int(shape[0]), int(shape[1])
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    radii = np.broadcast_to(np.asarray(radii, dtype=np.float64), (len(centres),))
    size = h * (w + 1)
    counts = np.zeros(size)
    full = np.zeros(size)
    for chunk in range(0, len(centres), 500):
        c, r = centres[chunk : chunk + 500], radii[chunk : chunk + 500]
        _count(c[:, 0], c[:, 1], r, h, w, n, counts, full)
    counts = counts.reshape(h, w + 1) + n * np.cumsum(full.reshape(h, w + 1), axis=1)
    return np.minimum(counts[:, :w] / float(n * n), 1.0)


def _count(x0, y0, radii, h, w, n, counts, full):
    """Add the sample counts of disks to ``counts`` (end pixels of each sub-row's run) and
    ``full`` (a difference along the row of the pixels the run spans whole), in place."""
    # global sub-row g at y = −1/2 + (g + 1/2)/n; those strictly inside the circle's extent
    g_lo = np.maximum(np.floor((y0 - radii + 0.5) * n - 0.5).astype(np.int64) + 1, 0)
    g_hi = np.minimum(np.ceil((y0 + radii + 0.5) * n - 0.5).astype(np.int64) - 1, h * n - 1)
    rows = np.maximum(g_hi - g_lo + 1, 0)
    disk = np.repeat(np.arange(len(x0)), rows)
    g = g_lo[disk] + np.arange(len(disk)) - np.repeat(np.cumsum(rows) - rows, rows)
    q = radii[disk] ** 2 - (-0.5 + (g + 0.5) / n - y0[disk]) ** 2
    keep = q > 0
    row, disk, half = g[keep] // n, disk[keep], np.sqrt(q[keep])
    # inside the open chord (x0 − half, x0 + half): k_lo <= k <= k_hi
    k_lo = np.floor((x0[disk] - half + 0.5) * n - 0.5).astype(np.int64) + 1
    k_hi = np.ceil((x0[disk] + half + 0.5) * n - 0.5).astype(np.int64) - 1
    k_lo, k_hi = np.maximum(k_lo, 0), np.minimum(k_hi, w * n - 1)
    keep = k_lo <= k_hi
    row, k_lo, k_hi = row[keep], k_lo[keep], k_hi[keep]
    p_lo, p_hi = k_lo // n, k_hi // n
    one = p_lo == p_hi
    # on a (h, w + 1) grid: the end pixels' partial counts, and the full pixels between
    # them as a difference along the row (+1 at p_lo + 1, −1 at p_hi)
    base = row * (w + 1)
    idx = np.concatenate([base + p_lo, base[~one] + p_hi[~one]])
    val = np.concatenate([np.where(one, k_hi - k_lo + 1, n - k_lo % n), k_hi[~one] % n + 1])
    size = len(counts)
    counts += np.bincount(idx, weights=val, minlength=size)
    span = ~one & (p_hi > p_lo + 1)
    full += np.bincount(base[span] + p_lo[span] + 1, minlength=size)
    full -= np.bincount(base[span] + p_hi[span], minlength=size)


def wide_draw(count: int, r_lo: float, r_hi: float, *, rng, gap: int = 6):
    """``count`` disks, one per cell of a square grid, with random phases and radii.

    Returns
    -------
    shape : (int, int)
        ``(H, W)`` of the image that holds them (every disk at least ``gap − 1`` px from
        its neighbours, edge to edge, and ``gap`` from the image edge).
    centres : (count, 2) float64
        ``(x, y)``: cell centre plus a phase uniform in ``[−1/2, 1/2)²``.
    radii : (count,) float64
        Uniform in ``[r_lo, r_hi]``.
    """
    rng = np.random.default_rng(rng)
    pitch = int(np.ceil(2 * r_hi)) + gap
    side = int(np.ceil(np.sqrt(count)))
    k = np.arange(count)
    cells = np.column_stack([k % side, k // side]) * pitch + pitch
    centres = cells + rng.uniform(-0.5, 0.5, (count, 2))
    radii = rng.uniform(r_lo, r_hi, count)
    size = (side + 1) * pitch
    return (size, size), centres, radii


@lru_cache(maxsize=None)
def wide_field(r_lo: float, r_hi: float, count: int = 5000, seed: int = 0, gap: int = 8,
               n: int = 256):
    """:func:`wide_draw` rendered: ``(centres, radii, coverage)``, read-only arrays."""
    shape, centres, radii = wide_draw(count, r_lo, r_hi, rng=seed, gap=gap)
    cov = supersampled_coverage(shape, centres, radii, n=n)
    for a in (centres, radii, cov):
        a.flags.writeable = False
    return centres, radii, cov


def band_field(radius: int, count: int = CASES):
    """:func:`wide_field` of the band of ``radius`` (:data:`BANDS`), its own fixed seed."""
    lo, hi = BANDS[radius]
    return wide_field(lo, hi, count, seed=1000 + radius)


def binary_image(shape, centres, radii, *, n: int = 256) -> np.ndarray:
    """The comparator at half coverage: uint8 1 where a disk covers more than half."""
    cov = supersampled_coverage(shape, centres, radii, n=n)
    return (cov > 0.5).astype(np.uint8)


def quantise(coverage, bits: int, *, plateau: float = 0.8, background: float = 0.0,
             noise: float = 0.0, rng=None):
    """``round((background + (plateau − background) · coverage + noise) · (2**bits − 1))``
    clipped to the range, as uint8 (``bits`` <= 8) or uint16; levels and the Gaussian
    ``noise`` sigma in full-scale units."""
    signal = background + (plateau - background) * np.asarray(coverage, dtype=np.float64)
    if noise > 0:
        signal = signal + np.random.default_rng(rng).normal(0.0, noise, signal.shape)
    top = 2**bits - 1
    q = np.clip(np.rint(signal * top), 0, top)
    return q.astype(np.uint8 if bits <= 8 else np.uint16)


def grey_image(shape, centres, radii, bits: int, *, plateau: float = 0.8, noise: float = 0.0,
               rng=None, n: int = 256):
    """:func:`quantise` of the supersampled coverage of disks."""
    cov = supersampled_coverage(shape, centres, radii, n=n)
    return quantise(cov, bits, plateau=plateau, noise=noise, rng=rng)
