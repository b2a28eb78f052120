"""Grey-scale centre estimators (paper section 2.3, fig. 4) against disk images.

Accuracy figures come from the wide draw of an independent simulation
(``tests/independent_disks.py``: disks rasterised by supersampling, not by the estimators'
forward model that ``core.synth.disks`` draws with): 5000 disks per figure on one frame
(a grid of cells far apart), each with its own centre phase uniform over the pixel and its
own radius uniform in the band ("radius 3" is 2.5–3.5 px, 5 is 4.5–5.5, 2 is 1.5–2.5, 4
is 3.5–4.5, 10 is 9.5–10.5), fill factor 1, no blur, plateau 0.8 of full scale on a zero
background, the comparator threshold at half the plateau. The per-axis RMS error of each
axis is asserted with the upper end of its 95 % confidence interval
(``tests/accuracy_stats.py``). Default selection (``"neighbours"``) and selection level
throughout: the 3 × 3 ring keeps the partly covered edge pixels below the selection level.
The other tests (exact answers, options) use ``core.synth.disks``.
"""

from functools import lru_cache

import numpy as np
import pytest
from accuracy_stats import axis_rms_ci, match, ratio_ci
from independent_disks import band_field, quantise

from core.detect.processor import detect_markers
from core.errors import InputError
from core.synth.disks import disk_coverage, quantize, render_disks

GREY = ("weighted", "weighted-boundary", "interpolated", "interpolated-rows")


def _grid_frame(radius, bits, *, n=300, noise=0.0, background=0.0, seed=0):
    """One frame with ``n`` disks at random sub-pixel offsets; returns image and centres."""
    rng = np.random.default_rng(seed)
    pitch = int(np.ceil(2 * radius + 8))
    side = int(np.ceil(np.sqrt(n)))
    g = (np.arange(side) + 1.0) * pitch
    gx, gy = np.meshgrid(g, g)
    centres = np.column_stack([gx.ravel(), gy.ravel()])[:n] + rng.random((n, 2)) - 0.5
    size = (side + 1) * pitch
    img = render_disks((size, size), centres, radius, bits=bits, noise=noise,
                       background=background, rng=rng)
    return img, centres


def _threshold(bits, background=0.0):
    return (background + 0.5 * (0.8 - background)) * (2**bits - 1)


def _errors(m, centres):
    """Detected minus true centre, matched to the nearest true centre (one each)."""
    return m.xy[match(m.xy, centres)] - centres


@lru_cache(maxsize=None)
def _wide_frame(radius, bits, noise=0.0, background=0.0):
    """The wide draw of the band of ``radius``, digitised (noise with a fixed seed)."""
    centres, _, cov = band_field(radius)
    image = quantise(cov, bits, background=background, noise=noise, rng=radius * 100 + bits)
    image.flags.writeable = False
    return image, centres


def _wide_errors(method, radius, bits, *, noise=0.0, background=0.0, **kw):
    image, centres = _wide_frame(radius, bits, noise, background)
    m = detect_markers(image, threshold=_threshold(bits, background), method=method,
                       bits=bits, **kw)
    return _errors(m, centres)


def _wide_rms(method, radius, bits, **kw):
    """Upper end of the 95 % interval of the worse axis's RMS error on the wide draw."""
    _, hi = axis_rms_ci(_wide_errors(method, radius, bits, **kw))
    return float(hi.max())


# ---------------------------------------------------------------- accuracy targets

@pytest.mark.parametrize(
    "radius, bits, target",
    [(2, 4, 0.03), (2, 8, 0.03), (3, 4, 0.02), (5, 4, 0.02), (10, 4, 0.02),
     (3, 8, 0.015), (5, 8, 0.015), (10, 8, 0.015)],
)
def test_interpolated_meets_the_noise_free_targets(radius, bits, target):
    assert _wide_rms("interpolated", radius, bits) <= target


@pytest.mark.parametrize("radius, target", [(3, 0.011), (5, 0.007)])
def test_weighted_meets_the_8_bit_targets(radius, target):
    assert _wide_rms("weighted", radius, 8) <= target


@pytest.mark.parametrize("method, target", [("weighted", 0.008), ("interpolated", 0.015)])
def test_targets_with_read_noise_of_one_percent(method, target):
    assert _wide_rms(method, 5, 8, noise=0.01) <= target


def test_boundary_correction_beats_plain_weighting():
    """Moving partly covered pixels to their covered part's centroid removes most of the
    8-bit error of plain amplitude weighting (what remains is quantisation)."""
    plain = _wide_errors("weighted", 3, 8)
    corrected = _wide_errors("weighted-boundary", 3, 8)
    assert ratio_ci(corrected, plain)[2] <= 0.5
    assert _wide_rms("weighted-boundary", 2, 8) <= 0.004


