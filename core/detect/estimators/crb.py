"""Cramér–Rao lower bound on the centre of a sharp disk image (the limit for ``model``).

The image model is the one of the accuracy simulation (:mod:`core.synth.disks`): pixel
``i`` of a disk with parameters ``θ = (x0, y0, r, amplitude, background)`` has the mean

    ``μ_i(θ) = background + amplitude · C_i(x0, y0, r)``

with ``C_i`` the exact fraction of the pixel the disk covers. Two noise models:

``"gaussian"``
    additive Gaussian read noise ``σ`` per pixel, optionally plus the ``Δ²/12`` variance of
    an ideal quantiser (``Δ`` = one LSB) treated as independent additive noise. The Fisher
    information is ``F = Jᵀ J / σ²`` with ``J_ij = ∂μ_i/∂θ_j``.
``"quantised"``
    the exact distribution of the A/D output: ``q = clip(round(μ + n), 0, top)`` with
    ``n ~ N(0, σ²)``, i.e. ``P(q = k) = Φ((k + ½ − μ)/σ) − Φ((k − ½ − μ)/σ)``, the end
    codes taking the clipped tails. The Fisher information of one pixel about its mean is
    ``I(μ) = Σ_k (∂P_k/∂μ)² / P_k`` and ``F = Jᵀ diag(I(μ_i)) J``. This is the true bound of
    the simulated 8-bit images, including the clipping of negative noisy background values
    at 0 (which removes information from the faint edge and background pixels).

The bound on ``x0`` at one position is ``sqrt((F⁻¹)_00)``. Over uniformly random sub-pixel
positions the bound on the *RMS* error of any unbiased estimator is the root of the mean
per-position variance bound, ``sqrt(mean((F⁻¹)_00))`` — that is what
:func:`disk_centre_crb` reports and what a measured per-axis RMS is compared with.

Pixels used: every pixel of the disk's bounding box grown by ``margin`` pixels (the
background pixels further out only sharpen the background estimate; see ``margin``).
Derivatives are central differences of the exact coverage (independent of the analytic
derivatives in :mod:`core.detect.estimators.model`, which the tests compare against these).

References
----------
S. M. Kay, *Fundamentals of Statistical Signal Processing: Estimation Theory*, ch. 3
(1993). The quantised-Gaussian Fisher information: e.g. Gustafsson & Karlsson, "Fisher
information and Cramér–Rao bound for quantized measurements" (2012).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from ...errors import InputError
from .coverage import pixel_coverage

__all__ = ["CentreBound", "disk_fisher_information", "disk_centre_crb", "quantised_information"]

NOISE_MODELS = ("gaussian", "quantised")
PARAMETERS = ("x0", "y0", "r", "amplitude", "background")


@dataclass(frozen=True)
class CentreBound:
    """Cramér–Rao bound on the disk centre over random sub-pixel positions.

    Attributes
    ----------
    x, y : float
        Per-axis RMS bound in pixels, ``sqrt(mean over positions of (F⁻¹)_00)`` (resp. 11).
    per_axis : float
        ``sqrt((x² + y²) / 2)``: the bound for a per-axis RMS pooled over both axes.
    per_position : (N, 2) ndarray
        The per-position bounds ``sqrt((F⁻¹)_00), sqrt((F⁻¹)_11)``.
    positions : (N, 2) ndarray
        Sub-pixel centres used.
    noise_variance : float
        ``σ²`` used (raw counts², including ``Δ²/12`` where asked for).
    """

    x: float
    y: float
    per_axis: float
    per_position: np.ndarray
    positions: np.ndarray
    noise_variance: float


def _window(x0, y0, r, margin):
    xs = np.arange(int(np.floor(x0 - r)) - margin, int(np.ceil(x0 + r)) + margin + 1)
    ys = np.arange(int(np.floor(y0 - r)) - margin, int(np.ceil(y0 + r)) + margin + 1)
    gy, gx = np.meshgrid(ys, xs, indexing="ij")
    return gx.ravel().astype(np.float64), gy.ravel().astype(np.float64)


def _mean_jacobian(px, py, theta, step):
    """Pixel means ``(P,)`` and ``J = ∂μ/∂θ`` ``(P, 5)`` (central differences in x0, y0, r)."""
    x0, y0, r, amp, bg = theta
    cov = pixel_coverage(px, py, x0, y0, r)
    jac = np.empty((len(px), 5))
    for j in range(3):
        hi = np.array([x0, y0, r], dtype=np.float64)
        lo = hi.copy()
        hi[j] += step
        lo[j] -= step
        jac[:, j] = amp * (pixel_coverage(px, py, *hi) - pixel_coverage(px, py, *lo)) / (2 * step)
    jac[:, 3] = cov
    jac[:, 4] = 1.0
    return bg + amp * cov, jac


def quantised_information(mean, sigma, top):
    """Fisher information about ``μ`` of one quantised, clipped Gaussian observation.

    Parameters
    ----------
    mean : (P,) array_like
        Noise-free pixel values ``μ`` in LSB (raw counts).
    sigma : float
        Read-noise standard deviation in LSB (> 0).
    top : int
        Largest code (``2**bits − 1``); codes are ``0 … top``.

    Returns
    -------
    (P,) ndarray
        ``I(μ) = Σ_k (∂P_k/∂μ)² / P_k`` with ``P_k = Φ(u_k⁺) − Φ(u_k⁻)``,
        ``u_k^± = (k ± ½ − μ)/σ`` and the end codes taking the tails.
    """
    mean = np.asarray(mean, dtype=np.float64)
    span = int(np.ceil(8 * sigma)) + 2
    lo = int(max(0, np.floor(mean.min()) - span))
    hi = int(min(top, np.ceil(mean.max()) + span))
    k = np.arange(lo, hi + 1, dtype=np.float64)
    upper = (k + 0.5 - mean[:, None]) / sigma
    lower = (k - 0.5 - mean[:, None]) / sigma
    cdf_u, cdf_l = ndtr(upper), ndtr(lower)
    pdf_u = np.exp(-0.5 * upper**2) / np.sqrt(2 * np.pi)
    pdf_l = np.exp(-0.5 * lower**2) / np.sqrt(2 * np.pi)
    # the end codes collect the tails (clipping); codes outside [lo, hi] are negligible
    if lo == 0:
        cdf_l[:, 0], pdf_l[:, 0] = 0.0, 0.0
    if hi == top:
        cdf_u[:, -1], pdf_u[:, -1] = 1.0, 0.0
    prob = cdf_u - cdf_l
    dprob = (pdf_l - pdf_u) / sigma
    ok = prob > 1e-300
    terms = np.where(ok, dprob**2 / np.where(ok, prob, 1.0), 0.0)
    return terms.sum(axis=1)


def disk_fisher_information(
    x0: float,
    y0: float,
    radius: float,
    amplitude: float,
    background: float,
    *,
    noise: float,
    bits: int | None = 8,
    noise_model: str = "gaussian",
    quantisation: bool = True,
    margin: int = 2,
    step: float = 1e-5,
) -> np.ndarray:
    """Fisher information ``(5, 5)`` of ``θ = (x0, y0, r, amplitude, background)``.

    Parameters
    ----------
    x0, y0, radius : float
        Disk centre and radius in pixels.
    amplitude, background : float
        Plateau above background and background, in raw counts (LSB where ``bits`` is set).
    noise : float
        Read-noise standard deviation in raw counts (> 0).
    bits : int or None
        A/D bits (for ``Δ²/12`` and the clipping range); None: no quantiser.
    noise_model : {"gaussian", "quantised"}
        See the module docstring.
    quantisation : bool
        ``"gaussian"`` only: add ``1/12`` LSB² to ``σ²`` (needs ``bits``).
    margin : int
        Pixels around the disk's bounding box that are included.
    step : float
        Central-difference step in pixels.
    """
    if noise_model not in NOISE_MODELS:
        raise InputError(f"noise_model must be one of {NOISE_MODELS}; got {noise_model!r}")
    if not noise > 0:
        raise InputError(f"noise must be a positive standard deviation in raw counts; got {noise}")
    if noise_model == "quantised" and bits is None:
        raise InputError("noise_model='quantised' needs bits (the A/D depth); pass bits=8")
    px, py = _window(x0, y0, radius, margin)
    mean, jac = _mean_jacobian(px, py, (x0, y0, radius, amplitude, background), step)
    if noise_model == "quantised":
        info = quantised_information(mean, noise, 2**bits - 1)
        return jac.T @ (jac * info[:, None])
    var = _noise_variance(noise, bits, quantisation)
    return jac.T @ jac / var


def _noise_variance(noise, bits, quantisation):
    return noise**2 + (1.0 / 12.0 if quantisation and bits is not None else 0.0)


def disk_centre_crb(
    radius: float,
    *,
    plateau: float = 0.8,
    background: float = 0.0,
    noise: float = 0.01,
    bits: int | None = 8,
    noise_model: str = "gaussian",
    quantisation: bool = True,
    known: tuple[str, ...] = (),
    n_positions: int = 200,
    rng: np.random.Generator | int | None = 0,
    margin: int = 2,
) -> CentreBound:
    """Cramér–Rao bound on the centre of a sharp disk, RMS over random sub-pixel positions.

    Levels are in full-scale units as in :func:`core.synth.disks.render_disks`; they are
    converted to LSB (``× (2**bits − 1)``) where ``bits`` is given.

    Parameters
    ----------
    radius : float
        Disk radius in pixels.
    plateau, background : float
        Disk and background level (full scale = 1).
    noise : float
        Read-noise standard deviation (full scale = 1), > 0.
    bits : int or None
        A/D bits; None: an unquantised signal.
    noise_model : {"gaussian", "quantised"}
    quantisation : bool
        ``"gaussian"``: include ``1/12`` LSB² in ``σ²``.
    known : tuple of str
        Parameters taken as known (dropped from ``θ``), e.g. ``("background",)``.
    n_positions : int
        Random centres ``(x0, y0)`` uniform in one pixel.
    rng : Generator or seed
    margin : int
        Pixels around the disk's bounding box in the pixel set.

    Returns
    -------
    CentreBound
    """
    if not radius > 0:
        raise InputError(f"radius must be positive; got {radius}")
    unknown = [i for i, name in enumerate(PARAMETERS) if name not in known]
    bad = set(known) - set(PARAMETERS) | ({"x0", "y0"} & set(known))
    if bad:
        raise InputError(f"known may name only r, amplitude, background; got {sorted(bad)}")
    scale = 1.0 if bits is None else float(2**bits - 1)
    amp, bg, sig = (plateau - background) * scale, background * scale, noise * scale
    gen = np.random.default_rng(rng)
    pos = 20.0 + gen.random((int(n_positions), 2))
    var = np.empty((len(pos), 2))
    for k, (x0, y0) in enumerate(pos):
        fisher = disk_fisher_information(
            x0, y0, radius, amp, bg, noise=sig, bits=bits, noise_model=noise_model,
            quantisation=quantisation, margin=margin,
        )
        cov = np.linalg.inv(fisher[np.ix_(unknown, unknown)])
        var[k] = cov[0, 0], cov[1, 1]
    bx, by = np.sqrt(var.mean(axis=0))
    return CentreBound(
        float(bx), float(by), float(np.sqrt(0.5 * (bx**2 + by**2))), np.sqrt(var), pos,
        float(_noise_variance(sig, bits, quantisation) if noise_model == "gaussian" else sig**2),
    )
