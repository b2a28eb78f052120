"""The compiled crop selection (core.compiled_select) gives the general path's results."""

import numpy as np
import pytest

from core import compiled_scan
from core.compiled_select import crop_blobs
from core.segments import find_segments
from core.selection import select_pixels
from core.synth.disks import render_disks

pytestmark = pytest.mark.skipif(not compiled_scan.AVAILABLE, reason="numba is not installed")

SEG = ("y", "x2", "dx", "blob")
PIX = ("y", "x", "value", "blob", "ptr", "above", "background", "plateau", "shared")


def _compare(crop, threshold, level, mode, background=None):
    got = crop_blobs(crop, threshold, level, mode, background, True)
    assert got is not None
    segments, pixels = got
    want = find_segments(crop, threshold)
    assert segments.n_blobs == want.n_blobs
    for f in SEG:
        np.testing.assert_array_equal(getattr(segments, f), getattr(want, f), err_msg=f)
    expected = select_pixels(crop, want, level=level, mode=mode, background=background)
    for f in PIX:
        np.testing.assert_array_equal(getattr(pixels, f), getattr(expected, f), err_msg=f)
    return segments, pixels


@pytest.mark.parametrize("mode", ["neighbours", "above"])
@pytest.mark.parametrize("seed", range(8))
def test_touching_markers_in_crops(mode, seed):
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(12, 40)), int(rng.integers(15, 60)))
    n = int(rng.integers(2, 6))
    centres = rng.uniform([2, 2], [shape[1] - 2, shape[0] - 2], (n, 2))
    crop = render_disks(shape, centres, rng.uniform(2.0, 5.0, n), bits=8, noise=0.02,
                        background=0.05, rng=seed)
    _, pixels = _compare(crop, 102, 25.5, mode)
    _compare(crop, 102, 25.5, mode, background=12.0)
    _compare(crop.astype(np.uint16) * 16, 1632, 408.0, mode)
    if seed == 0:
        assert pixels.n_blobs >= 2


@pytest.mark.parametrize("mode", ["neighbours", "above"])
def test_random_speckle_shares_low_regions(mode):
    rng = np.random.default_rng(11)
    crop = (rng.random((30, 45)) * 255 * (rng.random((30, 45)) < 0.5)).astype(np.uint8)
    _, pixels = _compare(crop, 180, 60.0, mode)
    assert pixels.shared.any()


def test_a_crop_without_blobs_and_what_it_leaves_alone():
    crop = np.full((5, 6), 30, np.uint8)
    segments, pixels = _compare(crop, 100, 40.0, "neighbours")
    assert segments.n_blobs == 0 and len(pixels) == 0
    assert crop_blobs(crop.astype(np.float32), 100, 40.0, "neighbours", None, True) is None
    assert crop_blobs(crop, 100, 40.0, "boundary", None, True) is None
    assert crop_blobs(crop, 100, 40.0, "above", None, False)[1] is None
