"""Filters real systems have: static-reflection masks, area, circularity and border limits."""

import numpy as np
import pytest

from core.detect.estimators.registry import ESTIMATORS
from core.detect.masks import StaticMask
from core.detect.processor import detect_markers
from core.errors import FileFormatError, ImageError, InputError
from core.synth.disks import disk_coverage, render_disks

SHAPE = (80, 120)
REFLECTIONS = [[15.2, 12.6], [100.4, 60.3]]
MARKERS = [[50.3, 40.7], [80.6, 20.2]]


def _empty_frames(n=4, seed=0):
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n):
        img = render_disks(SHAPE, REFLECTIONS, 2.0, plateau=0.9, bits=8, noise=0.01, rng=rng)
        if i == 2:  # a flicker seen in one frame only
            img[70, 5] = 250
        frames.append(img)
    return frames


def test_learn_marks_pixels_above_threshold_in_any_frame_grown():
    frames = _empty_frames()
    raw = StaticMask.learn(frames, threshold=102, grow=0)
    above = np.any(np.stack(frames) > 102, axis=0)
    assert np.array_equal(raw.pixels, above)
    assert raw.pixels[70, 5]  # seen in one frame is enough
    grown = StaticMask.learn(frames, threshold=102, grow=2)
    ys, xs = np.nonzero(above)
    for y, x in zip(ys, xs, strict=True):
        assert grown.pixels[max(y - 2, 0):y + 3, max(x - 2, 0):x + 3].all()
    # nothing farther than 2 px (Chebyshev) from a reflection pixel
    d = np.min(np.maximum(np.abs(np.arange(SHAPE[0])[:, None, None] - ys),
                          np.abs(np.arange(SHAPE[1])[None, :, None] - xs)), axis=2)
    assert np.array_equal(grown.pixels, d <= 2)
    assert grown.n_pixels == int(grown.pixels.sum())
    assert grown.row_cumsum.shape == (SHAPE[0], SHAPE[1] + 1) and grown.row_cumsum.dtype == np.int32
    assert np.array_equal(grown.row_cumsum[:, 1:], np.cumsum(grown.pixels, axis=1))
    assert np.all(grown.row_cumsum[:, 0] == 0)


def test_default_threshold_is_half_full_scale_and_noise_is_not_masked():
    mask = StaticMask.learn(_empty_frames(), grow=0)
    above = np.any(np.stack(_empty_frames()) > 127.5, axis=0)
    assert np.array_equal(mask.pixels, above)
    assert mask.n_pixels < 40  # two small reflections + the flicker, no noise pixels


def test_detection_drops_blobs_on_the_mask_and_keeps_the_markers():
    mask = StaticMask.learn(_empty_frames(), threshold=102)
    live = render_disks(SHAPE, REFLECTIONS + MARKERS, 3.0, bits=8, noise=0.01, rng=9)
    found = detect_markers(live, threshold=102, method="centroid", mask=mask)
    assert len(found) == 2
    assert np.allclose(np.sort(found.xy[:, 0]), [50.3, 80.6], atol=0.2)
    assert any("static reflections" in n for n in found.notes)
    # a plain boolean array works the same
    plain = detect_markers(live, threshold=102, method="centroid", mask=mask.pixels)
    assert np.array_equal(plain.xy, found.xy)
    # without the mask the reflections are found
    assert len(detect_markers(live, threshold=102, method="centroid")) == 4


def test_a_marker_touching_the_grown_margin_is_dropped():
    frames = _empty_frames()
    reflection_rows = np.nonzero(StaticMask.learn(frames, threshold=102, grow=0).pixels[:, 15])[0]
    live = render_disks(SHAPE, [[15.2, 24.0]], 3.0, bits=8)
    marker_rows = np.nonzero(live[:, 15] > 102)[0]
    gap = marker_rows.min() - reflection_rows.max()  # rows from the reflection to the marker
    assert gap >= 3
    assert len(detect_markers(live, threshold=102, method="centroid")) == 1
    near = StaticMask.learn(frames, threshold=102, grow=int(gap) - 1)
    assert len(detect_markers(live, threshold=102, method="centroid", mask=near)) == 1
    touching = StaticMask.learn(frames, threshold=102, grow=int(gap))
    assert len(detect_markers(live, threshold=102, method="centroid", mask=touching)) == 0


def test_mask_of_another_size_is_refused():
    mask = StaticMask.learn([np.zeros((10, 10), np.uint8)])
    with pytest.raises(InputError, match="shape 10x10"):
        detect_markers(np.full(SHAPE, 0, np.uint8) + np.eye(*SHAPE, dtype=np.uint8) * 200,
                       threshold=100, mask=mask)


@pytest.mark.parametrize("suffix", [".npz", ".png"])
def test_save_and_load_round_trip(tmp_path, suffix):
    mask = StaticMask.learn(_empty_frames(), threshold=102)
    path = mask.save(tmp_path / f"cam0{suffix}")
    again = StaticMask.load(path)
    assert np.array_equal(again.pixels, mask.pixels)
    assert np.array_equal(again.row_cumsum, mask.row_cumsum)


