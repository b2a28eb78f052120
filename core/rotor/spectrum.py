"""Spectra of blade angles over many rotations, with the rotor harmonics 1P, 2P… marked.

:func:`amplitude_spectrum` — the one-sided amplitude spectrum (degrees) of a series with
gaps: mean removed, gaps set to zero, Hann window, zero-padded ``pad`` times; amplitudes are
scaled by the window's sum over the valid samples, so a sinusoid of amplitude ``A`` shows a
peak of height ≈ ``A``.

:func:`harmonic_peaks` — for each order ``k`` the peak of that spectrum within ``±search`` ×
the rotor frequency of ``k f_rot``, its frequency refined by a parabola through the three
highest bins of the log magnitude (zero-padded bins: a fraction of ``1/T``); then the
amplitudes and phases of all peaks fitted jointly by linear least squares on the valid
samples only, ``x(t) = m + Σ_k A_k cos(2π f_k t + φ_k)`` (so gaps do not bias them), with
``f_k = k f_rot`` for the rotor's own harmonics (``locked``) or the refined peaks.

:func:`blade_phases` — the phase of each blade's harmonic relative to blade 1 (the paper's
180° between the two blades at 1P).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

__all__ = ["Peak", "amplitude_spectrum", "harmonic_peaks", "blade_phases"]


@dataclass(frozen=True)
class Peak:
    """A harmonic peak: ``order`` k, ``frequency`` (Hz), ``amplitude`` (series units),
    ``phase_deg`` of ``cos(2π f t + φ)`` at ``t = 0``."""

    order: int
    frequency: float
    amplitude: float
    phase_deg: float


def _valid(x, rate):
    x = np.asarray(x, float)
    if x.ndim != 1 or len(x) < 8:
        raise InputError(f"a spectrum needs a series (N,) of at least 8 samples; got shape "
                         f"{x.shape}")
    if not rate > 0:
        raise InputError(f"rate must be positive; got {rate}")
    ok = np.isfinite(x)
    if ok.sum() < 8:
        raise InputError(f"only {ok.sum()} of {len(x)} samples are valid; the series is mostly gaps")
    return x, ok


def amplitude_spectrum(x, rate: float, *, pad: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Frequencies ``(K,)`` (Hz) and amplitudes ``(K,)`` of series ``x (N,)`` (NaN = gap)."""
    x, ok = _valid(x, rate)
    n = len(x)
    w = np.hanning(n)
    y = np.where(ok, x - np.nanmean(x), 0.0) * w
    nfft = int(pad) * n
    spec = np.abs(np.fft.rfft(y, nfft)) * 2.0 / np.sum(w * ok)
    return np.fft.rfftfreq(nfft, 1.0 / rate), spec


def harmonic_peaks(x, rate: float, rotation_hz: float, *, orders=(1, 2, 3, 4),
                   search: float = 0.25, pad: int = 8, min_rotations: float = 2.0,
                   locked: bool = True) -> list[Peak]:
    """Peaks near ``k × rotation_hz`` for ``k`` in ``orders`` (see the module docstring).

    ``frequency`` is the spectrum's peak; amplitude and phase are fitted at exactly
    ``k × rotation_hz`` when ``locked`` (rotor-synchronous harmonics: the phase at ``t = 0``
    then carries no error from the peak's frequency, ~ 360° δf T), else at the peak.

    Raises :class:`InputError` for a series spanning fewer than ``min_rotations`` rotations
    (the harmonics cannot be told apart: their fit would be meaningless); ``n`` samples from
    the first valid to the last span ``n / rate`` seconds (the DFT's record length).
    """
    x, ok = _valid(x, rate)
    if not rotation_hz > 0:
        raise InputError(f"rotation_hz must be positive; got {rotation_hz}")
    # the record's length as the DFT sees it (resolution rate / N): N samples span N / rate
    span = (np.flatnonzero(ok)[-1] - np.flatnonzero(ok)[0] + 1) / rate * rotation_hz
    if span < min_rotations:
        raise InputError(f"the series spans {span:.2f} rotations; the harmonics need at least "
                         f"{min_rotations:g} (record longer)")
    freq, spec = amplitude_spectrum(x, rate, pad=pad)
    df = freq[1] - freq[0]
    fk = []
    orders = [k for k in orders if k * rotation_hz < rate / 2]
    for k in orders:
        m = np.flatnonzero(np.abs(freq - k * rotation_hz) <= search * rotation_hz)
        if not len(m):  # a short series: the bin nearest the harmonic
            m = np.array([np.argmin(np.abs(freq - k * rotation_hz))])
        j = m[np.argmax(spec[m])]
        if 0 < j < len(spec) - 1:
            y0, y1, y2 = np.log(np.maximum(spec[j - 1:j + 2], 1e-300))
            den = y0 - 2 * y1 + y2
            off = 0.5 * (y0 - y2) / den if den < 0 else 0.0
            fk.append(freq[j] + np.clip(off, -1, 1) * df)
        else:
            fk.append(freq[j])
    t = np.arange(len(x)) / rate
    cols = [np.ones(len(x))]
    for k, f in zip(orders, fk, strict=True):
        f = k * rotation_hz if locked else f
        cols += [np.cos(2 * np.pi * f * t), np.sin(2 * np.pi * f * t)]
    A = np.column_stack(cols)[ok]
    coef = np.linalg.lstsq(A, x[ok], rcond=None)[0]
    out = []
    for i, (k, f) in enumerate(zip(orders, fk, strict=True)):
        c, s = coef[1 + 2 * i], coef[2 + 2 * i]
        # c cos + s sin = A cos(ωt + φ) with A cos φ = c, −A sin φ = s
        out.append(Peak(int(k), float(f), float(np.hypot(c, s)),
                        float(np.degrees(np.arctan2(-s, c)))))
    return out


def blade_phases(peaks_by_blade) -> np.ndarray:
    """Phase ``(B, K)`` (deg, in [−180, 180)) of each blade's peaks minus blade 1's."""
    ph = np.array([[p.phase_deg for p in peaks] for peaks in peaks_by_blade])
    return (ph - ph[:1] + 180.0) % 360.0 - 180.0
