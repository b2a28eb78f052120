"""``model``: least-squares fit of a (blurred) disk image to the grey values of a blob.

Beyond the paper (issue 2). Each marker image is fitted, in raw counts, by

    ``μ_i = background + amplitude · (G_σ ⊛ C)(x_i, y_i)``,

``C(px, py) = pixel_coverage(px, py, x0, y0, r)`` the exact fraction of the unit pixel the
disk covers (:func:`core.synth.disks.pixel_coverage`) and ``G_σ`` a Gaussian blur sampled
on the pixel grid and normalised, truncated at ``ceil(4σ)`` pixels — the discrete blur of
:func:`core.synth.disks.render_disks` (``cv2.GaussianBlur``); ``σ = 0`` is the sharp disk.
Parameters per blob: ``(x0, y0, r, amplitude, background)`` and, with ``blur=None``,
``σ``. Minimising the plain sum of squares is the maximum-likelihood estimate under
additive white Gaussian read noise, so for sharp disks the centre reaches the Cramér–Rao
bound of :mod:`core.detect.estimators.crb`.

Pixels fitted
-------------
The image is read directly (``ctx.image.data``) in a window: the blob's comparator
bounding box grown by ``margin`` pixels (default 2: for a sharp disk about the
"neighbours" selection — the above-level region plus one pixel — and one more ring, so
every pixel the disk touches and some background are in). Pixels that the "neighbours"
data selector assigned to *another* blob are left out, so adjacent markers do not pull
each other, and so are pixels outside the image (a blob cut by the image edge is fitted
on its visible part; its centre may then lie outside the image). The ``selection``
argument of :func:`~core.detect.detect_markers` does not change these pixels. The model
is evaluated on exactly the pixels used, so cutting the window adds no bias; a strongly
blurred marker whose tails reach beyond the window only loses some information.

Clipping at zero
----------------
On a zero background, read noise drives half of the background pixels below zero and the
A/D converter clips them to 0, so their mean is ``≈ σ/√(2π)`` instead of 0 and faint edge
pixels are compressed likewise. With ``read_noise=σ`` (raw counts) the model is the mean of
the clipped signal, ``E[clip(μ + n, 0, top)] = μ (Φ(β) − Φ(α)) + σ (φ(α) − φ(β)) +
top (1 − Φ(β))`` with ``α = −μ/σ``, ``β = (top − μ)/σ``, which removes that bias (and
handles saturated plateaus); by default the plain linear model is used — the clipping
shifts the fitted background by ``≈ 0.4 σ`` but, being the same for every pixel edge around
the disk, biases the centre very little (see the tests for the measured effect).

Algorithm
---------
Levenberg–Marquardt (Marquardt's diagonal scaling), vectorised over all blobs of equal
window size, with analytic derivatives of the coverage: with ``F(x, y)`` the disk area in
``[0, x] × [0, y]`` (odd in ``x`` and ``y``), ``∂F/∂x = sgn(y) min(|y|, √(r² − x²))`` (the
chord length), ``∂F/∂y`` likewise and ``∂F/∂r = sgn(x) sgn(y) r max(0, asin(min(|y|/r, 1)) −
acos(min(|x|/r, 1)))`` (the arc length inside the rectangle). The start is the
background-subtracted weighted centroid of the window with ``r = √(Σ(v − b)/(π a))``.

Options (``detect_markers(method="model", **options)``)
-------------------------------------------------------
blur : None, 0 or float
    Gaussian blur σ in pixels: None (default) fits it (start ``blur_start``), 0 fits the
    sharp disk (2–3 × faster), a positive value holds it fixed. A sharp model on blurred
    images is biased (0.03 px RMS for σ = 0.7 px at radius 5), while fitting σ on sharp
    images costs no accuracy (σ heads to 0, where its effect on the centre vanishes).
blur_start : float
    Start σ when fitting it (default 0.8).
margin : int
    Pixels around the bounding box (default 2).
read_noise : float or None
    Read-noise σ in raw counts to model clipping at 0 and full scale (default None).
max_iter : int
    Iteration limit (default 50).
tol : float
    Convergence: centre and radius steps below this, in pixels (default 1e-6).

Quality
-------
residual
    RMS fit residual in units of the fitted amplitude (≈ noise/amplitude for a good fit;
    touching or distorted markers give much more).
radius, amplitude, background, blur
    Fitted ``r`` (pixels), amplitude and background (raw counts), ``σ`` (pixels).
sigma_x, sigma_y
    Standard errors of ``x0, y0`` from ``s² (JᵀJ)⁻¹``, ``s²`` the given ``read_noise``² (+ 1/12
    LSB²) or else the residual variance of the pixels the clipping at 0 and full scale
    does not reach.
converged
    The iteration met ``tol`` within ``max_iter``.
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr

from ...errors import InputError
from .coverage import pixel_coverage

__all__ = ["model_fit", "coverage_derivatives", "blurred_disk"]

_OPTIONS = ("blur", "blur_start", "margin", "read_noise", "max_iter", "tol")
_MIN_RADIUS = 0.05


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


def _options(ctx):
    opts = dict(ctx.options)
    unknown = set(opts) - set(_OPTIONS)
    if unknown:
        raise InputError(
            f"unknown option(s) {sorted(unknown)} for method 'model'; it accepts {list(_OPTIONS)}"
        )
    blur = opts.get("blur")
    if blur is not None and not (np.isfinite(blur) and blur >= 0):
        raise InputError(f"blur must be None (fit it), 0 (sharp) or a sigma > 0 in pixels; got {blur}")
    noise = opts.get("read_noise")
    if noise is not None and not (np.isfinite(noise) and noise > 0):
        raise InputError(f"read_noise must be a positive sigma in raw counts or None; got {noise}")
    margin = opts.get("margin", 2)
    if int(margin) != margin or margin < 0:
        raise InputError(f"margin must be a non-negative integer number of pixels; got {margin}")
    return {
        "blur": None if blur is None else float(blur),
        "blur_start": float(opts.get("blur_start", 0.8)),
        "margin": int(margin),
        "read_noise": noise,
        "max_iter": int(opts.get("max_iter", 50)),
        "tol": float(opts.get("tol", 1e-6)),
    }


def model_fit(ctx):
    """Centres from a least-squares fit of a disk image to each blob's grey values.

    See the module docstring for the model, the pixels used, the options and the quality
    figures.

    Parameters
    ----------
    ctx : BlobContext

    Returns
    -------
    xy : (B, 2) float64
        Fitted centres; NaN where the fit left the blob's window (dropped by the caller).
    quality : dict of (B,) arrays
        ``residual``, ``radius``, ``amplitude``, ``background``, ``blur``, ``sigma_x``,
        ``sigma_y``, ``converged``.
    """
    opts = _options(ctx)
    data = ctx.image.data
    n = ctx.n_blobs
    img_h, img_w = data.shape
    pix = ctx.pixels("neighbours")
    box = ctx.segments.blob_bboxes()
    m = opts["margin"]
    x_lo, y_lo = np.maximum(box[:, 0] - m, 0), np.maximum(box[:, 1] - m, 0)
    x_hi, y_hi = np.minimum(box[:, 2] + m, img_w - 1), np.minimum(box[:, 3] + m, img_h - 1)
    # owner of every selected pixel, looked up by raster key
    key = pix.y * np.int64(img_w) + pix.x
    order = np.argsort(key, kind="stable")
    owner_key, owner = key[order], pix.blob[order]
    n_par = 6 if opts["blur"] is None else 5
    theta = np.full((n, n_par), np.nan)
    out = {k: np.full(n, np.nan) for k in ("residual", "sigma_x", "sigma_y")}
    converged = np.zeros(n, dtype=bool)
    hw = np.column_stack([y_hi - y_lo + 1, x_hi - x_lo + 1])
    bucket = -(-hw // 4) * 4  # windows padded to multiples of 4 so that sizes batch together
    for shape, idx in _batches(bucket):
        h, w = shape
        gy = y_lo[idx, None, None] + np.arange(h)[None, :, None]
        gx = x_lo[idx, None, None] + np.arange(w)[None, None, :]
        valid = (gy <= y_hi[idx, None, None]) & (gx <= x_hi[idx, None, None])
        values = data[np.minimum(gy, img_h - 1), np.minimum(gx, img_w - 1)].astype(np.float64)
        k = np.broadcast_to(gy * np.int64(img_w) + gx, valid.shape)
        pos = np.clip(np.searchsorted(owner_key, k), 0, max(len(owner_key) - 1, 0))
        if len(owner_key):
            taken = (owner_key[pos] == k) & (owner[pos] != idx[:, None, None])
            valid &= ~taken
        mask = valid.reshape(len(idx), h * w).astype(np.float64)
        values = np.where(valid, values, 0.0).reshape(len(idx), h * w)
        start = _start(values, mask, gx, gy, pix.background[idx], pix.plateau[idx], opts, n_par)
        fit = _levenberg_marquardt(values, mask, x_lo[idx], y_lo[idx], (h, w), start, opts, ctx)
        theta[idx], res, sx, sy, conv = fit
        out["residual"][idx], out["sigma_x"][idx], out["sigma_y"][idx] = res, sx, sy
        converged[idx] = conv
    xy = theta[:, :2].copy()
    xy[_left_window(xy, theta[:, 2], box, m, (img_h, img_w))] = np.nan
    outside = np.isnan(xy[:, 0])
    quality = {
        "residual": out["residual"],
        "radius": theta[:, 2],
        "amplitude": theta[:, 3],
        "background": theta[:, 4],
        "blur": theta[:, 5] if n_par == 6 else np.full(n, opts["blur"]),
        "sigma_x": out["sigma_x"],
        "sigma_y": out["sigma_y"],
        "converged": converged & ~outside,
    }
    return xy, quality


#: Most window cells one batch of fits holds (each cell costs some 20 float64 arrays of
#: the model and its Jacobian, more with the blur's padding): bounded memory, and a blob
#: whose fitted blur grows wide widens the convolutions of its own batch only.
_BATCH_CELLS = 1 << 14


def _batches(bucket):
    """``((h, w), idx)`` of the blobs of each window shape ``bucket`` ``(B, 2)``, in chunks
    of at most :data:`_BATCH_CELLS` cells (in blob order)."""
    for shape in np.unique(bucket, axis=0):
        idx = np.flatnonzero(np.all(bucket == shape, axis=1))
        h, w = int(shape[0]), int(shape[1])
        step = max(1, _BATCH_CELLS // (h * w))
        for start in range(0, len(idx), step):
            yield (h, w), idx[start:start + step]


def _left_window(xy, radius, box, margin, shape):
    """Fits whose centre left the blob's box grown by the margin (by ``r`` at image edges)."""
    h, w = shape
    reach = margin + 0.5
    x_lo = box[:, 0] - reach - np.where(box[:, 0] == 0, radius, 0.0)
    y_lo = box[:, 1] - reach - np.where(box[:, 1] == 0, radius, 0.0)
    x_hi = box[:, 2] + reach + np.where(box[:, 2] == w - 1, radius, 0.0)
    y_hi = box[:, 3] + reach + np.where(box[:, 3] == h - 1, radius, 0.0)
    inside = (xy[:, 0] >= x_lo) & (xy[:, 0] <= x_hi) & (xy[:, 1] >= y_lo) & (xy[:, 1] <= y_hi)
    return ~inside


