"""Compiled kernels of the ``model`` estimator (numba): the blurred disk image of each
blob's window and its Jacobian, with the results of the array code
:func:`core.detect.estimators.model_image.blurred_disk`, and the Levenberg–Marquardt
iterations blob after blob (:func:`levenberg_marquardt`).

The array code evaluates the exact coverage of every cell of every window of a batch,
padded by the blur of the widest blob in the batch, and convolves with Python-level sums of
shifted arrays: on a frame of thousands of noise blobs (a lit floor) a blob whose fitted
blur grows wide makes the whole batch's windows wide, and the evaluation is nearly all of
the fit's time. Here each blob is padded by its own blur's reach (``ceil(4σ)`` pixels, the
truncation the estimator documents), cells that the disk cannot touch are skipped (their
coverage and derivatives are exactly zero), and the separable blur runs as two passes over
the blob's own cells.
"""

from __future__ import annotations

import math

import numpy as np

from ... import jit

__all__ = ["AVAILABLE", "blurred_disks", "levenberg_marquardt", "normal_equations"]

#: True when the kernel can be compiled (numba is installed).
AVAILABLE = jit.AVAILABLE


def _area_under(u, r):
    u = min(max(u, 0.0), r)
    return 0.5 * (u * math.sqrt(max(r * r - u * u, 0.0)) + r * r * math.asin(u / r))


def _sign(v):
    return 1.0 if v > 0 else (-1.0 if v < 0 else 0.0)


def _quadrant_area(x, y, r):
    """``F(x, y)`` of :mod:`core.detect.estimators.coverage`: the disk's area in
    ``[0, x] × [0, y]``, odd in x and y."""
    s = _sign(x) * _sign(y)
    x = min(abs(x), r)
    y = min(abs(y), r)
    if x * x + y * y <= r * r:
        return s * x * y
    xc = math.sqrt(max(r * r - y * y, 0.0))
    return s * (xc * y + _area_under(x, r) - _area_under(xc, r))


def _corner_terms(xs, ys, r):
    """The chord lengths and the arc length of one pixel corner (the terms of
    :func:`~core.detect.estimators.model.coverage_derivatives`)."""
    chord_x = math.sqrt(max(r * r - xs * xs, 0.0))
    chord_y = math.sqrt(max(r * r - ys * ys, 0.0))
    fx = _sign(ys) * min(abs(ys), chord_x)
    fy = _sign(xs) * min(abs(xs), chord_y)
    arc = math.asin(min(abs(ys) / r, 1.0)) - math.acos(min(abs(xs) / r, 1.0))
    fr = _sign(xs) * _sign(ys) * r * max(arc, 0.0)
    return fx, fy, fr


def _gaussian(sigma, half, g, dg):
    """Sampled normalised Gaussian ``g`` (``2 half + 1``) and its derivative wrt σ, in place."""
    s = max(sigma, 1e-3)
    total = 0.0
    dtotal = 0.0
    for k in range(2 * half + 1):
        u = (k - half) / s
        e = math.exp(-0.5 * u * u)
        g[k] = e
        dg[k] = e * (k - half) * (k - half) / (s * s * s)
        total += e
        dtotal += dg[k]
    for k in range(2 * half + 1):
        g[k] = g[k] / total
        dg[k] = (dg[k] - g[k] * dtotal) / total


