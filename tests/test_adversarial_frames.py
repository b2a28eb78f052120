"""The marker processor on frames a camera meets by accident (issue 16, part 1).

The frames are :mod:`core.synth.adversarial`'s, 1600 × 1200: an image-wide gradient, a
background at 0.2, 0.5 and 0.9 of the threshold, lamps with blooming halos, a lit window
and a lit floor (about 580 000 pixels above the threshold 60, the frame that made
``primas detect --threshold 60`` allocate 13.2 GiB), large saturated regions, 5 000
speckles, a frame all above the threshold, one-pixel-wide lines, and the lamps as 12-bit,
16-bit and colour frames. Every estimator must process each one, put each centre on its
blob, find the markers a background or a halo does not cover, count what it drops, and
stay within a bounded memory (the time and memory figures beside one OpenCV pass are
``benchmarks/bench_adversarial.py``'s).
"""

from __future__ import annotations

import tracemalloc

import cv2
import numpy as np
import pytest
from test_real_frames import assert_inside_blobs

from core.detect.estimators.registry import BINARY_ESTIMATORS, estimator_names
from core.detect.image import as_grey
from core.detect.processor import detect_markers
from core.synth.adversarial import FRAME_NAMES, frames

#: frames whose markers lie on a floor below the threshold: all found where no speckle
#: touches them
CLEAN = ("markers", "gradient", "background 0.2", "background 0.5", "background 0.9",
         "speckles")
#: the lamp frames hold some 3 600 noise blobs on the lit floor, where the per-blob fits
#: of bewri and model take 12 s and 42 s (issue 16's open cost bound): not run here
LAMPS = ("lamps", "12-bit", "16-bit", "colour")
PER_BLOB_FITS = ("bewri", "model")


@pytest.fixture(scope="module")
def adversarial():
    return frames()


def _grey(image):
    return as_grey(image).data


@pytest.mark.parametrize("name", FRAME_NAMES)
def test_every_estimator_puts_each_centre_on_its_blob(adversarial, name):
    image, threshold, truth, radii = adversarial[name]
    grey = _grey(image)
    _, labels = cv2.connectedComponents((grey > threshold).astype(np.uint8), connectivity=8)
    clear = _clear_markers(grey, threshold, truth, radii)
    for method in estimator_names():
        if name in LAMPS and method in PER_BLOB_FITS:
            continue
        result = detect_markers(image, threshold=threshold, method=method)
        assert set(result.dropped) >= {"oversized", "too_many", "outside"}
        inner = ~result.quality["border"]
        assert_inside_blobs(result.xy[inner], labels, own=False)
        if name in CLEAN:  # every marker found, near its true centre
            assert clear.sum() >= 0.4 * len(truth)
            found = np.linalg.norm(truth[clear, None] - result.xy[None], axis=2).min(axis=1)
            tol = 0.5 if method in BINARY_ESTIMATORS else 0.2  # the worst of 20-60 markers
            assert found.max() < tol, (method, found.max())
        if name == "all above":
            assert len(result) == 0 and result.dropped["oversized"] == 1, method
            assert any("max_area" in n for n in result.notes)


@pytest.mark.parametrize("name", ["lamps", "saturated", "lines", "12-bit", "colour"])
def test_oversized_regions_are_dropped_and_counted(adversarial, name):
    """Lamps, windows, saturated regions and the grid of lines are larger than the default
    limits (5 000 px, 200 px): dropped before any grey value is read, with their count; the
    markers outside them are found."""
    image, threshold, truth, radii = adversarial[name]
    result = detect_markers(image, threshold=threshold, method="interpolated")
    assert result.dropped["oversized"] >= 1
    assert any("dropped (not markers" in n for n in result.notes)
    clear = _clear_markers(_grey(image), threshold, truth, radii)
    assert clear.sum() >= 5
    found = np.linalg.norm(truth[clear, None] - result.xy[None], axis=2).min(axis=1)
    assert found.max() < 0.3


def _clear_markers(grey, threshold, truth, radii, margin=9):
    """Which true markers have only floor below ``threshold`` within ``margin`` px around
    them (their own disk, grown by 0.75 px, left out): those a lamp, a window, a line or a
    speckle does not touch."""
    h, w = grey.shape
    out = np.zeros(len(truth), bool)
    for i, ((x, y), r) in enumerate(zip(truth, radii, strict=True)):
        x0, x1 = int(x) - margin, int(x) + margin + 1
        y0, y1 = int(y) - margin, int(y) + margin + 1
        if x0 < 0 or y0 < 0 or x1 > w or y1 > h:
            continue
        patch = grey[y0:y1, x0:x1].astype(np.float64)
        yy, xx = np.mgrid[y0:y1, x0:x1]
        ring = np.hypot(xx - x, yy - y) > r + 0.75
        out[i] = patch[ring].max() <= threshold
    return out


@pytest.mark.parametrize("name", ["lamps", "speckles", "all above", "16-bit"])
@pytest.mark.parametrize("method", ["interpolated", "weighted", "centroid"])
def test_memory_stays_bounded(adversarial, name, method):
    """Peak allocations (``tracemalloc``: numpy's and Python's; the compiled kernels' own
    are not traced, see the benchmark's peak RSS) within 6 × the frame's bytes. Before: the
    lamps frame asked for 13.2 GiB, some 7 000 × the frame."""
    image, threshold, _, _ = adversarial[name]
    detect_markers(image, threshold=threshold, method=method)  # compiled, caches warm
    tracemalloc.start()
    try:
        detect_markers(image, threshold=threshold, method=method)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 6 * image.nbytes, (peak / image.nbytes)
