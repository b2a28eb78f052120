"""Camera frames a marker processor meets by accident, with their thresholds (issue 16).

A camera that looks at a window, a lamp or a lit floor, or runs with a wrong exposure,
produces frames no marker scene does. Each is a :class:`Frame`: a 1600 × 1200 image (the
size of the real uEye frames of ``../shared/data/images``), the comparator level it is to
be processed at and its markers' true centres and radii. :func:`frames` builds them by
name, seeded:

``markers`` (the reference: 60 markers of radius 3–5 px on a dark floor with noise),
``gradient`` (a floor rising from 0 to 0.9 of the threshold across the image),
``background 0.2`` … ``0.9`` (a uniform floor at that fraction of the threshold),
``lamps`` (three saturated lamps with blooming halos, a lit window and a lit floor
gradient: about 580 000 pixels above the threshold 60, regions hundreds of pixels wide),
``saturated`` (large saturated regions), ``speckles`` (5 000 one- to two-pixel speckles),
``all above`` (every pixel above the threshold), ``lines`` (one-pixel-wide lines across
the frame), ``12-bit``, ``16-bit`` and ``colour`` versions of ``lamps``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .disks import render_disks

__all__ = ["SHAPE", "FRAME_NAMES", "Frame", "frames"]

SHAPE = (1200, 1600)


class Frame(NamedTuple):
    """An adversarial frame: ``image`` (H, W) or (H, W, 3), the ``threshold`` to process it
    at (raw counts), and the true ``centres`` ``(N, 2)`` (x right, y down) and ``radii``
    ``(N,)`` (px) of its markers; some may lie inside a lamp, a window or a saturated
    region and cannot be found."""

    image: np.ndarray
    threshold: float
    centres: np.ndarray
    radii: np.ndarray


def _noise(rng, shape, sigma):
    return rng.normal(0.0, sigma, shape)


def _markers(rng, shape, n=60, plateau=200.0):
    """Marker centres well apart and their radii, plus their coverage times ``plateau``."""
    h, w = shape
    pts = []
    while len(pts) < n:
        p = rng.uniform([20, 20], [w - 20, h - 20])
        if all(np.hypot(*(p - q)) > 30 for q in pts):
            pts.append(p)
    radii = rng.uniform(3.0, 5.0, n)
    disks = render_disks(shape, np.array(pts), radii, plateau=1.0, bits=None)
    return np.array(pts), radii, plateau * disks


def _to8(signal):
    return np.clip(np.rint(signal), 0, 255).astype(np.uint8)


def frame_markers(rng, shape=SHAPE):
    pts, radii, disks = _markers(rng, shape)
    return _to8(disks + _noise(rng, shape, 2.5)), 100.0, pts, radii


def frame_gradient(rng, shape=SHAPE, threshold=100.0):
    pts, radii, disks = _markers(rng, shape)
    floor = np.linspace(0.0, 0.9 * threshold, shape[1])[None, :]
    return _to8(np.maximum(disks, floor) + _noise(rng, shape, 2.0)), threshold, pts, radii


def frame_background(rng, fraction, shape=SHAPE, threshold=100.0):
    pts, radii, disks = _markers(rng, shape)
    floor = fraction * threshold
    return _to8(np.maximum(disks, floor) + _noise(rng, shape, 2.0)), threshold, pts, radii


def frame_lamps(rng, shape=SHAPE):
    """Lamps with blooming halos, a lit window and a lit floor, a few markers: threshold 60."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    floor = 25.0 + 45.0 * (yy / h) ** 2  # lit from below: 25 at the top, 70 at the bottom
    signal = floor + 8.0 * np.sin(xx / 37.0) * np.cos(yy / 53.0)  # texture
    for cx, cy, r in ((300, 250, 90), (900, 200, 60), (1350, 700, 140)):
        d = np.hypot(xx - cx, yy - cy)
        signal = np.maximum(signal, np.where(d < r, 255.0, 255.0 * np.exp(-(d - r) / 40.0)))
    signal[500:760, 150:600] = np.maximum(signal[500:760, 150:600], 140.0)  # a window
    pts, radii, disks = _markers(rng, shape, n=20)
    signal = np.maximum(signal, disks)
    return _to8(signal + _noise(rng, shape, 2.0)), 60.0, pts, radii


def frame_saturated(rng, shape=SHAPE):
    h, w = shape
    pts, radii, disks = _markers(rng, shape)
    signal = disks + 10.0
    signal[100:400, 100:700] = 255.0
    signal[600:1100, 900:1500] = 255.0
    signal[700:720, :] = 255.0
    return _to8(signal + _noise(rng, shape, 2.0)), 100.0, pts, radii


def frame_speckles(rng, shape=SHAPE, n=5000):
    h, w = shape
    pts, radii, disks = _markers(rng, shape)
    signal = disks + _noise(rng, shape, 2.0) + 5.0
    y = rng.integers(0, h - 2, n)
    x = rng.integers(0, w - 2, n)
    size = rng.integers(1, 3, n)
    for dy in range(2):
        for dx in range(2):
            m = (dy < size) & (dx < size)
            signal[y[m] + dy, x[m] + dx] = rng.uniform(120, 255, int(m.sum()))
    return _to8(signal), 100.0, pts, radii


def frame_all_above(rng, shape=SHAPE):
    return _to8(150.0 + _noise(rng, shape, 3.0)), 100.0, np.zeros((0, 2)), np.zeros(0)


def frame_lines(rng, shape=SHAPE):
    h, w = shape
    pts, radii, disks = _markers(rng, shape)
    signal = disks + 8.0
    signal[::40, :] = 200.0  # horizontal lines
    signal[:, ::50] = 200.0  # vertical lines: one grid
    yy = np.arange(h)
    for k in range(5):  # diagonals
        xs = (yy + 300 * k) % w
        signal[yy, xs] = 220.0
    return _to8(signal + _noise(rng, shape, 2.0)), 100.0, pts, radii


def frame_deep(rng, bits):
    image, threshold, pts, radii = frame_lamps(rng)
    scale = (2**bits - 1) / 255.0
    deep = np.rint(image.astype(np.float64) * scale).astype(np.uint16)
    return deep, threshold * scale, pts, radii


def frame_colour(rng):
    image, threshold, pts, radii = frame_lamps(rng)
    tint = image[:, :, None].astype(np.int16) + np.array([0, 1, 2], np.int16)
    return np.clip(tint, 0, 255).astype(np.uint8), threshold, pts, radii


_MAKERS = {
    "markers": frame_markers,
    "gradient": frame_gradient,
    "background 0.2": lambda r: frame_background(r, 0.2),
    "background 0.5": lambda r: frame_background(r, 0.5),
    "background 0.9": lambda r: frame_background(r, 0.9),
    "lamps": frame_lamps,
    "saturated": frame_saturated,
    "speckles": frame_speckles,
    "all above": frame_all_above,
    "lines": frame_lines,
    "12-bit": lambda r: frame_deep(r, 12),
    "16-bit": lambda r: frame_deep(r, 16),
    "colour": frame_colour,
}

#: names of every adversarial frame, in the order of :func:`frames`
FRAME_NAMES = tuple(_MAKERS)


def frames(names=None) -> dict:
    """Name → :class:`Frame` of every adversarial frame (seeded), or of ``names``."""
    names = list(_MAKERS) if names is None else list(names)
    unknown = [n for n in names if n not in _MAKERS]
    if unknown:
        raise KeyError(f"no adversarial frame named {unknown}; choose from {list(_MAKERS)}")
    return {n: Frame(*_MAKERS[n](np.random.default_rng(7))) for n in names}
