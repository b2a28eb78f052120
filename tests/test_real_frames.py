"""The marker processor on real IR camera frames (issue 16, part 1).

``../shared/data/images`` holds two real 1600 × 1200 uEye frames, stored as 3-channel
8-bit PNG (see its MANIFEST): 7 LEDs of 2–5 px radius on a dark floor, and 4 LEDs on a
floor whose grey level is about 40. On the old code, ``weighted`` at threshold 60 put one
LED of the first at (785.4, 660.7), about the whole image's weighted centre, and every LED
of the second tens to hundreds of pixels off: the grey-value selection flooded past the
blob once its level fell below the floor.

The independent reference is OpenCV's: the components of the frame thresholded at the
same level (``cv2.connectedComponentsWithStats``, 8-connected), each grown by 2 px
(``cv2.dilate``), weighted by its grey values less the background of its own surroundings
(the median of a 2 px ring outside the grown component). LEDs are the components of at
least 4 pixels; the smaller ones at the low thresholds are the floor's noise.
"""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest

from core.detect.estimators.registry import BINARY_ESTIMATORS, estimator_names
from core.detect.processor import detect_file, detect_markers

GREY = [m for m in estimator_names() if m not in BINARY_ESTIMATORS]
FRAMES = {"smocap-ceiling-7-leds.png": 7, "smocap-bright-background.png": 4}
#: the thresholds of the issue (60 and 100) and the default, half the frame's maximum
THRESHOLDS = (60.0, 100.0, None)


def _frame(shared_data, name):
    path = shared_data / "images" / name
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert image is not None and image.shape == (1200, 1600, 3) and image.dtype == np.uint8
    return path, image


def opencv_reference(grey: np.ndarray, threshold: float, *, min_area: int = 4):
    """``(K, 2)`` intensity-weighted centres of the components above ``threshold`` with at
    least ``min_area`` pixels, background-subtracted from each one's own surroundings, and
    ``(K,)`` their areas."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(
        (grey > threshold).astype(np.uint8), connectivity=8)
    centres, areas = [], []
    kernel = np.ones((3, 3), np.uint8)
    for k in range(1, n):
        if stats[k, cv2.CC_STAT_AREA] < min_area:
            continue
        x, y, w, h = stats[k, :4]
        y0, x0 = max(y - 6, 0), max(x - 6, 0)
        sub = grey[y0 : y + h + 6, x0 : x + w + 6].astype(np.float64)
        grown = cv2.dilate((labels[y0 : y + h + 6, x0 : x + w + 6] == k).astype(np.uint8),
                           kernel, iterations=2)
        ring = cv2.dilate(grown, kernel, iterations=2).astype(bool) & ~grown.astype(bool)
        yy, xx = np.nonzero(grown)
        weight = np.clip(sub[yy, xx] - np.median(sub[ring]), 0.0, None)
        centres.append([x0 + np.sum(weight * xx) / weight.sum(),
                        y0 + np.sum(weight * yy) / weight.sum()])
        areas.append(stats[k, cv2.CC_STAT_AREA])
    return np.array(centres).reshape(-1, 2), np.array(areas, np.int64)


def _nearest(a, b):
    """Distance from each row of ``a`` to the nearest row of ``b``."""
    return np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2).min(axis=1)


@pytest.mark.parametrize("name", sorted(FRAMES))
@pytest.mark.parametrize("threshold", THRESHOLDS)
def test_grey_estimators_agree_with_opencv_and_each_other(shared_data, name, threshold):
    path, image = _frame(shared_data, name)
    grey = image[..., 0]
    level = 0.5 * float(grey.max()) if threshold is None else threshold
    reference, _ = opencv_reference(grey, level)
    assert len(reference) == FRAMES[name]
    found = {}
    for method in GREY:
        result = detect_markers(image, threshold=threshold, method=method)
        assert result.threshold == level
        leds = result.xy[result.quality["area"] >= 4]
        assert len(leds) == FRAMES[name], (method, result.notes)
        gap = _nearest(leds, reference)
        assert gap.max() < 0.2, (method, gap)
        found[method] = leds
    for a, b in itertools.combinations(GREY, 2):
        assert _nearest(found[a], found[b]).max() < 0.2, (a, b)


@pytest.mark.parametrize("method", ["weighted", "weighted-boundary"])
def test_the_issue_case_is_the_led_not_the_image_centre(shared_data, method):
    """Before: (785.4, 660.7), with a sum of 2.3 × 10⁶ over most of the image."""
    path, _ = _frame(shared_data, "smocap-ceiling-7-leds.png")
    result = detect_file(path, method=method, threshold=60)
    assert len(result) == 7
    assert _nearest(np.array([[1359.8, 563.3]]), result.xy)[0] < 0.3
    assert _nearest(np.array([[785.4, 660.7]]), result.xy)[0] > 100


@pytest.mark.parametrize("name", sorted(FRAMES))
@pytest.mark.parametrize("threshold", [35.0, 45.0, 60.0, 80.0, 100.0, 150.0])
def test_every_centre_lies_inside_its_own_blob(shared_data, name, threshold):
    """Every estimator, down to thresholds where the floor's noise makes thousands of
    blobs or one image-wide one (those are dropped with their count and a note). At 35 the
    floor's noise forms irregular blobs hundreds of pixels large whose boxes hold other
    blobs: there a centre is on a pixel of some blob inside its own blob's box (the
    processor's test), not always its own."""
    _, image = _frame(shared_data, name)
    grey = image[..., 0]
    n, labels, _, _ = cv2.connectedComponentsWithStats((grey > threshold).astype(np.uint8),
                                                       connectivity=8)
    for method in estimator_names():
        result = detect_markers(image, threshold=threshold, method=method)
        if len(result) == 0:
            assert result.notes and sum(result.dropped.values()) > 0 or n == 1, method
            continue
        inner = ~result.quality["border"]  # an edge blob's centre may lie beyond the edge
        assert_inside_blobs(result.xy[inner], labels, own=threshold > 35)
        if result.dropped["oversized"] or result.dropped["too_many"]:
            assert result.notes


def assert_inside_blobs(xy: np.ndarray, labels: np.ndarray, *, own: bool = True) -> None:
    """Each centre lies within the pixel squares of one component of ``labels`` (``own``:
    its own, each component holds one centre at most)."""
    h, w = labels.shape
    owner = np.full(len(xy), -1)
    for i, (x, y) in enumerate(xy):
        # the pixels whose squares hold the point (up to 4 on a pixel corner)
        xs = {int(np.floor(x + 0.5)), int(np.ceil(x - 0.5))}
        ys = {int(np.floor(y + 0.5)), int(np.ceil(y - 0.5))}
        hits = {labels[r, c] for r in ys for c in xs if 0 <= r < h and 0 <= c < w} - {0}
        assert len(hits) == 1, f"centre {i} at ({x:.3f}, {y:.3f}) is in no blob: {hits}"
        owner[i] = hits.pop()
    if own:
        assert len(np.unique(owner)) == len(owner), "two centres in one blob"
