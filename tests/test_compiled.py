"""The compiled per-window kernels (core.detect.kernels.windows) give the array code's results."""

import numpy as np
import pytest

from core.detect.blobs import extract_blobs
from core.detect.estimators import grey, interpolated
from core.detect.kernels import windows as compiled
from core.detect.processor import detect_markers
from core.detect.windows import MARGIN, _dilate, _ring_background
from core.synth.disks import render_disks

pytestmark = pytest.mark.skipif(not compiled.AVAILABLE, reason="numba is not installed")


def _frame(dtype=np.uint8, *, noise=0.01, seed=3, radius=4.0, shape=(240, 320), n=30):
    rng = np.random.default_rng(seed)
    # a regular grid with jitter keeps the markers apart (the one-pass path)
    gy, gx = np.mgrid[20:shape[0] - 20:40, 20:shape[1] - 20:40]
    centres = np.column_stack([gx.ravel(), gy.ravel()])[:n] + rng.uniform(-3, 3, (n, 2))
    bits = 8 if dtype == np.uint8 else 12
    image = render_disks(shape, centres, radius, bits=bits, noise=noise, rng=rng)
    if dtype == np.float64:
        image = image.astype(np.float64) / (2**bits - 1)
    return image, centres


def _all_markers(image, method, **options):
    threshold = 0.4 * float(image.max()) / 0.8
    return detect_markers(image, threshold=threshold, method=method, **options)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float64])
@pytest.mark.parametrize("method,options", [
    ("weighted", {}),
    ("interpolated", {}),
    ("interpolated", {"edge": "linear"}),
    ("interpolated-rows", {}),
    ("interpolated", {"crossing_fraction": 0.3}),
])
def test_detect_markers_equals_the_array_code(monkeypatch, dtype, method, options):
    image, _ = _frame(dtype)
    fast = _all_markers(image, method, **options)
    monkeypatch.setattr(compiled, "AVAILABLE", False)
    arrays = _all_markers(image, method, **options)
    assert len(fast.xy) == len(arrays.xy) > 20
    np.testing.assert_allclose(fast.xy, arrays.xy, rtol=0, atol=1e-9)
    for key, value in arrays.quality.items():
        np.testing.assert_allclose(fast.quality[key], value, rtol=1e-9, atol=1e-9,
                                   err_msg=key)


def test_given_background_and_border_blobs(monkeypatch):
    image, _ = _frame(noise=0.0, seed=5)
    image[0:3, 100:104] = 200  # a blob on the image edge
    fast = detect_markers(image, threshold=100, method="interpolated", background=0.0)
    monkeypatch.setattr(compiled, "AVAILABLE", False)
    arrays = detect_markers(image, threshold=100, method="interpolated", background=0.0)
    np.testing.assert_allclose(fast.xy, arrays.xy, atol=1e-9)
    assert fast.quality["border"].any()


def _stack(image, level):
    blobs = extract_blobs(image, threshold=0.5 * float(image.max()), level=level)
    assert blobs.one_pass
    return blobs._stack


def test_window_statistics_equal_dilation_ring_background_and_plateau():
    image, _ = _frame(noise=0.02)
    stack = _stack(image, 30.0)
    dilated, background, plateau = compiled.window_statistics(
        stack.values, stack.low, 30.0, inner=stack.values.shape[1] - MARGIN)
    expected = _dilate(stack.low)
    np.testing.assert_array_equal(dilated, expected)
    np.testing.assert_array_equal(
        background, _ring_background(stack.values, expected ^ stack.low, 30.0))
    np.testing.assert_array_equal(plateau, stack.values.reshape(len(stack), -1).max(axis=1))


def test_kernels_on_degenerate_windows():
    """One-pixel blobs, flat blobs (no contrast) and a blob with no run at the crossing
    level: NaN exactly where the array code gives NaN."""
    image = np.zeros((60, 80), np.uint8)
    image[10, 10] = 200  # one pixel
    image[30:34, 40:44] = 150  # flat square: plateau only
    image[45:48, 60:63] = 120
    stack = _stack(image, 20.0)
    win = stack.windows()
    level = np.array([250.0, 75.0, 60.0])[: len(win.blob)]  # the first: above its plateau
    for linear in (False, True):
        for column_y in (True, False):
            xy, radius, variance = compiled.interpolated_windows(
                win, level, linear=linear, column_y=column_y)
            with np.errstate(divide="ignore", invalid="ignore"):
                ref_xy, ref_radius, ref_rms = interpolated._window_centres(
                    [win], level, len(win.blob), column_y, linear)
            np.testing.assert_array_equal(np.isnan(xy), np.isnan(ref_xy))
            np.testing.assert_allclose(xy, ref_xy, atol=1e-9)
            np.testing.assert_allclose(radius, ref_radius, atol=1e-9)
            np.testing.assert_allclose(np.sqrt(np.maximum(variance, 0)), ref_rms, atol=1e-7)
    assert np.isnan(compiled.interpolated_windows(
        win, level, linear=False, column_y=True)[0][0]).all()
    xy, total = compiled.weighted_windows(win)
    ref_xy, ref_total = grey._weighted_arrays(win)
    np.testing.assert_allclose(xy, ref_xy, atol=1e-9)
    np.testing.assert_allclose(total, ref_total, atol=1e-9)