def _start(values, mask, gx, gy, background, plateau, opts, n_par):
    """Background-subtracted weighted centroid, equivalent radius, amplitude (and σ)."""
    g_n = len(values)
    amp = np.maximum(plateau - background, 1e-9)
    weight = np.maximum(values - background[:, None], 0.0) * mask
    total = weight.sum(axis=1)
    safe = np.where(total > 0, total, 1.0)
    xs = np.broadcast_to(gx, (g_n, gy.shape[1], gx.shape[2])).reshape(g_n, -1)
    ys = np.broadcast_to(gy, (g_n, gy.shape[1], gx.shape[2])).reshape(g_n, -1)
    theta = np.empty((g_n, n_par))
    theta[:, 0] = (weight * xs).sum(axis=1) / safe
    theta[:, 1] = (weight * ys).sum(axis=1) / safe
    theta[:, 2] = np.maximum(np.sqrt(total / (np.pi * amp)), 0.5)
    theta[:, 3] = amp
    theta[:, 4] = background
    if n_par == 6:
        theta[:, 5] = opts["blur_start"]
    return theta


def _evaluate(theta, x_lo, y_lo, shape, opts, top):
    if opts["blur"] is None:
        model, jac = blurred_disk(x_lo, y_lo, shape, theta, fit_blur=True)
    else:
        full = np.column_stack([theta, np.full(len(theta), opts["blur"])])
        model, jac = blurred_disk(x_lo, y_lo, shape, full, fit_blur=False)
    if opts["read_noise"] is not None:
        model, jac = _clipped(model, jac, opts["read_noise"], top)
    return model, jac