def _coverage_cells(x0, y0, r, left, top, cells):
    """Coverage and its derivatives wrt ``x0, y0, r`` of the cells ``cells[:, :, 0..3]``
    whose top-left cell is the pixel ``(left, top)``."""
    for i in range(cells.shape[0]):
        c = top + i - y0 - 0.5
        d = c + 1.0
        for j in range(cells.shape[1]):
            a = left + j - x0 - 0.5
            b = a + 1.0
            near_x = 0.0 if a <= 0.0 <= b else min(abs(a), abs(b))
            near_y = 0.0 if c <= 0.0 <= d else min(abs(c), abs(d))
            far = max(a * a, b * b) + max(c * c, d * d)
            if near_x * near_x + near_y * near_y >= r * r or far <= r * r:
                # the disk misses the cell, or covers it: no edge crosses it, so the
                # coverage is 0 or 1 and its derivatives are 0
                cells[i, j, 0] = 1.0 if far <= r * r else 0.0
                for q in range(1, 4):
                    cells[i, j, q] = 0.0
                continue
            area = (_quadrant_area(b, d, r) - _quadrant_area(a, d, r)
                    - _quadrant_area(b, c, r) + _quadrant_area(a, c, r))
            cells[i, j, 0] = min(max(area, 0.0), 1.0)
            fx1, fy1, fr1 = _corner_terms(b, d, r)
            fx2, fy2, fr2 = _corner_terms(a, d, r)
            fx3, fy3, fr3 = _corner_terms(b, c, r)
            fx4, fy4, fr4 = _corner_terms(a, c, r)
            cells[i, j, 1] = -(fx1 - fx2 - fx3 + fx4)
            cells[i, j, 2] = -(fy1 - fy2 - fy3 + fy4)
            cells[i, j, 3] = fr1 - fr2 - fr3 + fr4


def blurred_disks(px0, py0, h, w, theta, sigma, fit_blur, model, jac):
    """Model images and Jacobians of a batch of blobs, in place.

    Parameters
    ----------
    px0, py0 : (G,) int64
        Column and row of each window's top-left pixel.
    h, w : int
        Window size.
    theta : (G, ≥5) float64
        ``x0, y0, r, amplitude, background``.
    sigma : (G,) float64
        Blur σ of each blob (pixels; 0 for the sharp disk).
    fit_blur : bool
        Write the derivative wrt σ as the Jacobian's sixth column.
    model : (G, h·w) float64
        Out: ``background + amplitude · (G_σ ⊛ C)``.
    jac : (G, h·w, 5 or 6) float64
        Out: ``∂model/∂(x0, y0, r, amplitude, background[, σ])``.
    """
    for g_i in range(theta.shape[0]):
        x0, y0, r = theta[g_i, 0], theta[g_i, 1], theta[g_i, 2]
        amp, back = theta[g_i, 3], theta[g_i, 4]
        half = int(math.ceil(4.0 * sigma[g_i])) if sigma[g_i] > 0 else 0
        n_k = 2 * half + 1
        cells = np.empty((h + 2 * half, w + 2 * half, 4))
        _coverage_cells(x0, y0, r, px0[g_i] - half, py0[g_i] - half, cells)
        if half == 0:
            for i in range(h):
                for j in range(w):
                    p = i * w + j
                    model[g_i, p] = back + amp * cells[i, j, 0]
                    jac[g_i, p, 0] = amp * cells[i, j, 1]
                    jac[g_i, p, 1] = amp * cells[i, j, 2]
                    jac[g_i, p, 2] = amp * cells[i, j, 3]
                    jac[g_i, p, 3] = cells[i, j, 0]
                    jac[g_i, p, 4] = 1.0
                    if fit_blur:
                        jac[g_i, p, 5] = 0.0
            continue
        g = np.empty(n_k)
        dg = np.empty(n_k)
        _gaussian(sigma[g_i], half, g, dg)
        # down the columns: the four channels with g, the coverage also with dg
        rows = np.zeros((h, w + 2 * half, 5))
        for i in range(h):
            for k in range(n_k):
                gk, dgk = g[k], dg[k]
                for j in range(w + 2 * half):
                    cell = cells[i + k, j]
                    if cell[0] == 0.0 and cell[1] == 0.0 and cell[2] == 0.0 and cell[3] == 0.0:
                        continue
                    for q in range(4):
                        rows[i, j, q] += gk * cell[q]
                    rows[i, j, 4] += dgk * cell[0]
        # along the rows
        for i in range(h):
            for j in range(w):
                cov = dx = dy = dr = blur = 0.0
                for k in range(n_k):
                    row = rows[i, j + k]
                    cov += g[k] * row[0]
                    dx += g[k] * row[1]
                    dy += g[k] * row[2]
                    dr += g[k] * row[3]
                    blur += g[k] * row[4] + dg[k] * row[0]
                p = i * w + j
                model[g_i, p] = back + amp * cov
                jac[g_i, p, 0] = amp * dx
                jac[g_i, p, 1] = amp * dy
                jac[g_i, p, 2] = amp * dr
                jac[g_i, p, 3] = cov
                jac[g_i, p, 4] = 1.0
                if fit_blur:
                    jac[g_i, p, 5] = amp * blur


