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
Levenberg–Marquardt (Marquardt's diagonal scaling), blob after blob in a compiled kernel
where numba is installed (:mod:`core.detect.kernels.model`), else vectorised over the blobs
of one window size, with analytic derivatives of the coverage: with ``F(x, y)`` the disk area in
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
fit_budget : float
    Model cells the frame's fits may evaluate, per pixel of the frame (default
    :data:`FIT_BUDGET`, 0.08, at least :data:`MIN_FIT_CELLS`, less :data:`BLOB_CELLS` for
    each blob of the frame, and at least :data:`LEAST_FIT_RATE` a pixel; a value given is used as
    it is: 0 fits nothing, ``inf`` has no limit). See Cost.

Cost
----
One evaluation of a blob's model costs a cell per pixel of its window, padded by its
blur's reach (``(h + 2⌈4σ⌉)(w + 2⌈4σ⌉)``); a marker image of radius 4 px takes some 2 000
cells to converge (8 evaluations), some 0.15 ms compiled. A frame of thousands of blobs
(speckles, a lit floor, a lamp's halo) would take seconds, so the frame has a budget of
work, linear in its pixels: 0.08 cells a pixel (153 600 on a 1600 × 1200 frame, some 70
marker images of radius 4.5, some 14 ms; 24 576 on a VGA frame, some 11) and at least
16 384 whatever the frame's size (a small frame's 7 marker images, some 1.5 ms), less 64 cells for
each blob the front end found (:mod:`.budget`: its share of the frame's work), and at
least 1/30 a pixel (64 000 on that frame, some 5 ms: the 25 marker images with the most
signal among thousands of noise blobs). Blobs are fitted in
the order of their signal (the sum of their selected grey values above the background:
marker images before noise), 64 at a time (a window shape after another), each first for
at most :data:`FIRST_PASS` iterations, until the first blob the budget cannot take; the
fits that need more go on once the budget has taken every blob it can. A blob whose one
evaluation would cost more than a sixteenth of the budget is not fitted (and does not
stop the others). Where the budget runs out, the blobs it did not take keep the
background-subtracted weighted centroid of their selected pixels, with ``fitted`` False
(and no ``residual``, ``sigma_x``, ``sigma_y``), fits it stopped are not ``converged``, and
the result's notes say how many; the budget counts cells, not seconds, so the same frame
gives the same centres on any machine. ``benchmarks/bench_adversarial.py`` measures the
time beside one OpenCV pass.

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
    The iteration met ``tol`` within ``max_iter`` (and the budget).
fitted
    The fit ran (see Cost); False: the centre is the blob's weighted centroid.
"""

from __future__ import annotations

import math

import numpy as np

from ...errors import InputError
from .budget import frame_budget
from .model_image import blurred_disk, coverage_derivatives, evaluate
from .model_windows import fit_windows, pixel_owners, signal_moments

__all__ = ["model_fit", "coverage_derivatives", "blurred_disk"]

_OPTIONS = ("blur", "blur_start", "margin", "read_noise", "max_iter", "tol", "fit_budget")

#: Default ``fit_budget``: model cells evaluated per pixel of the frame.
FIT_BUDGET = 0.08
#: The front end's work on one blob (some 5 µs: its selection, background and cheap
#: centre), in model cells (some 75 ns each), taken off the default budget for each blob.
BLOB_CELLS = 64
#: Model cells a frame may evaluate, whatever its size (some 7 marker images of radius 5:
#: a constant of the frame's cost, some 1.5 ms, which a frame of fewer than 200 000 pixels
#: adds to its share of 3 OpenCV passes), before the blobs' share; and per pixel whatever
#: it holds (64 000 cells, some 25 marker images, on a 1600 × 1200 frame).
MIN_FIT_CELLS, LEAST_FIT_RATE = 1 << 14, 1.0 / 30.0
_MIN_RADIUS = 0.05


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
        "fit_budget": opts.get("fit_budget"),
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
    box = ctx.blobs.boxes()
    m = opts["margin"]
    x_lo, y_lo = np.maximum(box[:, 0] - m, 0), np.maximum(box[:, 1] - m, 0)
    x_hi, y_hi = np.minimum(box[:, 2] + m, img_w - 1), np.minimum(box[:, 3] + m, img_h - 1)
    n_par = 6 if opts["blur"] is None else 5
    theta = np.full((n, n_par), np.nan)
    out = {k: np.full(n, np.nan) for k in ("residual", "sigma_x", "sigma_y")}
    converged = np.zeros(n, dtype=bool)
    fitted = np.zeros(n, dtype=bool)
    hw = np.column_stack([y_hi - y_lo + 1, x_hi - x_lo + 1])
    bucket = -(-hw // 4) * 4  # windows padded to multiples of 4 so that sizes batch together
    budget = frame_budget(opts["fit_budget"], img_h * img_w, default=FIT_BUDGET,
                          floor=MIN_FIT_CELLS, method="model", unit="model cells evaluated",
                          blob_share=1.0 / 16.0, blobs=n, per_blob=BLOB_CELLS,
                          least=LEAST_FIT_RATE * img_h * img_w)
    signal, moments = signal_moments(pix, n)
    top = float(ctx.image.full_scale)
    pending = []

    def record(fit):
        blobs = fit.blobs
        theta[blobs], out["residual"][blobs], out["sigma_x"][blobs], out["sigma_y"][blobs], \
            converged[blobs] = fit.summary(ctx.image)
        fitted[blobs] = True

    cells = max(_MIN_BATCH_CELLS, _BATCH_CELLS_PER_PIXEL * img_h * img_w)
    owners = pixel_owners(pix, img_h, img_w)
    for shape, idx in _batches(bucket, np.argsort(-signal, kind="stable"), budget, cells):
        # a first evaluation's cost is the window's and the start blur's: admitted before
        # any window is cut, so that blobs the budget turns away cost nothing more
        take = budget.admit_equal(len(idx), _start_cells(shape, opts, n_par))
        if take == 0:
            continue
        idx = idx[:take]
        values, mask, gx, gy = fit_windows(data, idx, shape, (x_lo, y_lo, x_hi, y_hi), owners)
        start = _start(values, mask, gx, gy, pix.background[idx], pix.plateau[idx], opts, n_par)
        fit = _Fit(values, mask, x_lo[idx], y_lo[idx], shape, start, idx, opts, top)
        fit.iterate(FIRST_PASS, budget)
        record(fit)
        rest = fit.unfinished()
        if rest is not None:
            pending.append(rest)
    # the last batch's windows and state, and the pixels' keys, are not needed again
    owners = fit = values = mask = gx = gy = start = None
    # the slow fits go on while the budget lasts; the others keep their first pass's result
    while pending:
        fit = _Fit.resume(pending.pop(0), budget, opts, top)
        if fit is not None:
            fit.iterate(opts["max_iter"], budget)
            record(fit)
        del fit
    rest = np.flatnonzero(~fitted)
    if len(rest):
        theta[rest] = _unfitted(pix, signal, moments, rest, n_par, opts)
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
        "fitted": fitted,
    }
    return xy, quality


#: Most window cells one batch of fits holds, per pixel of the frame, and at least (each
#: cell costs some 20 float64 arrays of the model and its Jacobian, more with the blur's
#: padding: some 0.6 bytes a frame pixel): memory in proportion to the frame, and a blob
#: whose fitted blur grows wide widens the convolutions of its own batch only.
_BATCH_CELLS_PER_PIXEL, _MIN_BATCH_CELLS = 1.0 / 256.0, 1 << 10

#: Iterations every fit the budget takes gets first; the fits that need more go on once
#: every blob has had these (a fit of noise that does not converge takes no more than
#: its share from the marker images after it).
FIRST_PASS = 12

#: Blobs taken at a time in the order of their signal, while the fit budget lasts.
_PRIORITY_CHUNK = 64


def _cells(theta, shape):
    """Model cells one evaluation of each blob costs: its window padded by its blur."""
    h, w = shape
    if theta.shape[1] < 6:
        return np.full(len(theta), float(h * w))
    half = np.ceil(4.0 * np.maximum(theta[:, 5], 0.0))
    return (h + 2 * half) * (w + 2 * half)


def _start_cells(shape, opts, n_par) -> float:
    """:func:`_cells` of a blob's first evaluation in a window of ``shape``: at the start
    blur (:func:`_start`'s), before any window is cut; the same for every blob of a
    batch."""
    h, w = shape
    if n_par < 6:
        return float(h * w)
    half = math.ceil(4.0 * max(opts["blur_start"], 0.0))
    return (h + 2.0 * half) * (w + 2.0 * half)


def _batches(bucket, order, budget, cells):
    """``((h, w), idx)`` of blobs of one window shape ``bucket`` ``(B, 2)``, in chunks of
    at most ``cells`` cells: blobs in ``order`` (the most signal first) while the
    ``budget`` lasts."""
    first = 0
    while first < len(order) and not budget.spent:
        chunk = order[first:first + _PRIORITY_CHUNK]
        first += len(chunk)
        for batch in _by_shape(bucket, chunk, cells):
            if budget.spent:  # a blob was turned away: the chunk's other shapes wait too
                return
            yield batch


def _by_shape(bucket, blobs, cells):
    """The batches of ``blobs``, of at most ``cells`` cells (one blob at least): one window
    shape after the other, in the order of each shape's first blob; blobs in their given
    order."""
    hw = bucket[blobs].astype(np.int64)
    # one integer a shape, in the order of (h, w): np.unique over rows (axis=0) costs
    # some 30 us a call, over integers a few
    wide = int(hw[:, 1].max()) + 1 if len(hw) else 1
    keys, first, inverse = np.unique(hw[:, 0] * wide + hw[:, 1], return_index=True,
                                     return_inverse=True)
    for s_i in np.argsort(first, kind="stable"):
        h, w = divmod(int(keys[s_i]), wide)
        idx = blobs[inverse == s_i]
        step = max(1, int(cells) // (h * w))
        for start in range(0, len(idx), step):
            yield (h, w), idx[start:start + step]


def _unfitted(pix, signal, moments, blobs, n_par, opts):
    """Parameters of the ``blobs`` the budget did not fit: the background-subtracted
    weighted centroid of each one's selected pixels, its equivalent radius and contrast,
    its background (and the start σ)."""
    signal, background = signal[blobs], pix.background[blobs]
    cx, cy = moments[:, blobs] / np.where(signal > 0, signal, 1.0)
    amp = np.maximum(pix.plateau[blobs] - background, 1e-9)
    theta = np.column_stack([cx, cy, np.sqrt(signal / (np.pi * amp)), amp, background,
                             np.full(len(blobs), opts["blur_start"])][:n_par])
    theta[signal <= 0, :2] = np.nan  # no pixel above the background: no centre
    return theta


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
    """Background-subtracted weighted centroid, equivalent radius, amplitude (and σ);
    compiled where numba is installed (one pass over the cells, no temporaries)."""
    from ..kernels import model as compiled

    g_n = len(values)
    if compiled.AVAILABLE:
        theta = np.empty((g_n, n_par))
        compiled.start_parameters(values, mask, gx[:, 0, 0].astype(np.int64),
                                  gy[:, 0, 0].astype(np.int64), int(gx.shape[2]),
                                  np.ascontiguousarray(background, np.float64),
                                  np.ascontiguousarray(plateau, np.float64),
                                  float(opts["blur_start"]), theta)
        return theta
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


def _normal_equations(jac, mask, res, rows):
    """``(JᵀJ, Jᵀr)`` of the masked Jacobian of the blobs ``rows``: ``(A, P, P), (A, P)``."""
    from ..kernels import model as compiled

    if compiled.AVAILABLE:
        n_par = jac.shape[2]
        normal = np.empty((len(rows), n_par, n_par))
        grad = np.empty((len(rows), n_par))
        compiled.normal_equations(jac, mask, res, rows.astype(np.int64), normal, grad)
        return normal, grad
    ja = jac[rows] * mask[rows, :, None]
    return np.einsum("gnp,gnq->gpq", ja, ja), np.einsum("gnp,gn->gp", ja, res[rows])


def _centre_variances(normal):
    """``((JᵀJ)⁺₀₀, (JᵀJ)⁺₁₁)`` ``(G, 2)`` of the normal matrices ``(G, P, P)``: solved
    compiled over the parameters with influence, the pseudo-inverse where that is near
    singular (or without numba)."""
    from ..kernels import model as compiled

    var = np.empty((len(normal), 2))
    fallback = np.ones(len(normal), dtype=bool)
    if compiled.AVAILABLE:
        compiled.centre_variances(normal, var, fallback, compiled.REL_PIVOT,
                                  compiled.NO_INFLUENCE)
    if fallback.any():
        cov = np.linalg.pinv(normal[fallback])
        var[fallback] = np.column_stack([cov[:, 0, 0], cov[:, 1, 1]])
    return var


def _constrain(theta, shape):
    theta[:, 2] = np.maximum(theta[:, 2], _MIN_RADIUS)
    if theta.shape[1] > 5:
        # a blur wider than the window is not identifiable from it
        theta[:, 5] = np.clip(theta[:, 5], 0.0, 0.5 * min(shape))
    return theta


def _given_variance(read_noise, image):
    """The noise variance of a given ``read_noise``: its square, plus 1/12 LSB² for
    integer images (their quantisation)."""
    return read_noise ** 2 + (1.0 / 12.0 if image.data.dtype.kind in "ui" else 0.0)


def _noise_variance(model, res, mask, cost, n_eff, n_par, opts, image, top):
    """Per-blob noise variance for the standard errors.

    The given ``read_noise`` (plus ``1/12`` LSB² for integer images); otherwise the residual
    variance of the pixels whose model lies 3 residual-sigmas inside ``(0, top)``, since
    clipped pixels (a zero background) have less scatter than the noise.
    """
    if opts["read_noise"] is not None:
        return np.full(len(model), _given_variance(opts["read_noise"], image))
    s_all = np.sqrt(cost / np.maximum(n_eff - n_par, 1.0))[:, None]
    free = (mask > 0) & (model > 3 * s_all) & (model < top - 3 * s_all)
    n_free = free.sum(axis=1)
    s2_free = np.where(free, res * res, 0.0).sum(axis=1) / np.maximum(n_free - n_par, 1.0)
    return np.where(n_free > 2 * n_par, s2_free, s_all[:, 0] ** 2)


class _Fit:
    """Levenberg–Marquardt over a batch of blobs of one window size (in priority order),
    resumable: each :meth:`iterate` call goes on where the last stopped. A blob whose next
    evaluation the frame's budget does not cover is halted, not converged, and so are the
    blobs after it (the array code: an iteration goes on with the blobs the budget still
    takes). The caller has admitted the first evaluation, made here."""

    def __init__(self, values, mask, x_lo, y_lo, shape, theta, blobs, opts, top):
        self.values, self.mask, self.x_lo, self.y_lo = values, mask, x_lo, y_lo
        self.shape, self.theta, self.blobs = shape, theta, blobs
        self.opts, self.top = opts, top
        g_n = len(theta)
        self.lam = np.full(g_n, 1e-3)
        self.done = np.zeros(g_n, dtype=bool)
        self.halted = np.zeros(g_n, dtype=bool)
        self.iters = np.zeros(g_n, dtype=np.int64)
        self.model, self.jac = evaluate(theta, x_lo, y_lo, shape, opts, top)
        self.res = (values - self.model) * mask
        self.cost = np.einsum("gn,gn->g", self.res, self.res)

    def iterate(self, count, budget):
        """Up to ``count`` more iterations of each blob (``max_iter`` in all): blob after
        blob by the compiled kernel where numba is installed, else all at once."""
        from ..kernels import model as compiled

        opts = self.opts
        if compiled.AVAILABLE:
            left = np.array([budget.left, budget.blob_cap])
            noise = opts["read_noise"] or 0.0
            blur = 0.0 if opts["blur"] is None else opts["blur"]
            spent = compiled.levenberg_marquardt(
                self.values, self.mask, self.x_lo.astype(np.int64), self.y_lo.astype(np.int64),
                *self.shape, self.theta, self.lam, self.done, self.halted, self.iters,
                self.model, self.jac, self.res, self.cost, int(count), opts["max_iter"],
                opts["tol"], float(blur), float(noise), self.top, _MIN_RADIUS, left)
            budget.left = float(left[0])
            budget.spent |= bool(spent)
            return
        self._iterate_arrays(count, budget)

    def _iterate_arrays(self, count, budget):
        opts, top = self.opts, self.top
        theta, shape, mask, values = self.theta, self.shape, self.mask, self.values
        model, jac, res, cost, lam, done = (self.model, self.jac, self.res, self.cost,
                                            self.lam, self.done)
        n_par = theta.shape[1]
        for _ in range(count):
            act = np.flatnonzero(~done & (self.iters < opts["max_iter"]))
            if len(act) == 0:
                break
            self.iters[act] += 1
            normal, grad = _normal_equations(jac, mask, res, act)
            diag = np.maximum(np.einsum("gpp->gp", normal), 1e-12)
            damped = normal + lam[act, None, None] * (diag[:, :, None] * np.eye(n_par))
            step = np.linalg.solve(damped, grad[..., None])[..., 0]
            if n_par > 5:  # trust region for the blur: its curvature changes quickly
                step[:, 5] = np.clip(step[:, 5], -0.5, 0.5)
            trial = _constrain(theta[act] + step, shape)
            take = budget.admit(_cells(trial, shape))
            if len(take) < len(act):  # the budget is spent: the blobs past it stop here
                self.halted[np.setdiff1d(act, act[take])] = True
                done |= self.halted
                act, trial = act[take], trial[take]
                if len(act) == 0:
                    break
            m_t, j_t = evaluate(trial, self.x_lo[act], self.y_lo[act], shape, opts, top)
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

    def unfinished(self):
        """The blobs still iterating, to go on later (:meth:`resume`): their data, window
        corners, parameters, damping and blob numbers, without the model and Jacobian
        (evaluated anew: little memory held while the other blobs are fitted); or None."""
        rows = np.flatnonzero(~self.done & (self.iters < self.opts["max_iter"]))
        if len(rows) == 0:
            return None
        return self.shape, *(getattr(self, name)[rows] for name in (
            "values", "mask", "x_lo", "y_lo", "theta", "blobs", "lam", "iters"))

    @classmethod
    def resume(cls, unfinished, budget, opts, top):
        """The fit of :meth:`unfinished`'s blobs that the budget takes (their model
        evaluated again), or None."""
        shape, values, mask, x_lo, y_lo, theta, blobs, lam, iters = unfinished
        take = budget.admit(_cells(theta, shape))
        if len(take) == 0:
            return None
        fit = cls(values[take], mask[take], x_lo[take], y_lo[take], shape, theta[take],
                  blobs[take], opts, top)
        fit.lam, fit.iters = lam[take], iters[take]
        return fit

    def summary(self, image):
        """``(theta, residual, sigma_x, sigma_y, converged)`` of the fits (see the module's
        Quality)."""
        from ..kernels import model as compiled

        mask, cost, theta, opts = self.mask, self.cost, self.theta, self.opts
        g_n, n_par = theta.shape
        if compiled.AVAILABLE:  # one pass over the cells, no temporaries of their size
            normal, n_eff, s2 = np.empty((g_n, n_par, n_par)), np.empty(g_n), np.empty(g_n)
            noise = opts["read_noise"]
            compiled.fit_statistics(self.jac, mask, self.res, self.model, cost, self.top,
                                    -1.0 if noise is None else _given_variance(noise, image),
                                    normal, n_eff, s2)
        else:
            normal = _normal_equations(self.jac, mask, self.res, np.arange(g_n))[0]
            n_eff = mask.sum(axis=1)
            s2 = _noise_variance(self.model, self.res, mask, cost, n_eff, n_par, opts, image,
                                 self.top)
        var = _centre_variances(normal)
        residual = np.sqrt(cost / np.maximum(n_eff, 1.0)) / np.abs(theta[:, 3])
        sx = np.sqrt(np.maximum(var[:, 0], 0.0) * s2)
        sy = np.sqrt(np.maximum(var[:, 1], 0.0) * s2)
        return theta, residual, sx, sy, self.done & ~self.halted
