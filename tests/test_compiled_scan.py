"""The compiled scan (core.detect.kernels.scan) finds exactly OpenCV's 8-connected components."""

import cv2
import numpy as np
import pytest

from core.detect.blobs import extract_blobs, find_blobs_general
from core.detect.kernels import scan as compiled_scan
from core.detect.kernels.scan import MAX_RUNS, cut_grown, find_components

pytestmark = pytest.mark.skipif(not compiled_scan.AVAILABLE, reason="numba is not installed")


def _reference(image, threshold, level):
    """Boxes, comparator blob counts and first comparator pixels by OpenCV's labelling."""
    n, labels = cv2.connectedComponents((image > level).astype(np.uint8), connectivity=8)
    flat = labels.ravel()
    ids, first_pixel = np.unique(flat, return_index=True)
    order = ids[ids > 0][np.argsort(first_pixel[ids > 0])]  # raster order of first pixels
    _, comp_labels = cv2.connectedComponents((image > threshold).astype(np.uint8),
                                             connectivity=8)
    boxes, blobs, first = [], [], []
    for label in order:
        ys, xs = np.nonzero(labels == label)
        boxes.append([xs.min(), ys.min(), xs.max(), ys.max()])
        inside = (labels == label) & (comp_labels > 0)
        blobs.append(len(np.unique(comp_labels[inside])))
        hits = np.flatnonzero(inside.ravel())
        first.append(hits[0] if len(hits) else -1)
    return (np.array(boxes, np.int64).reshape(-1, 4), np.array(blobs, np.int64),
            np.array(first, np.int64))


def _check(image, threshold, level):
    found = find_components(image, threshold, level)
    assert found is not None
    boxes, blobs, first = _reference(image, threshold, level)
    np.testing.assert_array_equal(found.boxes, boxes)
    np.testing.assert_array_equal(found.blobs, blobs)
    np.testing.assert_array_equal(found.first, first)
    return found


