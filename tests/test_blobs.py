"""The one-pass blob extraction gives exactly what the general path gives, in every form."""

import numpy as np
import pytest

from core.detect.blobs import extract_blobs, find_blobs_general
from core.synth.disks import render_disks

FIELDS_SEG = ("y", "x2", "dx", "blob")


@pytest.fixture(autouse=True, params=["compiled", "contours"])
def front_end(request, monkeypatch):
    """Every test with both ways of finding the components: the compiled scan and, as
    without numba, OpenCV's contours on 2 × 2 cells."""
    from core.detect.kernels import scan as compiled_scan

    if request.param == "compiled" and not compiled_scan.AVAILABLE:
        pytest.skip("numba is not installed")
    if request.param == "contours":
        monkeypatch.setattr(compiled_scan, "AVAILABLE", False)
    return request.param
FIELDS_PIX = ("y", "x", "value", "blob", "ptr", "above", "plateau", "background")


def _scene(seed, n=40, shape=(300, 400), radius=(1.0, 6.0), margin=-3.0, bits=8, noise=0.01):
    rng = np.random.default_rng(seed)
    # well separated centres (the fast path's case), some clipped by the image edge
    pts = []
    while len(pts) < n:
        p = rng.uniform([margin, margin], [shape[1] - margin, shape[0] - margin])
        if all(np.hypot(*(p - q)) > 2 * radius[1] + 6 for q in pts):
            pts.append(p)
    radii = rng.uniform(*radius, n)
    return render_disks(shape, np.array(pts), radii, bits=bits, noise=noise, background=0.05, rng=seed)


def _same(a, b):
    for f in FIELDS_SEG:
        assert np.array_equal(getattr(a.segments, f), getattr(b.segments, f)), f
    for f in FIELDS_PIX:
        np.testing.assert_allclose(getattr(a.pixels, f), getattr(b.pixels, f), err_msg=f)
    assert np.array_equal(a.areas(), b.areas())
    assert np.array_equal(a.touches_border(), b.touches_border())
    assert a.bytes_per_frame(grey=True) == b.bytes_per_frame(grey=True)
    assert a.bytes_per_frame(grey=False) == b.bytes_per_frame(grey=False)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("mode", ["neighbours", "above"])
def test_fast_path_equals_general_path(seed, mode):
    img = _scene(seed)
    fast = extract_blobs(img, threshold=110, level=35, mode=mode)
    assert fast.one_pass, "the scene should take the one-pass path"
    _same(fast, find_blobs_general(img, threshold=110, level=35, mode=mode))


def test_uint16_and_float_images_take_the_fast_path():
    img8 = _scene(1)
    for img, t, lv in ((img8.astype(np.uint16) * 16, 1760, 560), (img8 / 255.0, 110 / 255, 35 / 255)):
        fast = extract_blobs(img, threshold=t, level=lv)
        assert fast.one_pass
        _same(fast, find_blobs_general(img, threshold=t, level=lv))


def test_touching_markers_fall_back_and_stay_correct():
    img = render_disks((60, 80), [(30.0, 30.0), (39.0, 30.0), (60.0, 20.0)], 4.0, bits=8)
    fast = extract_blobs(img, threshold=102, level=10)
    assert not fast.one_pass  # two comparator blobs in one low-level component
    assert fast.n_blobs == 3
    _same(fast, find_blobs_general(img, threshold=102, level=10))


def test_windows_round_trip_from_the_general_path():
    img = _scene(2)
    fast = extract_blobs(img, threshold=110, level=35)
    general = find_blobs_general(img, threshold=110, level=35)
    wins = general.windows  # scattered from flat pixels, in size buckets
    assert sum(len(w.blob) for w in wins) == fast.n_blobs
    for w in wins:
        f = fast.windows[0]
        for i, b in enumerate(w.blob):
            j = int(np.flatnonzero(f.blob == b)[0])
            ys, xs = np.nonzero(w.selected[i])
            yf, xf = np.nonzero(f.selected[j])
            assert sorted(zip(ys + w.origin[i, 1], xs + w.origin[i, 0], strict=True)) == sorted(
                zip(yf + f.origin[j, 1], xf + f.origin[j, 0], strict=True)
            )
            assert w.comparator[i].sum() == f.comparator[j].sum()


def test_select_keeps_forms_consistent():
    img = _scene(3)
    fast = extract_blobs(img, threshold=110, level=35)
    keep = np.arange(fast.n_blobs) % 3 != 0
    sub = fast.select(keep)
    ref = find_blobs_general(img, threshold=110, level=35)
    assert sub.n_blobs == keep.sum()
    assert np.array_equal(sub.areas(), ref.areas()[keep])
    np.testing.assert_allclose(sub.pixels.background, ref.pixels.background[keep])