def test_interpolated_rows_shares_x_and_uses_equation_1_for_y():
    image, centres = _wide_frame(4, 8)
    thr = _threshold(8)
    full = detect_markers(image, threshold=thr, method="interpolated")
    rows = detect_markers(image, threshold=thr, method="interpolated-rows")
    binary = detect_markers(image, threshold=thr, method="centroid")
    np.testing.assert_allclose(rows.xy[:, 0], full.xy[:, 0], atol=1e-12)
    e_rows, e_bin = _errors(rows, centres), _errors(binary, centres)
    # Y from row numbers keeps the binary method's step-like error, X does not
    assert ratio_ci(e_rows[:, 1], e_rows[:, 0])[1] > 3
    assert ratio_ci(e_rows[:, 1], e_bin[:, 1])[2] <= 1.0


def test_linear_edge_model_is_the_papers_and_coarser():
    """``edge="linear"`` interpolates the crossing between pixel values (fig. 4 literally);
    on pixel-integrated edges it is biased with the sub-pixel phase, the area model is not."""
    linear = _wide_errors("interpolated", 5, 8, edge="linear")
    area = _wide_errors("interpolated", 5, 8)
    assert axis_rms_ci(linear)[1].max() <= 0.03
    assert ratio_ci(area, linear)[2] < 0.5


# ---------------------------------------------------------------- analytic answers

@pytest.mark.parametrize("method", GREY)
@pytest.mark.parametrize("offset", [0.0, 0.5])  # on a pixel centre, on a pixel corner
@pytest.mark.parametrize("radius", [1.5, 3.0, 4.7])
def test_symmetric_disks_are_exact(method, offset, radius):
    c = np.array([[12.0 + offset, 11.0 + offset]])
    img = render_disks((25, 26), c, radius, bits=8)
    m = detect_markers(img, threshold=_threshold(8), method=method)
    np.testing.assert_allclose(m.xy, c, atol=1e-9)


@pytest.mark.parametrize(
    "method, kw",
    [(m, {}) for m in GREY]
    + [("interpolated", {"edge": "linear"}), ("interpolated-rows", {"edge": "linear"})],
)
def test_on_1_bit_images_every_grey_estimator_is_the_geometric_centroid(method, kw):
    # fills are 0 or 1: runs end at pixel edges and every chord is a comparator segment
    rng = np.random.default_rng(1)
    c = np.column_stack([np.arange(1, 6) * 20.0, np.full(5, 15.0)]) + rng.random((5, 2))
    img = render_disks((30, 120), c, 4.3, bits=1)
    ref = detect_markers(img, threshold=0.5, method="centroid").xy
    xy = detect_markers(img, threshold=0.5, method=method, **kw).xy
    np.testing.assert_allclose(xy, ref, atol=1e-12)


@pytest.mark.parametrize("method", GREY)
def test_one_pixel_blob(method):
    img = np.zeros((9, 11), dtype=np.uint8)
    img[5, 7] = 200
    m = detect_markers(img, threshold=100, method=method)
    np.testing.assert_allclose(m.xy, [[7.0, 5.0]], atol=1e-12)


@pytest.mark.parametrize("method", GREY)
def test_blob_touching_the_border(method):
    # cut by the left image edge, symmetric about its row: y is exact, x finite and flagged
    c = np.array([[0.7, 10.0]])
    img = render_disks((21, 20), c, 3.2, bits=8)
    m = detect_markers(img, threshold=_threshold(8), method=method)
    assert len(m) == 1 and m.quality["border"][0]
    assert abs(m.xy[0, 1] - 10.0) < 1e-9
    # the visible part's centre lies right of the true centre, within the visible part
    assert 0.7 < m.xy[0, 0] < 3.9


@pytest.mark.parametrize("method", ["weighted", "weighted-boundary", "interpolated"])
def test_two_touching_markers(method):
    rng = np.random.default_rng(8)
    errs = []
    for _ in range(20):
        a = np.array([10.0, 12.0]) + rng.random(2)
        # radius 4, a gap of about one pixel: separate comparator blobs whose selected
        # pixels (the partly covered ones between them) overlap
        b = a + [9.0 + 0.3 * rng.random(), 0.4 * rng.random() - 0.2]
        img = render_disks((26, 34), [a, b], 4.0, bits=8)
        m = detect_markers(img, threshold=_threshold(8), method=method)
        assert len(m) == 2
        errs.append(_errors(m, np.array([a, b])))
    err = np.abs(np.concatenate(errs))
    # the shared below-threshold pixels between them are split by distance: a small,
    # bounded pull; y (parallel to the gap) stays accurate
    assert err[:, 0].max() < 0.1
    assert np.sqrt(np.mean(err[:, 1] ** 2)) < 0.01


@pytest.mark.parametrize("method, target", [("weighted", 0.011), ("interpolated", 0.015)])
def test_16_bit_images_with_12_bit_data(method, target):
    img, _ = _wide_frame(3, 12)
    assert img.dtype == np.uint16 and img.max() <= 4095
    assert _wide_rms(method, 3, 12) <= target


