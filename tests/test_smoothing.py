"""Zero-lag Butterworth low-pass: no lag, −3 dB at the cutoff, never across gaps."""

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d

from core.errors import InputError
from core.take import Take
from core.track.smoothing import design_cutoff, lowpass, lowpass_array, zero_lag_gain

RATE = 100.0


def _amplitude(y, frequency, t):
    """Least-squares amplitude of a sinusoid of ``frequency`` in ``y``."""
    basis = np.stack([np.sin(2 * np.pi * frequency * t), np.cos(2 * np.pi * frequency * t)], 1)
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    return float(np.hypot(*coef))


@pytest.mark.parametrize("cutoff, order", [(6.0, 2), (10.0, 2), (15.0, 4)])
def test_gain_is_minus_3db_at_the_cutoff(cutoff, order):
    t = np.arange(4000) / RATE
    middle = slice(500, 3500)
    for frequency, expected in ((cutoff, 1 / np.sqrt(2)), (2 * cutoff, None), (0.5, 1.0)):
        y, _ = lowpass_array(np.sin(2 * np.pi * frequency * t), cutoff, RATE, order=order)
        gain = _amplitude(y[middle], frequency, t[middle])
        model = zero_lag_gain(frequency, cutoff, RATE, order=order)
        assert gain == pytest.approx(model, rel=2e-3)
        if expected is not None:
            assert gain == pytest.approx(expected, rel=3e-3)
    assert zero_lag_gain(2 * cutoff, cutoff, RATE, order=order) < 0.25
    assert design_cutoff(cutoff, RATE, order=order) > cutoff


def test_no_lag():
    rng = np.random.default_rng(0)
    clean = gaussian_filter1d(rng.normal(size=5000), 6.0)  # a smooth random signal
    noisy = clean + 0.2 * clean.std() * rng.normal(size=clean.size)
    y, _ = lowpass_array(noisy, 8.0, RATE)
    a, b = y - y.mean(), clean - clean.mean()
    lags = np.arange(-20, 21)
    xcorr = [np.dot(a[50 + k:-50 + k], b[50:-50]) for k in lags]
    assert lags[int(np.argmax(xcorr))] == 0
    assert np.std(y - clean) < 0.5 * np.std(noisy - clean)


def test_runs_are_filtered_apart_and_short_runs_left():
    x = np.zeros((300, 2, 3))
    x[150:] = 1.0  # a step the filter would smear across the gap
    x[140:150] = np.nan
    x[200:204, 1] = np.nan
    x[210:214, 1] = np.nan
    x[204:210, 1] = 5.0  # a 6-sample run: too short
    y, short = lowpass_array(x, 5.0, RATE)
    assert np.array_equal(np.isnan(y), np.isnan(x))
    assert np.allclose(y[:140], 0.0, atol=1e-12) and np.allclose(y[150:200], 1.0, atol=1e-9)
    assert np.array_equal(y[204:210, 1], x[204:210, 1])
    assert short == 1


def test_take_metadata_and_bad_cutoffs():
    xyz = np.random.default_rng(1).normal(size=(200, 3, 3))
    take = Take(xyz=xyz, labels=["A", "B", "C"], rate=RATE, residual=np.full((200, 3), 0.2))
    out = lowpass(take, 6.0, order=2)
    record = out.metadata["processing"]["filter"]
    assert record["cutoff_hz"] == 6.0 and record["order_per_pass"] == 2
    assert record["design_cutoff_hz"] == pytest.approx(design_cutoff(6.0, RATE, order=2))
    assert np.array_equal(out.residual, take.residual)
    assert np.std(out.xyz) < 0.5 * np.std(xyz)
    for bad in (0.0, 50.0, 80.0):
        with pytest.raises(InputError, match="cutoff"):
            lowpass(take, bad)
    with pytest.raises(InputError, match="order"):
        lowpass(take, 6.0, order=0)
