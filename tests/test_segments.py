"""Run-length segments and 8-connected blobs, checked against OpenCV's labelling."""

import cv2
import numpy as np
import pytest

from core.detect.estimators.coverage import pixel_coverage
from core.detect.segments import (
    dilate_segments,
    find_segments,
    merge_segments,
    segment_pixels,
    segments_from_mask,
)
from core.detect.selection import bytes_per_frame, select_pixels
from core.errors import ImageError
from core.synth.disks import disk_coverage


def _mask_from_segments(seg, shape):
    out = np.zeros(shape, dtype=np.int32) - 1
    s, x = segment_pixels(seg.x1, seg.x2)
    out[seg.y[s], x] = seg.blob[s]
    return out


@pytest.mark.parametrize("density", [0.05, 0.3, 0.6])
def test_blobs_match_opencv_8_connectivity(density):
    rng = np.random.default_rng(3)
    img = (rng.random((60, 80)) < density).astype(np.uint8)
    seg = find_segments(img, 0)
    n_cv, lab_cv = cv2.connectedComponents(img, connectivity=8)
    assert seg.n_blobs == n_cv - 1
    ours = _mask_from_segments(seg, img.shape)
    assert np.array_equal(ours >= 0, img > 0)
    # same partition: a one-to-one map between our labels and OpenCV's
    pairs = np.unique(np.column_stack([ours[img > 0], lab_cv[img > 0]]), axis=0)
    assert len(pairs) == seg.n_blobs
    assert seg.blob_areas().sum() == img.sum()


def test_segment_fields_follow_the_paper():
    img = np.zeros((5, 10), dtype=np.uint8)
    img[2, 3:7] = 200  # pixels 3..6
    seg = find_segments(img, 100)
    assert (seg.y.tolist(), seg.x2.tolist(), seg.dx.tolist()) == ([2], [6], [4])
    # equation (1)'s mid-segment, in pixel-centre coordinates
    assert (seg.x2 + 0.5 - seg.dx / 2).tolist() == [4.5]


def test_one_pixel_blob_border_blobs_and_diagonal_touch():
    img = np.zeros((6, 6), dtype=np.uint8)
    img[0, 0] = 1  # corner, touches border
    img[3, 3] = 1
    img[4, 4] = 1  # diagonal neighbour of (3, 3): same blob
    seg = find_segments(img, 0)
    assert seg.n_blobs == 2
    assert seg.touches_border().tolist() == [True, False]
    assert seg.blob_areas().tolist() == [1, 2]


def test_empty_and_full_images():
    seg = find_segments(np.zeros((4, 4)), 0.5)
    assert seg.n_blobs == 0 and len(seg) == 0
    seg = find_segments(np.ones((4, 4)), 0.5)
    assert seg.n_blobs == 1 and seg.blob_areas().tolist() == [16]


def test_find_segments_rejects_non_2d():
    with pytest.raises(ImageError, match="shape"):
        find_segments(np.zeros((2, 2, 2)), 0)


def test_dilation_matches_opencv():
    rng = np.random.default_rng(5)
    img = (rng.random((40, 50)) < 0.05).astype(np.uint8)
    y, x1, x2 = segments_from_mask(img)
    dy, dx1, dx2 = dilate_segments(y, x1, x2, img.shape)
    ours = np.zeros_like(img)
    s, x = segment_pixels(dx1, dx2)
    ours[dy[s], x] = 1
    assert np.array_equal(ours, cv2.dilate(img, np.ones((3, 3), np.uint8)))
    # non-overlapping, raster-ordered runs
    key = dy.astype(np.int64) * 100 + dx1
    assert np.all(np.diff(key) > 0)


def test_pixel_coverage_matches_supersampling():
    rng = np.random.default_rng(7)
    n = 2000
    grid = (np.arange(n) + 0.5) / n - 0.5
    for _ in range(20):
        r = rng.uniform(0.4, 6.0)
        x0, y0 = rng.uniform(-0.5, 0.5, 2)
        # a pixel the circle's edge crosses
        ang = rng.uniform(0, 2 * np.pi)
        px, py = np.rint(x0 + r * np.cos(ang)), np.rint(y0 + r * np.sin(ang))
        gx, gy = np.meshgrid(px + grid, py + grid)
        expected = np.mean((gx - x0) ** 2 + (gy - y0) ** 2 <= r * r)
        assert abs(pixel_coverage(px, py, x0, y0, r) - expected) < 2e-3


def test_disk_coverage_area_is_exact():
    img = disk_coverage((40, 40), [(19.3, 20.6)], 7.25)
    assert abs(img.sum() - np.pi * 7.25**2) < 1e-9