def _blob_normal(jac, mask, res, g, normal, grad):
    """``JᵀJ`` ``(P, P)`` and ``Jᵀr`` ``(P,)`` of blob ``g``'s masked Jacobian, in place."""
    n_par = jac.shape[2]
    for p in range(n_par):
        grad[p] = 0.0
        for q in range(n_par):
            normal[p, q] = 0.0
    for c in range(jac.shape[1]):
        m = mask[g, c]
        if m == 0.0:
            continue
        r = res[g, c]
        for p in range(n_par):
            jp = jac[g, c, p] * m
            grad[p] += jp * r
            for q in range(p, n_par):
                normal[p, q] += jp * jac[g, c, q] * m
    for p in range(n_par):
        for q in range(p):
            normal[p, q] = normal[q, p]


def normal_equations(jac, mask, res, rows, normal, grad):
    """``JᵀJ`` and ``Jᵀr`` of the masked Jacobian of the blobs ``rows``, in place.

    ``jac`` (G, n, P), ``mask`` and ``res`` (G, n) float64, ``rows`` (A,) int64;
    ``normal`` (A, P, P) and ``grad`` (A, P) are written. The same sums as
    ``einsum("gnp,gnq->gpq", J, J)`` with ``J = jac[rows] · mask[rows]``, without the copy.
    """
    for a in range(rows.shape[0]):
        _blob_normal(jac, mask, res, rows[a], normal[a], grad[a])


def _solve(a, b, n, tiny=0.0):
    """``a x = b`` for the ``n × n`` system in place (Gaussian elimination with partial
    pivoting); ``b`` becomes ``x``. False where ``a`` is singular (a pivot of magnitude
    ``tiny`` or less)."""
    for c in range(n):
        piv = c
        for r in range(c + 1, n):
            if abs(a[r, c]) > abs(a[piv, c]):
                piv = r
        if not abs(a[piv, c]) > tiny:
            return False
        if piv != c:
            for k in range(n):
                a[c, k], a[piv, k] = a[piv, k], a[c, k]
            b[c], b[piv] = b[piv], b[c]
        for r in range(c + 1, n):
            f = a[r, c] / a[c, c]
            for k in range(c, n):
                a[r, k] -= f * a[c, k]
            b[r] -= f * b[c]
    for c in range(n - 1, -1, -1):
        total = b[c]
        for k in range(c + 1, n):
            total -= a[c, k] * b[k]
        b[c] = total / a[c, c]
    return True