def test_bad_mask_files(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        StaticMask.load(tmp_path / "none.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(FileFormatError):
        StaticMask.load(tmp_path / "junk.npz")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(FileFormatError):
        StaticMask.load(tmp_path / "junk.png")
    np.savez(tmp_path / "short.npz", version=1, shape=np.array([100, 100]), bits=np.zeros(3, np.uint8))
    with pytest.raises(FileFormatError, match="truncated"):
        StaticMask.load(tmp_path / "short.npz")
    np.savez(tmp_path / "other.npz", something=np.zeros(3))
    with pytest.raises(FileFormatError):
        StaticMask.load(tmp_path / "other.npz")
    with pytest.raises(InputError, match=".png or .npz"):
        StaticMask.from_pixels(np.zeros((3, 3), bool)).save(tmp_path / "mask.txt")


def test_bad_learning_inputs():
    with pytest.raises(InputError, match="no frames"):
        StaticMask.learn([])
    with pytest.raises(InputError, match="sequence of images"):
        StaticMask.learn(np.zeros((5, 5), np.uint8))
    with pytest.raises(ImageError, match="frame 1 has shape"):
        StaticMask.learn([np.zeros((5, 5), np.uint8), np.zeros((5, 6), np.uint8)])
    with pytest.raises(InputError, match="grow"):
        StaticMask.learn([np.zeros((5, 5), np.uint8)], grow=-1)
    with pytest.raises(InputError, match="threshold"):
        StaticMask.learn([np.zeros((5, 5), np.uint8)], threshold=np.nan)
    with pytest.raises(ImageError):
        StaticMask.learn([np.full((5, 5), np.nan)])
    with pytest.raises(InputError, match="shape"):
        StaticMask.from_pixels(np.zeros((2, 2, 2)))


def test_learn_from_a_stacked_array_and_bgr_colour_frames():
    frames = np.stack(_empty_frames())
    assert np.array_equal(StaticMask.learn(frames).pixels, StaticMask.learn(list(frames)).pixels)
    colour = np.zeros((20, 20, 3), np.uint8)
    colour[5, 5] = (255, 0, 0)  # blue in BGR: luma 0.114 * 255 = 29
    colour[10, 10] = (0, 0, 255)  # red in BGR: luma 0.299 * 255 = 76
    mask = StaticMask.learn([colour], threshold=50, grow=0, channel_order="bgr")
    assert mask.pixels[10, 10] and not mask.pixels[5, 5]


def _areas_image():
    # disks of radius 1.5, 3 and 6 px: areas about 7, 28 and 113 px
    cov = disk_coverage(SHAPE, [[20.0, 20.0], [60.0, 20.0], [90.0, 50.0]], [1.5, 3.0, 6.0])
    return np.rint(cov * 204).astype(np.uint8)


def test_min_and_max_area():
    img = _areas_image()
    every = detect_markers(img, threshold=102, method="centroid")
    areas = sorted(every.quality["area"].tolist())
    assert len(every) == 3 and areas[0] < 15 < areas[1] < 50 < areas[2]
    big = detect_markers(img, threshold=102, method="centroid", min_area=15)
    assert sorted(big.quality["area"].tolist()) == areas[1:]
    assert any("smaller than 15" in n for n in big.notes)
    small = detect_markers(img, threshold=102, method="centroid", max_area=50)
    assert sorted(small.quality["area"].tolist()) == areas[:2]
    assert any("larger than 50" in n for n in small.notes)
    mid = detect_markers(img, threshold=102, method="centroid", min_area=15, max_area=50)
    assert mid.quality["area"].tolist() == [areas[1]]
    # limits equal to a blob's area keep it
    exact = detect_markers(img, threshold=102, method="centroid", min_area=areas[1], max_area=areas[1])
    assert exact.quality["area"].tolist() == [areas[1]]


def test_drop_border():
    img = render_disks(SHAPE, [[1.0, 40.0], [60.0, 40.0], [60.0, 78.5]], 3.0, bits=8)
    every = detect_markers(img, threshold=102, method="centroid")
    assert every.quality["border"].sum() == 2
    inner = detect_markers(img, threshold=102, method="centroid", drop_border=True)
    assert len(inner) == 1 and not inner.quality["border"].any()
    assert any("image edge" in n for n in inner.notes)


def _circularity_methods():
    """Estimators that report a ``circularity`` quality (ring, circle, ... when present)."""
    img = render_disks(SHAPE, [[60.2, 40.3]], 4.0, bits=8)
    names = []
    for name in ESTIMATORS:
        try:
            q = detect_markers(img, threshold=102, method=name).quality
        except (ImportError, AttributeError):
            continue
        if "circularity" in q:
            names.append(name)
    return names


def test_min_circularity_drops_elongated_blobs():
    methods = _circularity_methods()
    if not methods:
        pytest.skip("no registered estimator reports circularity yet")
    disk = disk_coverage(SHAPE, [[30.3, 40.6]], 5.0)
    streak = disk_coverage(SHAPE, [[x, 40.0] for x in np.linspace(70, 100, 31)], 2.5)
    img = np.rint(np.minimum(disk + streak, 1) * 204).astype(np.uint8)
    for name in methods:
        every = detect_markers(img, threshold=102, method=name)
        assert len(every) == 2, name
        circ = every.quality["circularity"]
        round_one = int(np.argmin(np.abs(every.xy[:, 0] - 30.3)))
        assert circ[round_one] > circ[1 - round_one], name
        cut = 0.5 * (circ[0] + circ[1])
        kept = detect_markers(img, threshold=102, method=name, min_circularity=cut)
        assert len(kept) == 1 and abs(kept.xy[0, 0] - 30.3) < 0.3, name
        assert any("circularity" in n for n in kept.notes), name