def _two_disks(noise=0.0):
    cov = disk_coverage((40, 60), [(15.2, 20.4), (42.7, 18.1)], 4.0)
    rng = np.random.default_rng(0)
    return np.clip(np.rint((10 + 200 * cov + rng.normal(0, noise, cov.shape))), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("mode", ["above", "neighbours", "boundary"])
def test_selection_modes(mode):
    img = _two_disks()
    seg = find_segments(img, 110)
    px = select_pixels(img, seg, level=20, mode=mode)
    assert px.n_blobs == 2
    assert np.all(np.diff(px.ptr) > 0)
    # every selected pixel belongs to the disk it is nearest to
    centres = np.array([(15.2, 20.4), (42.7, 18.1)])
    d = np.hypot(px.x[:, None] - centres[None, :, 0], px.y[:, None] - centres[None, :, 1])
    nearest = np.argmin(d, axis=1)
    # blobs are numbered in raster order: the second disk starts higher up
    assert np.array_equal(nearest, 1 - px.blob)
    assert np.allclose(px.background, 10, atol=0.1)  # trimmed mean keeps faint tails
    if mode != "boundary":
        assert np.allclose(px.plateau, 210)
    if mode == "neighbours":
        assert np.any(~px.above) and np.all(px.value[~px.above] <= 20)
    if mode == "above":
        assert np.all(px.above)


def test_selection_volumes_are_ordered():
    img = _two_disks()
    seg = find_segments(img, 110)
    sel = {m: select_pixels(img, seg, level=20, mode=m) for m in ("above", "neighbours", "boundary")}
    sizes = {m: bytes_per_frame(seg, p) for m, p in sel.items()}
    assert bytes_per_frame(seg) < sizes["above"] < sizes["neighbours"]
    # small markers: boundary mode stores fewer grey values but more (shorter) runs
    assert len(sel["boundary"]) < len(sel["neighbours"])
    assert bytes_per_frame(seg) < sizes["boundary"]


def test_touching_blobs_share_a_low_region():
    cov = disk_coverage((30, 40), [(14.0, 15.0), (22.6, 15.0)], 4.0)
    img = np.rint(255 * cov).astype(np.uint8)
    seg = find_segments(img, 200)
    assert seg.n_blobs == 2
    px = select_pixels(img, seg, level=5, mode="neighbours")
    assert px.shared.tolist() == [True, True]
    xs = [px.x[px.blob == k].mean() for k in range(2)]
    assert xs[0] < 18.3 < xs[1]


@pytest.mark.parametrize("density", [0.05, 0.3, 0.6])
def test_both_labelling_routes_agree(density, monkeypatch):
    # without numba, small images are scanned whole and labelled on a mask by OpenCV
    import core.detect.segments as segments
    from core.detect.kernels import scan as compiled_scan

    monkeypatch.setattr(compiled_scan, "AVAILABLE", False)
    rng = np.random.default_rng(4)
    img = (rng.random((70, 90)) < density).astype(np.uint8)
    y, x1, x2 = segments_from_mask(img)
    small = segments.label_segments(y, x1, x2, img.shape[1])
    monkeypatch.setattr(segments, "_SMALL_AREA", 0)
    # large images: runs from the contours' boxes, blobs from the graph of segments
    for whole, traced in zip((y, x1, x2), segments_from_mask(img), strict=True):
        assert np.array_equal(whole, traced)
    graph = segments.label_segments(y, x1, x2, img.shape[1])
    assert small[1] == graph[1] > 1
    assert np.array_equal(small[0], graph[0])


@pytest.mark.parametrize("density", [0.05, 0.3, 0.6])
@pytest.mark.parametrize("width", [90, 3000])
def test_compiled_labelling_equals_opencvs_and_the_graphs(density, width, monkeypatch):
    import core.detect.segments as segments
    from core.detect.kernels import scan as compiled_scan

    if not compiled_scan.AVAILABLE:
        pytest.skip("numba is not installed")
    rng = np.random.default_rng(5)
    img = (rng.random((70, width)) < density).astype(np.uint8)
    y, x1, x2 = segments_from_mask(img)
    compiled = segments.label_segments(y, x1, x2, img.shape[1])
    monkeypatch.setattr(compiled_scan, "AVAILABLE", False)
    arrays = segments.label_segments(y, x1, x2, img.shape[1])  # mask or graph by the area
    assert compiled[1] == arrays[1] > 1
    assert np.array_equal(compiled[0], arrays[0])


@pytest.mark.parametrize("compiled", [True, False])
def test_merged_parts_are_the_whole_images_segments(compiled, monkeypatch):
    """Blobs found on parts of an image (its left and right halves, blobs split between
    them numbered apart) merge to the whole image's runs in raster order, each blob
    renumbered in raster order of its first run, by the compiled merge and by the array
    code alike; the labels say where each part's blobs went."""
    from core.detect.kernels import scan

    if compiled and not scan.AVAILABLE:
        pytest.skip("the compiled merge needs numba")
    monkeypatch.setattr(scan, "AVAILABLE", compiled)
    rng = np.random.default_rng(3)
    image = (rng.random((40, 64)) < 0.2).astype(np.uint8) * 255
    image[:, 31] = 0  # the halves' blobs do not touch: the parts hold disjoint blobs
    whole = find_segments(image, 100)
    left, right = image.copy(), image.copy()
    left[:, 32:], right[:, :32] = 0, 0
    parts = [find_segments(right, 100), find_segments(left, 100)]
    merged, labels = merge_segments(parts, image.shape)
    for field in ("y", "x2", "dx", "blob"):
        np.testing.assert_array_equal(getattr(merged, field), getattr(whole, field))
    assert merged.n_blobs == whole.n_blobs
    for part, new in zip(parts, labels, strict=True):
        np.testing.assert_array_equal(merged.blob_bboxes()[new], part.blob_bboxes())