def cut_windows(data, idx, x_lo, y_lo, x_hi, y_hi, owner_key, owner, values, mask):
    """The windows of the blobs ``idx`` (G,): ``values`` and ``mask`` (G, h, w) float64
    written (``core.detect.estimators.model_windows.fit_windows``): each window's cells from
    ``(x_lo, y_lo)`` of its blob, valid within ``(x_hi, y_hi)`` and where the pixel's raster
    key ``y W + x`` is not first owned by another blob (``owner_key`` sorted, ``owner``
    beside it: the first of a key's entries, by a binary search); the value 0 where not
    valid."""
    img_h, img_w = data.shape
    n_keys = owner_key.shape[0]
    for g in range(idx.shape[0]):
        b = idx[g]
        for i in range(values.shape[1]):
            y = y_lo[b] + i
            for j in range(values.shape[2]):
                x = x_lo[b] + j
                valid = y <= y_hi[b] and x <= x_hi[b]
                if valid and n_keys:
                    key = y * img_w + x
                    pos = min(np.searchsorted(owner_key, key), n_keys - 1)
                    valid = not (owner_key[pos] == key and owner[pos] != b)
                mask[g, i, j] = 1.0 if valid else 0.0
                values[g, i, j] = float(data[min(y, img_h - 1), min(x, img_w - 1)]) if valid \
                    else 0.0