@pytest.mark.parametrize("method, target", [("weighted", 0.011), ("interpolated", 0.015)])
@pytest.mark.parametrize("given", [False, True])
def test_constant_background_offset(method, target, given):
    bg = 0.15
    img, centres = _wide_frame(3, 8, 0.0, bg)
    kw = {"background": round(bg * 255)} if given else {}
    m = detect_markers(img, threshold=_threshold(8, bg), method=method, **kw)
    assert axis_rms_ci(_errors(m, centres))[1].max() <= target
    if method == "weighted":
        # the background estimate may carry a count or two of the partly covered pixels
        np.testing.assert_allclose(m.quality["peak"], round(0.8 * 255) - round(bg * 255),
                                   atol=2.5)


# ---------------------------------------------------------------- quality figures

def test_weighted_quality_is_peak_and_integrated_brightness():
    img, centres = _grid_frame(5, 8, n=50, seed=3)
    m = detect_markers(img, threshold=_threshold(8), method="weighted")
    # plateau minus background (the estimate may carry a count or two of the edge pixels)
    np.testing.assert_allclose(m.quality["peak"], round(0.8 * 255), atol=2.5)
    # Σ (v − B) is the disk area times the plateau, up to rounding of the edge pixels
    np.testing.assert_allclose(m.quality["sum"], np.pi * 25 * 204, rtol=0.01)


def test_interpolated_quality_radius_and_circularity():
    img, centres = _grid_frame(6, 8, n=50, seed=6)
    m = detect_markers(img, threshold=_threshold(8), method="interpolated")
    np.testing.assert_allclose(m.quality["edge_radius"], 6.0, atol=0.1)
    assert np.all(m.quality["circularity"] > 0.97)
    np.testing.assert_allclose(m.quality["crossing_level"], 0.5 * 204, rtol=0.01)
    # an elongated blob (two overlapping disks) is flagged as less circular
    cov = disk_coverage((30, 40), [[15.0, 15.2], [21.0, 15.2]], 5.0)
    peanut = quantize(0.8 * cov, 8)
    q = detect_markers(peanut, threshold=_threshold(8), method="interpolated").quality
    assert q["circularity"][0] < 0.95
    assert q["circularity"][0] < m.quality["circularity"].min()


def test_crossing_level_options():
    img, _ = _grid_frame(4, 8, n=20, seed=9)
    thr = _threshold(8)
    default = detect_markers(img, threshold=thr, method="interpolated")
    level = default.quality["crossing_level"]
    fixed = detect_markers(img, threshold=thr, method="interpolated",
                           crossing_level=float(level[0]))
    np.testing.assert_allclose(fixed.quality["crossing_level"], level[0])
    np.testing.assert_allclose(fixed.xy[0], default.xy[0], atol=1e-12)
    assert np.abs(fixed.xy - default.xy).max() < 0.01
    low = detect_markers(img, threshold=thr, method="interpolated", crossing_fraction=0.3)
    lin = detect_markers(img, threshold=thr, method="interpolated", edge="linear",
                         crossing_fraction=0.3)
    np.testing.assert_allclose(low.quality["crossing_level"], 0.3 * 204, rtol=0.02)
    assert np.abs(lin.xy - low.xy).max() < 0.1


@pytest.mark.parametrize(
    "method, options",
    [
        ("weighted", {"crossing_level": 3}),
        ("weighted-boundary", {"foo": 1}),
        ("interpolated", {"crossing_fraction": 1.5}),
        ("interpolated", {"crossing_fraction": 0.5, "crossing_level": 10}),
        ("interpolated-rows", {"crossing_level": float("nan")}),
        ("interpolated", {"edge": "cubic"}),
        ("interpolated", {"bogus": True}),
    ],
)
def test_bad_options_are_rejected(method, options):
    img = render_disks((20, 20), [[10.2, 9.7]], 3.0, bits=8)
    with pytest.raises(InputError):
        detect_markers(img, threshold=_threshold(8), method=method, **options)


@pytest.mark.parametrize("method, radius, target",
                         [("weighted", 3, 0.011), ("weighted", 5, 0.007),
                          ("interpolated", 3, 0.015), ("interpolated", 5, 0.015)])
def test_boundary_selection_restores_the_skipped_interior(method, radius, target):
    """The boundary selector stores no interior pixels; the estimators take them as full."""
    assert _wide_rms(method, radius, 8, selection="boundary") <= target


def test_crossing_level_above_the_plateau_drops_the_marker_with_a_note():
    img = render_disks((20, 20), [[10.2, 9.7]], 3.0, bits=8)
    m = detect_markers(img, threshold=_threshold(8), method="interpolated", crossing_level=250)
    assert len(m) == 0
    assert any("without a centre estimate" in note for note in m.notes)
