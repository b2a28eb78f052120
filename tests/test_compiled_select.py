"""The compiled crop selection (core.detect.kernels.crops) gives the general path's results."""

import numpy as np
import pytest

from core.detect.kernels import scan as compiled_scan
from core.detect.kernels.crops import group_blobs
from core.detect.segments import find_segments
from core.detect.selection import select_pixels
from core.synth.disks import render_disks

pytestmark = pytest.mark.skipif(not compiled_scan.AVAILABLE, reason="numba is not installed")

SEG = ("y", "x2", "dx", "blob")
PIX = ("y", "x", "value", "blob", "ptr", "above", "background", "plateau", "shared")


def _whole(crop, threshold, level, mode, background=None, grey=True):
    """group_blobs with one crop, the whole image, every blob kept."""
    h, w = crop.shape
    rect = np.array([[0, 0, w - 1, h - 1]])
    return group_blobs(crop, rect, rect, [0, 1], threshold, level, mode, background, grey)


def _compare(crop, threshold, level, mode, background=None):
    got = _whole(crop, threshold, level, mode, background)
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
    assert _whole(crop.astype(np.float32), 100, 40.0, "neighbours") is None
    assert _whole(crop, 100, 40.0, "boundary") is None
    assert _whole(crop, 100, 40.0, "above", grey=False)[1] is None


@pytest.mark.parametrize("mode", ["neighbours", "above"])
def test_several_crops_equal_the_array_code_crop_by_crop(mode):
    from core.detect.crops import crops_by_arrays

    rng = np.random.default_rng(9)
    centres = rng.uniform(5, 115, (14, 2)) * [1.5, 1.0]
    image = render_disks((120, 180), centres, 3.5, bits=8, noise=0.02, background=0.05,
                         rng=9)
    view = np.ones((120, 360), np.uint8)[:, ::2]  # a view that is not C-contiguous
    view[:] = image
    rects = np.array([[0, 0, 70, 60], [60, 40, 179, 119], [100, 0, 150, 30]])
    members = np.array([[5, 5, 40, 30], [30, 20, 70, 60], [60, 40, 179, 119],
                        [100, 0, 150, 30]])
    box_ptr = np.array([0, 2, 3, 4])
    want_seg, want_px = crops_by_arrays(image, rects, members, box_ptr, 102.0, 25.5, mode, None,
                                        True)
    for img in (image, view):
        seg, px = group_blobs(img, rects, members, box_ptr, 102, 25.5, mode, None, True)
        assert seg.n_blobs == sum(p.n_blobs for p in want_px) > 3
        _assert_crop_by_crop(seg, px, want_seg, want_px)


def _assert_crop_by_crop(seg, px, want_seg, want_px):
    """The kernel's segments and pixels of several crops are the array code's, crop after
    crop (blobs numbered on)."""
    for f in SEG:
        np.testing.assert_array_equal(
            getattr(seg, f), np.concatenate([getattr(w, f) + (o if f == "blob" else 0)
                                             for w, o in _offsets(want_seg)]), err_msg=f)
    for f in ("y", "x", "value", "above", "background", "plateau", "shared"):
        np.testing.assert_array_equal(
            getattr(px, f), np.concatenate([getattr(w, f) for w in want_px]), err_msg=f)


def _offsets(parts):
    """Each part with the number of blobs before it."""
    out, n = [], 0
    for p in parts:
        out.append((p, n))
        n += p.n_blobs
    return out


@pytest.mark.parametrize("order", ["random", "sorted", "reversed", "constant", "outlier",
                                   "two levels"])