def _constrain(theta, shape):
    theta[:, 2] = np.maximum(theta[:, 2], _MIN_RADIUS)
    if theta.shape[1] > 5:
        # a blur wider than the window is not identifiable from it
        theta[:, 5] = np.clip(theta[:, 5], 0.0, 0.5 * min(shape))
    return theta


def _noise_variance(model, res, mask, cost, n_eff, n_par, opts, image, top):
    """Per-blob noise variance for the standard errors.

    The given ``read_noise`` (plus ``1/12`` LSB² for integer images); otherwise the residual
    variance of the pixels whose model lies 3 residual-sigmas inside ``(0, top)``, since
    clipped pixels (a zero background) have less scatter than the noise.
    """
    if opts["read_noise"] is not None:
        lsb = 1.0 / 12.0 if image.data.dtype.kind in "ui" else 0.0
        return np.full(len(model), opts["read_noise"] ** 2 + lsb)
    s_all = np.sqrt(cost / np.maximum(n_eff - n_par, 1.0))[:, None]
    free = (mask > 0) & (model > 3 * s_all) & (model < top - 3 * s_all)
    n_free = free.sum(axis=1)
    s2_free = np.where(free, res * res, 0.0).sum(axis=1) / np.maximum(n_free - n_par, 1.0)
    return np.where(n_free > 2 * n_par, s2_free, s_all[:, 0] ** 2)


