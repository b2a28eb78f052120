"""The forward model of the ``model`` estimator: the image of a blurred disk on a pixel
window, and its Jacobian (see :mod:`core.detect.estimators.model` for the model, the
derivatives and the clipping at zero and full scale).

:func:`blurred_disk` is the array code, over a batch of windows of one shape padded by the
widest blob's blur; :func:`evaluate` runs the compiled kernel of
:mod:`core.detect.kernels.model` instead where numba is installed (each blob padded by its
own blur).
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr

from .coverage import pixel_coverage

__all__ = ["blurred_disk", "coverage_derivatives", "evaluate"]


def coverage_derivatives(px, py, x0, y0, r):
    """Exact pixel coverage of a disk and its derivatives wrt ``x0``, ``y0`` and ``r``.

    Parameters
    ----------
    px, py : array_like
        Pixel centres (broadcast together with ``x0, y0, r``).
    x0, y0, r : array_like
        Disk centre and radius.

    Returns
    -------
    cov, d_x0, d_y0, d_r : ndarray
        Coverage in [0, 1] and its partial derivatives (per pixel of shift / radius).
    """
    px = np.asarray(px, dtype=np.float64)
    py = np.asarray(py, dtype=np.float64)
    cov = pixel_coverage(px, py, x0, y0, r)
    xa = px - x0 - 0.5
    ya = py - y0 - 0.5
    r = np.asarray(r, dtype=np.float64)
    d_x0 = d_y0 = d_r = 0.0
    for xs, ys, sign in ((xa + 1, ya + 1, 1), (xa, ya + 1, -1), (xa + 1, ya, -1), (xa, ya, 1)):
        chord_x = np.sqrt(np.maximum(r * r - xs * xs, 0.0))
        chord_y = np.sqrt(np.maximum(r * r - ys * ys, 0.0))
        fx = np.sign(ys) * np.minimum(np.abs(ys), chord_x)
        fy = np.sign(xs) * np.minimum(np.abs(xs), chord_y)
        arc = np.arcsin(np.minimum(np.abs(ys) / r, 1.0)) - np.arccos(np.minimum(np.abs(xs) / r, 1.0))
        fr = np.sign(xs) * np.sign(ys) * r * np.maximum(arc, 0.0)
        d_x0 = d_x0 - sign * fx
        d_y0 = d_y0 - sign * fy
        d_r = d_r + sign * fr
    return cov, d_x0, d_y0, d_r


def _kernel(sigma, half):
    """Sampled normalised Gaussians ``(G, 2 half + 1)`` and their derivative wrt σ."""
    k = np.arange(-half, half + 1, dtype=np.float64)
    s = np.maximum(sigma, 1e-3)[:, None]
    e = np.exp(-0.5 * (k / s) ** 2)
    de = e * k * k / s**3
    total = e.sum(axis=1, keepdims=True)
    g = e / total
    dg = (de - g * de.sum(axis=1, keepdims=True)) / total
    return g, dg


def _conv(img, gy, gx, half):
    """Separable 'valid' convolution of ``(G, H + 2h, W + 2h)`` with per-blob kernels."""
    n = 2 * half + 1
    h = img.shape[1] - 2 * half
    w = img.shape[2] - 2 * half
    rows = sum(gy[:, k, None, None] * img[:, k : k + h, :] for k in range(n))
    return sum(gx[:, k, None, None] * rows[:, :, k : k + w] for k in range(n))


def _half_width(sigma):
    top = float(np.max(sigma)) if np.size(sigma) else 0.0
    return int(np.ceil(4.0 * top)) if top > 0 else 0


def blurred_disk(px0, py0, shape, theta, *, fit_blur, half=None):
    """Model image and Jacobian on pixel windows, for a batch of blobs.

    Parameters
    ----------
    px0, py0 : (G,) int arrays
        Column and row of each window's top-left pixel.
    shape : (int, int)
        Window ``(h, w)``.
    theta : (G, 5) or (G, 6) float array
        ``x0, y0, r, amplitude, background[, σ]``.
    fit_blur : bool
        ``theta[:, 5]`` is a fitted σ (adds a Jacobian column).

    Returns
    -------
    model : (G, h·w) ndarray
    jac : (G, h·w, P) ndarray
        ``∂model/∂theta``.
    """
    g_n = len(theta)
    h, w = shape
    sigma = theta[:, 5] if theta.shape[1] > 5 else np.zeros(g_n)
    half = _half_width(sigma) if half is None else half
    ys = py0[:, None, None] + np.arange(-half, h + half)[None, :, None]
    xs = px0[:, None, None] + np.arange(-half, w + half)[None, None, :]
    x0, y0, r = (theta[:, j, None, None] for j in range(3))
    cov, d_x, d_y, d_r = coverage_derivatives(xs, ys, x0, y0, r)
    cov, d_x, d_y, d_r = (np.broadcast_to(a, (g_n, h + 2 * half, w + 2 * half)) for a in (cov, d_x, d_y, d_r))
    extra = []
    if half:
        g, dg = _kernel(sigma, half)
        if fit_blur:
            extra.append(_conv(cov, dg, g, half) + _conv(cov, g, dg, half))
        cov, d_x, d_y, d_r = (_conv(a, g, g, half) for a in (cov, d_x, d_y, d_r))
    elif fit_blur:
        extra.append(np.zeros((g_n, h, w)))
    amp = theta[:, 3, None, None]
    model = theta[:, 4, None, None] + amp * cov
    cols = [amp * d_x, amp * d_y, amp * d_r, cov, np.ones_like(cov)] + [amp * e for e in extra]
    jac = np.stack([np.broadcast_to(c, (g_n, h, w)) for c in cols], axis=-1)
    return model.reshape(g_n, h * w), jac.reshape(g_n, h * w, len(cols))


def _clipped(model, jac, noise, top):
    """Mean of ``clip(model + n, 0, top)``, ``n ~ N(0, noise²)``, and its Jacobian."""
    alpha = -model / noise
    beta = (top - model) / noise
    phi_a = np.exp(-0.5 * alpha**2) / np.sqrt(2 * np.pi)
    phi_b = np.exp(-0.5 * beta**2) / np.sqrt(2 * np.pi)
    inside = ndtr(beta) - ndtr(alpha)
    mean = model * inside + noise * (phi_a - phi_b) + top * (1.0 - ndtr(beta))
    return mean, jac * inside[..., None]


def evaluate(theta, x_lo, y_lo, shape, opts, top):
    """Model ``(G, h·w)`` and Jacobian ``(G, h·w, P)`` of the blobs of one window shape at
    ``theta`` ``(G, P)``, with the estimator's options (blur fitted, fixed or none; the
    clipping of ``read_noise``); compiled where numba is installed."""
    fit_blur = opts["blur"] is None
    sigma = theta[:, 5] if fit_blur else np.full(len(theta), opts["blur"])
    from ..kernels import model as compiled  # imports numba: only once the model runs

    if compiled.AVAILABLE:
        h, w = shape
        model = np.empty((len(theta), h * w))
        jac = np.empty((len(theta), h * w, 6 if fit_blur else 5))
        compiled.blurred_disks(x_lo.astype(np.int64), y_lo.astype(np.int64), h, w,
                               np.ascontiguousarray(theta), np.ascontiguousarray(sigma),
                               fit_blur, model, jac)
    elif fit_blur:
        model, jac = blurred_disk(x_lo, y_lo, shape, theta, fit_blur=True)
    else:
        full = np.column_stack([theta, sigma])
        model, jac = blurred_disk(x_lo, y_lo, shape, full, fit_blur=False)
    if opts["read_noise"] is not None:
        model, jac = _clipped(model, jac, opts["read_noise"], top)
    return model, jac