def start_parameters(values, mask, x_lo, y_lo, w, background, plateau, blur_start, theta):
    """Each window's start ``theta`` (G, P) in place, as
    ``core.detect.estimators.model._start`` gives it with arrays: the centroid of the
    masked values above the background ``background`` (G,) (cell ``c`` of a window at
    ``(x_lo, y_lo)`` (G,) lies at ``(x_lo + c mod w, y_lo + c div w)``), the radius of a
    disk of that signal at the contrast ``plateau − background`` (at least 1/2 px), the
    contrast, the background (and ``blur_start``). In one pass over the cells, summed in
    their order (the array code sums pairwise: the same to rounding)."""
    g_n, n_cells = values.shape
    for g in range(g_n):
        bg = background[g]
        total = 0.0
        sum_x = 0.0
        sum_y = 0.0
        for c in range(n_cells):
            weight = max(values[g, c] - bg, 0.0) * mask[g, c]
            total += weight
            sum_x += weight * (x_lo[g] + c % w)
            sum_y += weight * (y_lo[g] + c // w)
        safe = total if total > 0 else 1.0
        amp = max(plateau[g] - bg, 1e-9)
        theta[g, 0] = sum_x / safe
        theta[g, 1] = sum_y / safe
        theta[g, 2] = max(math.sqrt(total / (math.pi * amp)), 0.5)
        theta[g, 3] = amp
        theta[g, 4] = bg
        if theta.shape[1] == 6:
            theta[g, 5] = blur_start


def fit_statistics(jac, mask, res, model, cost, top, noise_var, normal, n_eff, s2):
    """Per blob of a batch, in one pass over its cells: ``normal`` (G, P, P) ``JᵀJ`` of
    the masked Jacobian, ``n_eff`` (G,) its cells, ``s2`` (G,) the noise variance of the
    standard errors: ``noise_var`` where it is given (>= 0), else the residual variance
    of the cells whose model lies 3 residual sigmas inside ``(0, top)``, or of all cells
    where fewer than ``2 P`` do (``core.detect.estimators.model._noise_variance``)."""
    n_cells, n_par = jac.shape[1], jac.shape[2]
    grad = np.empty(n_par)
    for g in range(jac.shape[0]):
        _blob_normal(jac, mask, res, g, normal[g], grad)
        total = 0.0
        for c in range(n_cells):
            total += mask[g, c]
        n_eff[g] = total
        if noise_var >= 0.0:
            s2[g] = noise_var
            continue
        s_all = math.sqrt(cost[g] / max(total - n_par, 1.0))
        n_free = 0
        squares = 0.0
        for c in range(n_cells):
            if mask[g, c] > 0.0 and 3.0 * s_all < model[g, c] < top - 3.0 * s_all:
                n_free += 1
                squares += res[g, c] * res[g, c]
        s2[g] = squares / max(n_free - n_par, 1.0) if n_free > 2 * n_par else s_all * s_all


#: The pivots of :func:`centre_variances` below this × the largest diagonal are near
#: singular; the diagonals below ``NO_INFLUENCE`` × the largest are no influence (numpy's
#: default cutoff of the pseudo-inverse). Passed explicitly: numba's dispatch of a call
#: that leaves default arguments out costs some 80 µs, thirty times the kernel's work.
REL_PIVOT, NO_INFLUENCE = 1e-12, 1e-15


def centre_variances(normal, out, fallback, rel_pivot, no_influence):
    """``out[g] = ((JᵀJ)⁻¹₀₀, (JᵀJ)⁻¹₁₁)`` ``(G, 2)`` of the normal matrices ``normal``
    ``(G, P, P)``, over the parameters whose diagonal is above ``no_influence`` × the
    largest (a parameter without influence, the blur of a sharp fit, is left out, as the
    pseudo-inverse leaves a singular value below its default cutoff, 1e-15 × the largest);
    ``fallback[g]`` True where that matrix is near singular (a pivot below
    ``rel_pivot`` × its largest diagonal, or a centre parameter without influence): the
    caller takes the pseudo-inverse there."""
    n_par = normal.shape[1]
    a = np.empty((n_par, n_par))
    b = np.empty(n_par)
    keep = np.empty(n_par, np.int64)
    for g in range(normal.shape[0]):
        scale = 0.0
        for p in range(n_par):
            scale = max(scale, normal[g, p, p])
        m = 0
        for p in range(n_par):
            # a curvature that is rounding noise beside the largest (the blur of a sharp
            # fit, 1e-25 of it or less: the model's slope in σ vanishes at σ = 0) is no
            # influence either; it sent every batch with a sharp fit to the SVD
            if normal[g, p, p] > no_influence * scale:
                keep[m] = p
                m += 1
        fallback[g] = m < 2 or keep[0] != 0 or keep[1] != 1
        for e in range(2):
            if fallback[g]:
                break
            for r in range(m):
                b[r] = 1.0 if r == e else 0.0
                for c in range(m):
                    a[r, c] = normal[g, keep[r], keep[c]]
            if not _solve(a, b, m, rel_pivot * scale):
                fallback[g] = True
                break
            out[g, e] = b[e]


def blob_signal(value, background, blob, x, y, signal, moments):
    """Each blob's selected values above its background, summed (``signal`` (n,)) and
    weighted by x and y (``moments`` (2, n)), in place: one pass over the pixels
    ``value, blob, x, y`` (P,), nothing of their size allocated."""
    signal[:] = 0.0
    moments[:] = 0.0
    for p in range(value.shape[0]):
        b = blob[p]
        above = max(value[p] - background[b], 0.0)
        signal[b] += above
        moments[0, b] += above * x[p]
        moments[1, b] += above * y[p]


def _clip(model, jac, noise, top):
    """The mean of ``clip(model + n, 0, top)``, ``n ~ N(0, noise²)``, and its Jacobian, in
    place (see :func:`core.detect.estimators.model_image._clipped`)."""
    root2 = math.sqrt(2.0)
    norm = 1.0 / math.sqrt(2.0 * math.pi)
    for c in range(model.shape[0]):
        mu = model[c]
        alpha = -mu / noise
        beta = (top - mu) / noise
        cdf_a = 0.5 * math.erfc(-alpha / root2)
        cdf_b = 0.5 * math.erfc(-beta / root2)
        inside = cdf_b - cdf_a
        model[c] = (mu * inside + noise * norm * (math.exp(-0.5 * alpha * alpha)
                    - math.exp(-0.5 * beta * beta)) + top * (1.0 - cdf_b))
        for p in range(jac.shape[1]):
            jac[c, p] *= inside


def levenberg_marquardt(values, mask, x_lo, y_lo, h, w, theta, lam, done, halted, iters,
                        model, jac, res, cost, count, max_iter, tol, blur, noise, top,
                        min_radius, budget):
    """Up to ``count`` more Levenberg–Marquardt iterations of each blob of a batch, blob
    after blob, in place; the compiled :meth:`core.detect.estimators.model._Fit.iterate`.

    ``theta`` (G, P) the parameters (``P = 6``: σ fitted; else ``blur`` fixed, 0 sharp);
    ``model``, ``jac``, ``res``, ``cost`` the state at ``theta``; ``lam``, ``done``,
    ``halted``, ``iters`` (G,) the damping, convergence, budget stop and iterations so
    far; ``noise`` > 0 models the clipping. ``budget`` (2,) float64: the model cells
    left, and the most one evaluation may cost; a blob whose trial overruns them is
    halted, and once the budget is short no later blob starts. Returns True where the
    budget turned a blob away.
    """
    n_par = theta.shape[1]
    n_cells = h * w
    fit_blur = n_par == 6
    trial = np.empty((1, n_par))
    sigma = np.empty(1)
    m_t = np.empty((1, n_cells))
    j_t = np.empty((1, n_cells, n_par))
    normal = np.empty((n_par, n_par))
    step = np.empty(n_par)
    spent = False
    for g in range(theta.shape[0]):
        if done[g]:
            continue
        if spent:
            halted[g] = True
            done[g] = True
            continue
        for _ in range(min(count, max_iter - iters[g])):
            iters[g] += 1
            _blob_normal(jac, mask, res, g, normal, step)
            for p in range(n_par):
                normal[p, p] += lam[g] * max(normal[p, p], 1e-12)
            if not _solve(normal, step, n_par):
                for p in range(n_par):
                    step[p] = np.nan
            if fit_blur:  # trust region for the blur: its curvature changes quickly
                step[5] = min(max(step[5], -0.5), 0.5)
            for p in range(n_par):
                trial[0, p] = theta[g, p] + step[p]
            trial[0, 2] = max(trial[0, 2], min_radius)
            if fit_blur:  # a blur wider than the window is not identifiable from it
                trial[0, 5] = min(max(trial[0, 5], 0.0), 0.5 * min(h, w))
                sigma[0] = trial[0, 5]
                half = math.ceil(4.0 * trial[0, 5]) if trial[0, 5] > 0 else 0.0
                cells = (h + 2.0 * half) * (w + 2.0 * half)
            else:
                sigma[0] = blur
                cells = float(n_cells)
            if not cells <= budget[1] or cells > budget[0]:
                halted[g] = True
                done[g] = True
                spent = cells > budget[0]
                break
            budget[0] -= cells
            blurred_disks(x_lo[g:g + 1], y_lo[g:g + 1], h, w, trial, sigma, fit_blur, m_t, j_t)
            if noise > 0:
                _clip(m_t[0], j_t[0], noise, top)
            c_t = 0.0
            for c in range(n_cells):
                r = (values[g, c] - m_t[0, c]) * mask[g, c]
                c_t += r * r
            if np.isfinite(c_t) and c_t <= cost[g]:
                moved = 0.0
                for p in range(3):
                    moved = max(moved, abs(trial[0, p] - theta[g, p]))
                for p in range(n_par):
                    theta[g, p] = trial[0, p]
                for c in range(n_cells):
                    model[g, c] = m_t[0, c]
                    res[g, c] = (values[g, c] - m_t[0, c]) * mask[g, c]
                    for p in range(n_par):
                        jac[g, c, p] = j_t[0, c, p]
                cost[g] = c_t
                lam[g] = max(lam[g] / 3.0, 1e-9)
                if moved < tol:
                    done[g] = True
            else:
                lam[g] *= 8.0
            if lam[g] > 1e12:
                done[g] = True
            if done[g]:
                break
    return spent


jit.compile_kernels(globals(), (
    "_area_under", "_sign", "_quadrant_area", "_corner_terms", "_gaussian", "_coverage_cells",
    "blurred_disks", "_blob_normal", "normal_equations", "_solve", "cut_windows",
    "start_parameters",
    "fit_statistics", "centre_variances", "blob_signal", "_clip", "levenberg_marquardt"))
