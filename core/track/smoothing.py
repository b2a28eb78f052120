"""Zero-lag Butterworth low-pass filtering of trajectories.

The filter runs forwards and backwards (:func:`scipy.signal.filtfilt`), which cancels its
phase (no lag) and squares its gain. The design cutoff is raised so that the two passes
together attenuate to ``1/√2`` (−3 dB) exactly at the requested ``cutoff`` (Winter's
correction, in the bilinear transform's warped frequencies): with ``N`` the order of one
pass and ``Ω = tan(π f / rate)``,

    ``|H(f)|² = 1 / (1 + (Ω / Ω_d)^{2N})²``,   ``Ω_d = Ω_c / (√2 − 1)^{1/(2N)}``.

Each marker is filtered on its runs of valid samples only, never across a gap; runs too
short to filter are left as they are. ``metadata["processing"]["filter"]`` records it.

References
----------
D. A. Winter, *Biomechanics and Motor Control of Human Movement*, 4th ed., Wiley 2009, §3.4.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.signal import butter, filtfilt

from ..errors import InputError
from .gaps import gap_runs

__all__ = ["design_cutoff", "zero_lag_gain", "lowpass_array", "lowpass"]


def _check(cutoff, rate, order):
    if not (np.isfinite(rate) and rate > 0):
        raise InputError(f"rate must be a positive number of Hz; got {rate}")
    if not (0 < cutoff < rate / 2):
        raise InputError(f"cutoff must be between 0 and the Nyquist frequency {rate / 2} Hz; "
                         f"got {cutoff}")
    if int(order) != order or order < 1:
        raise InputError(f"order must be a positive integer; got {order}")


def design_cutoff(cutoff: float, rate: float, *, order: int = 2) -> float:
    """The single-pass Butterworth cutoff (Hz) whose forward-backward use is −3 dB at
    ``cutoff``."""
    _check(cutoff, rate, order)
    warped = np.tan(np.pi * cutoff / rate) / (np.sqrt(2.0) - 1.0) ** (1.0 / (2 * order))
    return float(np.arctan(warped) * rate / np.pi)


def zero_lag_gain(frequency, cutoff: float, rate: float, *, order: int = 2) -> np.ndarray:
    """Amplitude gain of :func:`lowpass_array` at ``frequency`` (Hz, array_like)."""
    fd = design_cutoff(cutoff, rate, order=order)
    ratio = np.tan(np.pi * np.asarray(frequency, np.float64) / rate) / np.tan(np.pi * fd / rate)
    return 1.0 / (1.0 + ratio ** (2 * order))


def _coefficients(cutoff, rate, order):
    return butter(order, design_cutoff(cutoff, rate, order=order), btype="low", fs=rate)


def lowpass_array(x, cutoff: float, rate: float, *, order: int = 2, min_run: int | None = None
                  ) -> tuple[np.ndarray, int]:
    """Zero-lag low-pass of every column of ``x`` along axis 0, run by valid run.

    Parameters
    ----------
    x : (F, ...) array_like
        Samples over frames; NaN marks gaps (a sample is valid where all of its trailing
        components are finite, e.g. ``(F, K, 3)`` positions).
    cutoff : float
        −3 dB frequency of the whole (two-pass) filter, Hz.
    rate : float
        Sampling rate, Hz.
    order : int
        Order of each pass (the zero-lag filter has twice this order).
    min_run : int, optional
        Shortest run filtered; default ``3 (2 order + 1)``, the padding filtfilt uses.

    Returns
    -------
    (F, ...) float64
        Filtered samples (NaN kept).
    int
        Number of runs too short to filter (left unchanged).
    """
    _check(cutoff, rate, order)
    x = np.array(x, dtype=np.float64)
    if x.ndim < 1 or not len(x):
        raise InputError(f"x must be (F, ...) with F >= 1; got shape {x.shape}")
    b, a = _coefficients(cutoff, rate, order)
    padlen = 3 * max(len(a), len(b))
    min_run = padlen if min_run is None else max(int(min_run), 2)
    flat = x.reshape(len(x), -1, x.shape[-1]) if x.ndim >= 3 else x.reshape(len(x), -1, 1)
    short = 0
    for k in range(flat.shape[1]):
        valid = np.isfinite(flat[:, k]).all(axis=1)
        for start, stop in gap_runs(~valid):  # runs of valid samples
            n = stop - start
            if n < min_run:
                short += 1
                continue
            flat[start:stop, k] = filtfilt(b, a, flat[start:stop, k], axis=0,
                                           padlen=min(padlen, n - 1))
    return flat.reshape(x.shape), short


def lowpass(take, cutoff: float, *, order: int = 2, min_run: int | None = None):
    """A take with every marker low-passed (zero-lag Butterworth, see the module docstring).

    Parameters
    ----------
    take : core.take.Take
    cutoff : float
        −3 dB frequency (Hz) of the zero-lag filter.
    order : int
        Order of each of the two passes.

    Returns
    -------
    core.take.Take
        Residuals and cameras unchanged; ``metadata["processing"]["filter"]`` records the
        filter, its design cutoff and the runs left unfiltered.
    """
    xyz, short = lowpass_array(take.xyz, cutoff, take.rate, order=order, min_run=min_run)
    meta = dict(take.metadata)
    processing = dict(meta.get("processing", {}))
    processing["filter"] = {
        "type": "butterworth_zero_lag",
        "cutoff_hz": float(cutoff),
        "design_cutoff_hz": design_cutoff(cutoff, take.rate, order=order),
        "order_per_pass": int(order),
        "passes": 2,
        "short_runs_unfiltered": int(short),
    }
    meta["processing"] = processing
    return replace(take, xyz=xyz, metadata=meta)