@pytest.mark.parametrize("width", [1, 2, 31, 32, 33, 63, 255, 256, 257, 300, 513, 1280])
@pytest.mark.parametrize("density", [0.02, 0.3, 0.7])
def test_random_images_equal_opencvs_components(width, density):
    """The compiled components are OpenCV's; a frame with more runs than the scan's room
    (:data:`MAX_RUNS`, or one run per ``PIXELS_PER_RUN`` pixels if more) is left to the
    general path instead."""
    from core.detect.kernels.scan import PIXELS_PER_RUN

    rng = np.random.default_rng(width)
    image = np.where(rng.random((37, width)) < density,
                     rng.integers(50, 256, (37, width)), 0).astype(np.uint8)
    runs = 0  # the most runs of the selection level's and of the comparator's
    for level in (49, 150):
        above = np.pad(image > level, ((0, 0), (1, 0)))
        runs = max(runs, int(np.count_nonzero(above[:, 1:] & ~above[:, :-1])))
    if runs > max(MAX_RUNS, image.size // PIXELS_PER_RUN):
        assert find_components(image, 150, 49) is None
        return
    _check(image, 150, 49)
    _check(image, 150, 150)  # comparator only: one blob per component


def test_runs_across_block_ends_and_whole_rows():
    image = np.zeros((6, 600), np.uint8)
    image[0, :] = 200  # a whole row
    image[2, 250:270] = 200  # across the first block's end
    image[2, 28:36] = 120  # across a sub-block's end, above the level only ...
    image[2, 31:33] = 220  # ... with a comparator run inside
    image[3, 270] = 200  # diagonal neighbour of the run's last pixel
    image[5, 599] = 200  # the last pixel
    found = _check(image, 150, 100)
    assert len(found.boxes) == 4


def test_uint16_and_fractional_levels():
    rng = np.random.default_rng(2)
    image = rng.integers(0, 4096, (50, 70)).astype(np.uint16) * (rng.random((50, 70)) < 0.2)
    image = image.astype(np.uint16)
    _check(image, 2000.5, 1000.0)
    _check(image, 2000.0, 999.9)


def test_touching_markers_are_one_component_with_two_blobs():
    image = np.zeros((20, 30), np.uint8)
    image[5:10, 5:10] = 200
    image[5:10, 11:16] = 200
    image[5:10, 10] = 80  # joins them above the selection level only
    found = _check(image, 150, 50)
    assert found.blobs.tolist() == [2]


def test_levels_above_the_dtype_find_nothing():
    image = np.full((8, 8), 255, np.uint8)
    found = find_components(image, 300.0, 300.0)
    assert len(found.boxes) == 0
    found = find_components(image, 300.0, 100.0)  # components, but no comparator pixel
    assert found.blobs.tolist() == [0] and found.first.tolist() == [-1]


def test_cases_it_leaves_to_the_general_path():
    checker = (np.indices((600, 600)).sum(axis=0) % 2 * 200).astype(np.uint8)
    assert checker.size // 2 > MAX_RUNS
    assert find_components(checker, 100, 50) is None  # too many runs
    assert find_components(checker[:, ::2], 100, 50) is None  # not C-contiguous
    assert find_components(checker.astype(np.float32), 100, 50) is None
    assert find_components(np.zeros((0, 5), np.uint8), 100, 50) is None
    # extract_blobs still finds the blobs of such a frame
    blobs = extract_blobs(checker[:40, :40], threshold=100, level=50)
    assert blobs.n_blobs == 1  # a checkerboard is one 8-connected blob


def test_cut_grown_keeps_the_grown_box_and_zeroes_the_rest():
    image = np.arange(1, 101, dtype=np.uint8).reshape(10, 10)
    out = cut_grown(image, np.array([[2, 3]]), np.array([[3, 3, 5, 6]]), 5, 2)
    assert out.shape == (1, 7, 7)
    expected = np.zeros((7, 7), np.uint8)
    expected[0:4, 1:4] = image[3:7, 3:6]
    np.testing.assert_array_equal(out[0], expected)


def test_comparator_only_selection_takes_the_one_pass_path():
    rng = np.random.default_rng(4)
    image = np.zeros((120, 160), np.uint8)
    for y, x in np.mgrid[10:110:25, 10:150:25].reshape(2, -1).T + rng.integers(0, 5, (24, 2)):
        image[y - 2:y + 3, x - 2:x + 3] = 200
    for level in (150.0, 60.0):
        fast = extract_blobs(image, threshold=150, level=level, mode="above")
        general = find_blobs_general(image, threshold=150, level=level, mode="above")
        assert fast.one_pass
        np.testing.assert_array_equal(fast.segments.y, general.segments.y)
        np.testing.assert_array_equal(fast.segments.x2, general.segments.x2)
        np.testing.assert_array_equal(fast.segments.blob, general.segments.blob)


def test_room_for_runs_grows_with_the_frame():
    """A large frame with more runs than MAX_RUNS, but fewer than one per PIXELS_PER_RUN
    pixels, still takes the compiled scan: the cost stays linear in the pixels (a 2 x 2
    tiling of a crowded frame once fell to the general path and cost three times as much
    per pixel)."""
    from core.detect.kernels.scan import PIXELS_PER_RUN

    image = np.zeros((1200, 2400), np.uint8)
    image[::6, ::6] = 200  # one-pixel dots: one run each
    runs = int(np.count_nonzero(image))
    assert MAX_RUNS < runs < image.size // PIXELS_PER_RUN
    found = find_components(image, 100, 50)
    assert found is not None and len(found.boxes) == runs


@pytest.mark.skipif(not compiled_scan.AVAILABLE, reason="numba is not installed")
@pytest.mark.parametrize("name", ["markers", "gradient", "speckles", "lamps"])
def test_the_stacks_boxes_and_areas_from_the_scan_are_its_masks(name):
    """The one-pass window stack takes its comparator boxes and areas from the scan; they
    are the boxes and pixel counts of its comparator masks, window by window."""
    from core.detect.components import window_cut
    from core.detect.windows import mask_boxes
    from core.synth.adversarial import frames

    frame = frames([name])[name]
    image = frame.image if frame.image.ndim == 2 else cv2.cvtColor(frame.image,
                                                                    cv2.COLOR_BGR2GRAY)
    cut = window_cut(image, threshold=frame.threshold, level=0.6 * frame.threshold,
                     mode="neighbours", background=None)
    assert cut is not None and cut.stack is not None and len(cut.stack) > 0
    np.testing.assert_array_equal(cut.stack.boxes(),
                                  mask_boxes(cut.stack.comp, cut.stack.corner))
    k = len(cut.stack)
    np.testing.assert_array_equal(cut.stack.areas(),
                                  np.count_nonzero(cut.stack.comp.reshape(k, -1), axis=1))