def _levenberg_marquardt(values, mask, x_lo, y_lo, shape, theta, opts, ctx):
    """Batched Levenberg–Marquardt over the blobs of one window size."""
    top = float(ctx.image.full_scale)
    g_n, n_par = theta.shape
    lam = np.full(g_n, 1e-3)
    model, jac = _evaluate(theta, x_lo, y_lo, shape, opts, top)
    res = (values - model) * mask
    cost = np.einsum("gn,gn->g", res, res)
    done = np.zeros(g_n, dtype=bool)
    for _ in range(opts["max_iter"]):
        act = np.flatnonzero(~done)
        if len(act) == 0:
            break
        ja = jac[act] * mask[act, :, None]
        normal = np.einsum("gnp,gnq->gpq", ja, ja)
        grad = np.einsum("gnp,gn->gp", ja, res[act])
        diag = np.maximum(np.einsum("gpp->gp", normal), 1e-12)
        damped = normal + lam[act, None, None] * (diag[:, :, None] * np.eye(n_par))
        step = np.linalg.solve(damped, grad[..., None])[..., 0]
        if n_par > 5:  # trust region for the blur: its curvature changes quickly
            step[:, 5] = np.clip(step[:, 5], -0.5, 0.5)
        trial = _constrain(theta[act] + step, shape)
        m_t, j_t = _evaluate(trial, x_lo[act], y_lo[act], shape, opts, top)
        r_t = (values[act] - m_t) * mask[act]
        c_t = np.einsum("gn,gn->g", r_t, r_t)
        better = np.isfinite(c_t) & (c_t <= cost[act])
        acc = act[better]
        moved = np.max(np.abs(trial[better, :3] - theta[acc, :3]), axis=1)
        theta[acc], model[acc], jac[acc], res[acc], cost[acc] = (
            trial[better], m_t[better], j_t[better], r_t[better], c_t[better]
        )
        lam[acc] = np.maximum(lam[acc] / 3.0, 1e-9)
        lam[act[~better]] *= 8.0
        done[acc[moved < opts["tol"]]] = True
        done[lam > 1e12] = True
    n_eff = mask.sum(axis=1)
    jm = jac * mask[:, :, None]
    cov = np.linalg.pinv(np.einsum("gnp,gnq->gpq", jm, jm))
    residual = np.sqrt(cost / np.maximum(n_eff, 1.0)) / np.abs(theta[:, 3])
    s2 = _noise_variance(model, res, mask, cost, n_eff, n_par, opts, ctx.image, top)
    sx = np.sqrt(np.maximum(cov[:, 0, 0], 0.0) * s2)
    sy = np.sqrt(np.maximum(cov[:, 1, 1], 0.0) * s2)
    return theta, residual, sx, sy, done
