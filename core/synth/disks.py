"""Synthetic marker images: sharp disks integrated exactly over the pixel area.

The simulation behind the accuracy figures (paper fig. 3): a uniformly bright disk of
radius ``r`` centred at ``(x0, y0)`` (pixel-centre convention), each pixel's value the
fraction of its unit square the disk covers (fill factor 1, no blur) times the plateau,
on a background, optionally blurred, with read noise, and quantised by a ``bits``-bit A/D
converter. A 1-bit converter is the comparator itself: ``plateau·coverage > threshold``.

Each pixel's coverage is exact: :func:`core.detect.estimators.coverage.pixel_coverage`,
the estimators' own forward model.
"""


from __future__ import annotations

import numpy as np

from ..detect.estimators.coverage import pixel_coverage
from ..errors import InputError

__all__ = ["disk_coverage", "render_disks", "quantize"]


def disk_coverage(shape, centres, radii) -> np.ndarray:
    """Coverage image ``(H, W)`` of one or more disks (overlaps clipped at 1).

    Parameters
    ----------
    shape : (int, int)
        ``(H, W)``.
    centres : (K, 2) array_like
        Disk centres ``(x, y)`` in pixels.
    radii : float or (K,) array_like
        Radii in pixels (> 0).
    """
    h, w = int(shape[0]), int(shape[1])
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    radii = np.broadcast_to(np.asarray(radii, dtype=np.float64), (len(centres),))
    if np.any(radii <= 0) or not np.all(np.isfinite(radii)):
        raise InputError("disk radii must be positive and finite")
    out = np.zeros((h, w))
    for (x0, y0), r in zip(centres, radii, strict=True):
        xa, xb = max(int(np.floor(x0 - r)) - 1, 0), min(int(np.ceil(x0 + r)) + 2, w)
        ya, yb = max(int(np.floor(y0 - r)) - 1, 0), min(int(np.ceil(y0 + r)) + 2, h)
        if xa >= xb or ya >= yb:
            continue
        gy, gx = np.mgrid[ya:yb, xa:xb]
        out[ya:yb, xa:xb] += pixel_coverage(gx, gy, x0, y0, r)
    return np.minimum(out, 1.0)


def quantize(signal: np.ndarray, bits: int, *, threshold: float | None = None) -> np.ndarray:
    """A/D conversion of a signal in full-scale units ``[0, 1]``.

    ``bits >= 2``: ``round(signal · (2**bits − 1))`` clipped to the range, as uint8 or uint16.
    ``bits == 1``: the comparator, ``signal > threshold`` (default 0.5), as uint8 0/1.
    """
    if bits == 1:
        return (signal > (0.5 if threshold is None else threshold)).astype(np.uint8)
    if not 2 <= bits <= 16:
        raise InputError(f"bits must be 1 to 16; got {bits}")
    top = 2**bits - 1
    q = np.clip(np.rint(signal * top), 0, top)
    return q.astype(np.uint8 if bits <= 8 else np.uint16)


def render_disks(
    shape,
    centres,
    radii,
    *,
    plateau: float = 0.8,
    background: float = 0.0,
    bits: int | None = 8,
    noise: float = 0.0,
    blur_sigma: float = 0.0,
    rng: np.random.Generator | int | None = None,
) -> np.ndarray:
    """Render marker disks like a camera.

    Parameters
    ----------
    shape : (int, int)
        ``(H, W)``.
    centres : (K, 2) array_like
        True centres ``(x, y)``.
    radii : float or (K,) array_like
    plateau, background : float
        Disk and background levels in full-scale units.
    bits : int or None
        A/D bits (1 = comparator at half the plateau above background); None returns the
        float signal.
    noise : float
        Gaussian read-noise sigma in full-scale units.
    blur_sigma : float
        Gaussian optical blur in pixels (0: none).
    rng : Generator or seed
    """
    cov = disk_coverage(shape, centres, radii)
    if blur_sigma > 0:
        import cv2

        cov = cv2.GaussianBlur(cov, (0, 0), blur_sigma, borderType=cv2.BORDER_CONSTANT)
    signal = background + (plateau - background) * cov
    if noise > 0:
        gen = np.random.default_rng(rng)
        signal = signal + gen.normal(0.0, noise, size=signal.shape)
    if bits is None:
        return signal
    return quantize(signal, bits, threshold=background + 0.5 * (plateau - background))
