"""Accuracy figures with their 95 % confidence intervals, for the wide-draw tests.

Every case (one disk, its own random phase and radius) is independent of the others, so
the per-case squared errors are i.i.d. and the delta method gives the intervals:

* the per-axis RMS error ``sqrt(mean(e²))`` from the mean of the squared errors and its
  standard error (:func:`rms_ci`, :func:`axis_rms_ci`);
* the ratio of two estimators' RMS errors on the same cases,
  ``sqrt(mean(a²) / mean(b²))``, from the paired per-case squared errors: the log ratio's
  variance is ``var(a²/A − b²/B) / (4 N)`` with ``A, B`` the means (:func:`ratio_ci`).

A test asserts the interval's upper (or lower) end against its target, so that a pass is
not the luck of one draw. :func:`bootstrap_ratio_ci` is the same interval by resampling the
cases, a check of the delta method.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["Z95", "match", "rms_ci", "axis_rms_ci", "ratio_ci", "bootstrap_ratio_ci"]

#: two-sided 95 % normal quantile
Z95 = 1.959964


def match(found, truth, *, max_distance: float = 1.0) -> np.ndarray:
    """Index into ``found`` of the centre nearest each true centre; asserts that every
    truth has one of its own within ``max_distance``."""
    found = np.asarray(found, dtype=np.float64).reshape(-1, 2)
    dist, idx = cKDTree(found).query(truth)
    assert len(found) == len(truth), (len(found), len(truth))
    assert np.all(dist < max_distance), float(dist.max())
    assert len(np.unique(idx)) == len(truth)
    return idx


def _case_squares(err) -> np.ndarray:
    """Per-case squared error (N,) of ``err`` (N,) or averaged over the axes of (N, k)."""
    err = np.asarray(err, dtype=np.float64)
    return (err**2).mean(axis=1) if err.ndim == 2 else err**2


def rms_ci(err):
    """RMS error of ``err`` (N,), or per axis pooled over the axes of (N, 2), and its 95 %
    interval.

    Returns ``(rms, lo, hi)``.
    """
    s = _case_squares(err)
    m, se = s.mean(), s.std(ddof=1) / np.sqrt(len(s))
    return float(np.sqrt(m)), float(np.sqrt(max(m - Z95 * se, 0.0))), float(np.sqrt(m + Z95 * se))


def axis_rms_ci(err):
    """RMS error of each axis of ``err`` (N, 2) and the upper ends of their 95 % intervals.

    Returns ``(rms (2,), hi (2,))``.
    """
    s = np.asarray(err, dtype=np.float64) ** 2
    m, se = s.mean(axis=0), s.std(axis=0, ddof=1) / np.sqrt(len(s))
    return np.sqrt(m), np.sqrt(m + Z95 * se)


def ratio_ci(err_a, err_b):
    """``rms(err_a) / rms(err_b)`` on the same cases ((N,) or (N, 2) each) and its 95 %
    interval (delta method on the log ratio, paired). Returns ``(ratio, lo, hi)``."""
    a, b = _case_squares(err_a), _case_squares(err_b)
    ma, mb = a.mean(), b.mean()
    ratio = np.sqrt(ma / mb)
    sd = 0.5 * np.std(a / ma - b / mb, ddof=1) / np.sqrt(len(a))
    return float(ratio), float(ratio * np.exp(-Z95 * sd)), float(ratio * np.exp(Z95 * sd))


def bootstrap_ratio_ci(err_a, err_b, *, rounds: int = 2000, rng=0):
    """The interval of :func:`ratio_ci` by the percentile bootstrap over cases."""
    a, b = _case_squares(err_a), _case_squares(err_b)
    gen = np.random.default_rng(rng)
    pick = gen.integers(0, len(a), (rounds, len(a)))
    ratios = np.sqrt(a[pick].mean(axis=1) / b[pick].mean(axis=1))
    lo, hi = np.quantile(ratios, [0.025, 0.975])
    return float(np.sqrt(a.mean() / b.mean())), float(lo), float(hi)