def test_empty_image():
    blobs = extract_blobs(np.zeros((10, 10), np.uint8), threshold=5, level=2)
    assert blobs.n_blobs == 0


def test_odd_height_and_unmasked_squares():
    # odd height: contours traced on every row; equal radii far apart: plain squares
    rng = np.random.default_rng(7)
    centres = np.column_stack([np.arange(6) * 30 + 15 + rng.uniform(0, 1, 6),
                               np.full(6, 20.0) + rng.uniform(0, 1, 6)])
    for shape in ((41, 200), (40, 200)):
        img = render_disks(shape, centres, 4.0, bits=8, noise=0.01, rng=1)
        fast = extract_blobs(img, threshold=102, level=25)
        assert fast.one_pass and fast.n_blobs == 6
        _same(fast, find_blobs_general(img, threshold=102, level=25))


@pytest.mark.parametrize("gap", [1, 2, 3, 4])
def test_components_close_in_y_stay_apart(gap):
    # two blobs `gap` empty rows apart: one component on row pairs, two in the image
    img = np.zeros((30, 30), np.uint8)
    img[5:9, 10:14] = 200
    img[9 + gap:13 + gap, 11:15] = 200
    img[9 + gap, 10] = 60  # a pixel above the selection level only
    fast = extract_blobs(img, threshold=100, level=40)
    assert fast.n_blobs == 2
    _same(fast, find_blobs_general(img, threshold=100, level=40))


def test_component_inside_another_ones_hole():
    img = np.zeros((40, 40), np.uint8)
    img[10:25, 10:25] = 200
    img[13:22, 13:22] = 0  # a hole ...
    img[16:19, 16:19] = 180  # ... with a marker inside
    for level in (40, 100):
        fast = extract_blobs(img, threshold=100, level=level)
        assert fast.n_blobs == 2
        _same(fast, find_blobs_general(img, threshold=100, level=level))


def test_blobs_at_every_edge_and_corner():
    shape = (60, 80)
    centres = [(0.3, 30.0), (79.6, 25.0), (40.0, 0.2), (35.0, 59.7), (0.0, 0.0), (79.5, 59.5),
               (40.0, 30.0)]
    img = render_disks(shape, centres, 3.5, bits=8, noise=0.01, rng=3)
    for mode in ("neighbours", "above"):
        fast = extract_blobs(img, threshold=102, level=25, mode=mode)
        assert fast.one_pass
        _same(fast, find_blobs_general(img, threshold=102, level=25, mode=mode))
        assert fast.touches_border().sum() == 6


def test_blob_order_follows_the_comparator_not_the_selection_level():
    # blob A's faint halo starts rows above blob B, its comparator pixels rows below B's
    # (the halo within the core's inner box: a halo beyond it takes the bounded crops)
    img = np.zeros((40, 60), np.uint8)
    img[7:21, 4:22] = 60  # A: halo above the selection level ...
    img[12:20, 9:17] = 200  # ... around a core above the threshold
    img[8:11, 40:43] = 200  # B
    img[25:28, 30:33] = 60  # above the selection level only: no blob
    fast = extract_blobs(img, threshold=100, level=40)
    assert fast.one_pass and fast.n_blobs == 2
    assert fast.segments.y[fast.segments.blob == 0].min() == 8  # B comes first
    _same(fast, find_blobs_general(img, threshold=100, level=40))


@pytest.mark.parametrize("n", [2, 30, 300])
def test_meeting_boxes_match_brute_force(n):
    from core.detect.components import boxes_that_meet

    rng = np.random.default_rng(n)
    for trial in range(40):
        x0 = rng.integers(0, 40 * n, n)
        y0 = rng.integers(0, 40 * n if trial % 2 else 30, n)
        boxes = np.column_stack([x0, y0, x0 + rng.integers(0, 12, n), y0 + rng.integers(0, 12, n)])
        if trial % 3 == 0:
            boxes = boxes[np.argsort(boxes[:, 1], kind="stable")]  # raster order: the sweep
        a, b = boxes[:, None], boxes[None, :]
        meet = (a[..., 0] <= b[..., 2]) & (b[..., 0] <= a[..., 2]) & (a[..., 1] <= b[..., 3]) & (
            b[..., 1] <= a[..., 3])
        assert np.array_equal(boxes_that_meet(boxes), np.count_nonzero(meet, axis=1) > 1)