def test_the_counted_median_is_the_sorted_median(order):
    """The local floor's median (counted, over coarse bins where the values span many
    levels) is exactly the median of the sorted values, for odd and even counts, ties, a
    dense cluster beside one far value (the coarse bin then holds nearly every value) and
    two far levels (the middle ranks in different bins); the values are left as they
    were."""
    from core.detect.kernels.floors import median_of

    rng = np.random.default_rng(5)
    for n in list(range(1, 40)) + [255, 256, 1000, 4097]:
        values = rng.integers(0, 7 if n % 3 else 65536, n).astype(np.float64)
        if order == "sorted":
            values.sort()
        elif order == "reversed":
            values = np.sort(values)[::-1].copy()
        elif order == "constant":
            values[:] = 42.0
        elif order == "outlier":
            values = rng.permutation(np.arange(n) % 300).astype(np.float64)
            values[0] = 65535.0
        elif order == "two levels":
            values = np.where(np.arange(n) % 2, 65535.0, 3.0)
        ordered = np.sort(values)
        want = 0.5 * (ordered[(n - 1) // 2] + ordered[n // 2])
        given = values.copy()
        for bins in (1024, 256):
            assert median_of(given, n, np.empty(bins, np.int64), np.empty(n)) == want, n
            np.testing.assert_array_equal(given, values)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_the_compiled_local_floor_is_the_array_floor(dtype):
    """The crop kernel's floor of a box border (counted, over coarse bins where the values
    span many levels) is :func:`core.detect.crops.local_floor`'s, boxes on the image edges
    and one pixel wide included."""
    from core.detect.crops import FLOOR_SIGMAS, local_floor
    from core.detect.kernels.floors import border_floor

    rng = np.random.default_rng(3)
    h, w = 40, 50
    top = np.iinfo(dtype).max
    for spread in (3, 200, top):
        image = np.clip(rng.normal(top / 3, spread, (h, w)), 0, top).astype(dtype)
        x0 = rng.integers(0, w, 200)
        y0 = rng.integers(0, h, 200)
        boxes = np.column_stack([x0, y0, np.minimum(x0 + rng.integers(0, 30, 200), w - 1),
                                 np.minimum(y0 + rng.integers(0, 30, 200), h - 1)])
        boxes[:4] = [[0, 0, w - 1, h - 1], [0, 5, w - 1, 5], [7, 0, 7, h - 1], [3, 3, 3, 3]]
        want = local_floor(image, boxes)
        scratch, work = np.empty(2 * (h + w)), np.empty(2 * (h + w))
        for counts in (np.empty(1024, np.int64), np.empty(256, np.int64)):
            got = [border_floor(image, *box, FLOOR_SIGMAS, scratch, counts, work)
                   for box in boxes]
            np.testing.assert_array_equal(got, want)


def test_group_median_of_bright_16_bit_values_does_not_wrap():
    """The mean of two middle 16-bit levels is taken in float64: 65 535 and 65 533 give
    65 534, not their sum wrapped round 2**16."""
    from core.detect.selection import group_median

    values = np.array([65535, 65533, 7, 9, 65535, 65535], np.uint16)
    groups = np.array([0, 0, 1, 1, 2, 2])
    np.testing.assert_array_equal(group_median(values, groups, 3), [65534.0, 8.0, 65535.0])


@pytest.mark.parametrize("mode", ["neighbours", "above"])
@pytest.mark.parametrize("scale", [1, 257])
def test_crowded_blobs_on_a_lit_floor_equal_the_array_code(mode, scale):
    """Noise blobs on a background near the threshold (a lamp's halo): the floor of each
    blob's crop reaches the threshold, so the kernel selects on the blob's box grown by
    2 px, one blob at a time, where most such boxes also hold pixels of other blobs; its
    segments and pixels are the array code's on the whole crops, 8- and 16-bit."""
    from core.detect.crops import crops_by_arrays, local_floor, reach_boxes

    rng = np.random.default_rng(21)
    image = (np.clip(rng.normal(96, 6, (70, 90)), 0, 255).astype(np.uint16) * scale)
    image = image.astype(np.uint8) if scale == 1 else image
    threshold, level = 100.0 * scale, 50.0 * scale
    blobs = find_segments(image, threshold)
    boxes = blobs.blob_bboxes()
    start = np.unique(blobs.blob, return_index=True)[1]
    first = np.column_stack([blobs.x1[start], blobs.y[start]])
    members = np.column_stack([first, first]).astype(np.int64)
    outer = reach_boxes(boxes, image.shape)[0]
    tight = np.clip(boxes + [-2, -2, 2, 2], 0, [89, 69, 89, 69])
    ptr = np.arange(len(boxes) + 1)
    loose = np.ones(len(boxes), bool)
    seg, px = group_blobs(image, outer, members, ptr, threshold, level, mode, None, True,
                          loose, tight)
    want_seg, want_px = crops_by_arrays(image, outer, members, ptr, threshold, level, mode,
                                        None, True, loose)
    crowded = [np.count_nonzero(image[y0:y1 + 1, x0:x1 + 1] > threshold) > area
               for (x0, y0, x1, y1), area in zip(tight, blobs.blob_areas(), strict=True)]
    assert len(boxes) > 100 and np.mean(crowded) > 0.5
    assert np.mean(local_floor(image, outer) >= threshold) > 0.9
    assert seg.n_blobs == len(boxes)
    _assert_crop_by_crop(seg, px, want_seg, want_px)