def _crowded_scene(seed, shape=(200, 300)):
    """Well separated markers plus close pairs (touching above the selection level, or a
    pixel or two apart), some at the image edge."""
    rng = np.random.default_rng(seed)
    centres = [(40.0 + 60 * i + rng.random(), 40.0 + 60 * j + rng.random())
               for i in range(4) for j in range(3)]
    for x, y, dx, dy in ((100.0, 70.0, 9.5, rng.uniform(-3, 3)), (220.0, 130.0, 11.0, 2.0),
                         (2.0, 100.0, 10.0, -1.0), (150.0, 196.5, 12.0, 0.5),
                         (260.0, 40.0, 9.3, 1.0)):  # the last: one component, two blobs
        centres[int(rng.integers(len(centres)))] = (x, y)
        centres.append((x + dx, y + dy))
    return render_disks(shape, centres, 4.0, bits=8, noise=0.01, background=0.05, rng=seed)


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("mode", ["neighbours", "above"])
def test_close_pairs_take_the_general_path_on_crops_only(seed, mode):
    img = _crowded_scene(seed)
    for image, t, lv in ((img, 102, 25), (img.astype(np.uint16) * 16, 1632, 400),
                         (img / 255.0, 0.4, 0.1)):
        for level in (lv, t):  # grey and comparator-only selections
            fast = extract_blobs(image, threshold=t, level=level, mode=mode)
            if level < t:  # the pairs' neighbourhoods meet: those from crops
                assert not fast.one_pass
            _same(fast, find_blobs_general(image, threshold=t, level=level, mode=mode))


def _same_markers_as_the_general_path(img, method, monkeypatch):
    """detect_markers on ``img`` gives what it gives with every blob from the general
    path; returns the number of markers."""
    import core.detect.processor as centres

    fast = centres.detect_markers(img, method=method)

    def general(data, *, threshold, level, mode, background, row_pairs=None, **limits):
        return find_blobs_general(data, threshold=threshold, level=level, mode=mode,
                                  background=background, **limits)

    monkeypatch.setattr(centres, "extract_blobs", general)
    slow = centres.detect_markers(img, method=method)
    assert len(fast) == len(slow)
    np.testing.assert_allclose(fast.xy, slow.xy, rtol=0, atol=1e-9)
    for k in fast.quality:
        np.testing.assert_allclose(np.asarray(fast.quality[k], float),
                                   np.asarray(slow.quality[k], float), rtol=1e-9, atol=1e-9)
    assert fast.bytes_per_frame == slow.bytes_per_frame
    return len(fast)


@pytest.mark.parametrize("method", ["centroid", "ring", "weighted", "interpolated"])
def test_detect_markers_gives_the_general_paths_results(method, monkeypatch):
    assert _same_markers_as_the_general_path(_crowded_scene(1), method, monkeypatch) > 10


def _isolated_and_a_pair(seed=0):
    """A grid of isolated markers and, away from them, two touching markers (one component
    above the selection level, two comparator blobs) and a pair whose grown boxes meet."""
    rng = np.random.default_rng(seed)
    centres = [(30.0 + 45 * i + rng.random(), 30.0 + 45 * j + rng.random())
               for i in range(6) for j in range(4)]
    centres += [(300.0, 200.0), (309.3, 201.0), (340.0, 260.0), (352.0, 262.0)]
    return render_disks((300, 400), centres, 4.0, bits=8, noise=0.01, background=0.05,
                        rng=seed)


@pytest.mark.parametrize("mode", ["neighbours", "above"])
def test_a_touching_pair_among_isolated_markers_mixes_both_paths(mode, front_end):
    img = _isolated_and_a_pair()
    fast = extract_blobs(img, threshold=102, level=25, mode=mode)
    assert not fast.one_pass and fast.windows_native  # the pairs from crops, the rest cut
    general = find_blobs_general(img, threshold=102, level=25, mode=mode)
    assert fast.n_blobs == general.n_blobs == 28
    _same(fast, general)
    keep = np.arange(fast.n_blobs) % 4 != 1
    _same(fast.select(keep), general.select(keep))


@pytest.mark.parametrize("method", ["centroid", "weighted", "interpolated", "model"])
def test_detect_markers_on_mixed_paths_gives_the_general_paths_results(method, monkeypatch):
    img = _isolated_and_a_pair(1)
    assert _same_markers_as_the_general_path(img, method, monkeypatch) == 28

def test_a_large_reflection_is_set_aside_not_the_whole_frame(front_end):
    centres = [(30.0 + 45 * i, 30.0 + 45 * j) for i in range(6) for j in range(4)]
    img = render_disks((300, 400), centres + [(330.0, 240.0)], [4.0] * 24 + [30.0], bits=8,
                       noise=0.01, background=0.05, rng=2)
    fast = extract_blobs(img, threshold=102, level=25)
    if front_end == "compiled":  # the reflection from a crop, the markers cut in one pass
        assert fast.windows_native and not fast.one_pass
    general = find_blobs_general(img, threshold=102, level=25)
    assert fast.n_blobs == general.n_blobs == 25
    _same(fast, general)
