"""The ``model`` centre estimator (least-squares disk fit) and its Cramér–Rao bound.

Sharp disks, plateau 0.8 of full scale on a zero background, comparator threshold at half
the plateau (0.4 × 255 counts), random sub-pixel positions. The accuracy figures without
blur come from the wide draw of an independent simulation (``tests/independent_disks.py``:
disks rasterised by supersampling, not by the forward model the estimator fits): 5000
disks per figure, each with its own phase uniform over the pixel and its own radius
uniform in the band ("radius 5" is 4.5–5.5 px), asserted with the upper end of their 95 %
confidence intervals (``tests/accuracy_stats.py``); the bound is averaged over the band.
The blur and clipping tests use :func:`core.synth.disks.render_disks` (random positions).
"""


import numpy as np
import pytest
from accuracy_stats import axis_rms_ci, match
from independent_disks import BANDS, band_field, quantise

from core.detect.estimators.coverage import pixel_coverage
from core.detect.estimators.crb import (
    disk_centre_crb,
    disk_fisher_information,
    quantised_information,
)
from core.detect.estimators.model import coverage_derivatives
from core.detect.processor import detect_markers
from core.errors import InputError
from core.synth.disks import render_disks

THRESHOLD = 0.4 * 255
GRID = 5  # markers per row and column of one test image
PITCH = 30


def _frames(n_frames, rng, *, radius=5.0, noise=0.0, blur_sigma=0.0):
    """Images of GRID × GRID disks at random sub-pixel positions, with their true centres."""
    base = np.stack(np.meshgrid(np.arange(GRID), np.arange(GRID)), -1).reshape(-1, 2)
    size = GRID * PITCH + 20
    for _ in range(n_frames):
        centres = 20.0 + PITCH * base + rng.random(base.shape)
        image = render_disks(
            (size, size), centres, radius, noise=noise, blur_sigma=blur_sigma, rng=rng
        )
        yield image, centres


def _errors(frames, **options):
    """Centre errors ``(N, 2)`` of ``model`` over all frames, and the pooled quality
    (every marker fitted: 25 marker images are more than a small frame's default budget)."""
    options.setdefault("fit_budget", np.inf)
    errors, quality = [], []
    for image, centres in frames:
        found = detect_markers(image, threshold=THRESHOLD, method="model", **options)
        assert len(found) == len(centres)
        nearest = np.argmin(((found.xy[:, None] - centres[None]) ** 2).sum(-1), axis=0)
        errors.append(found.xy[nearest] - centres)
        quality.append({k: np.asarray(v)[nearest] for k, v in found.quality.items()})
    pooled = {k: np.concatenate([q[k] for q in quality]) for k in quality[0]}
    return np.concatenate(errors), pooled


def _rms(errors):
    return np.sqrt(np.mean(errors**2, axis=0))


# --- the analytic coverage derivatives ---------------------------------------------------


def test_coverage_derivatives_match_finite_differences():
    rng = np.random.default_rng(11)
    px = np.arange(-8, 9)[None, :]
    py = np.arange(-8, 9)[:, None]
    for _ in range(5):
        x0, y0 = rng.uniform(-0.5, 0.5, 2)
        r = rng.uniform(0.7, 6.5)
        cov, d_x, d_y, d_r = coverage_derivatives(px, py, x0, y0, r)
        np.testing.assert_allclose(cov, pixel_coverage(px, py, x0, y0, r))
        h = 1e-6
        for analytic, shift in ((d_x, (h, 0, 0)), (d_y, (0, h, 0)), (d_r, (0, 0, h))):
            up = pixel_coverage(px, py, x0 + shift[0], y0 + shift[1], r + shift[2])
            down = pixel_coverage(px, py, x0 - shift[0], y0 - shift[1], r - shift[2])
            np.testing.assert_allclose(analytic, (up - down) / (2 * h), atol=1e-6)
        # moving the disk right moves coverage out of the left half: Σ ∂C/∂x0 = 0, Σ ∂C/∂r = 2πr
        assert abs(d_x.sum()) < 1e-9
        assert d_r.sum() == pytest.approx(2 * np.pi * r, rel=1e-9)


# --- the Cramér–Rao bound ----------------------------------------------------------------


def test_crb_reproduces_the_issue_figure():
    """8-bit, read noise 1 % of full scale, plateau 0.8, radius 5: about 0.0033 px."""
    bound = disk_centre_crb(5.0, noise=0.01, bits=8, n_positions=100, rng=1)
    assert 0.0030 < bound.per_axis < 0.0036
    assert bound.x == pytest.approx(bound.y, rel=0.05)
    # quantisation adds 1/12 LSB² to 2.55² LSB²: 0.6 % more variance, 0.3 % on the bound
    plain = disk_centre_crb(5.0, noise=0.01, bits=8, quantisation=False, n_positions=100, rng=1)
    assert bound.per_axis / plain.per_axis == pytest.approx(np.sqrt(1 + 1 / 12 / 2.55**2), rel=1e-9)
    # the bound scales with the noise
    half = disk_centre_crb(5.0, noise=0.005, bits=None, n_positions=100, rng=1)
    none = disk_centre_crb(5.0, noise=0.01, bits=None, n_positions=100, rng=1)
    assert half.per_axis == pytest.approx(0.5 * none.per_axis, rel=1e-9)


def test_crb_exact_quantised_model_agrees_with_gaussian_approximation():
    """Exact Fisher information of the clipped 8-bit output vs σ² + Δ²/12."""
    exact = disk_centre_crb(5.0, noise=0.01, bits=8, noise_model="quantised", n_positions=20)
    approx = disk_centre_crb(5.0, noise=0.01, bits=8, n_positions=20)
    assert exact.per_axis == pytest.approx(approx.per_axis, rel=0.03)
    # away from the clip, one pixel's information is 1/(σ² + 1/12) for σ of a few LSB
    info = quantised_information(np.array([100.0, 100.37]), 2.55, 255)
    np.testing.assert_allclose(info, 1 / (2.55**2 + 1 / 12), rtol=0.01)
    # at 0 the clip hides half of the noise distribution: for a censored Gaussian the
    # information falls to Φ(0) + φ(0)²/(1 − Φ(0)) ≈ 0.82 of the unclipped value
    ratio = quantised_information(np.array([0.0]), 2.55, 255)[0] / info[0]
    assert ratio == pytest.approx(0.5 + 1 / np.pi, abs=0.07)


def test_fisher_information_background_term_counts_pixels():
    fisher = disk_fisher_information(20.3, 20.6, 5.0, 204.0, 0.0, noise=2.0, bits=None, margin=2)
    n_pixels = (int(np.ceil(25.3)) - int(np.floor(15.3)) + 5) * (int(np.ceil(25.6)) - int(np.floor(15.6)) + 5)
    assert fisher[4, 4] == pytest.approx(n_pixels / 4.0)
    assert np.allclose(fisher, fisher.T)


def test_crb_rejects_bad_input():
    with pytest.raises(InputError):
        disk_centre_crb(0.0)
    with pytest.raises(InputError):
        disk_centre_crb(5.0, noise_model="poisson")
    with pytest.raises(InputError):
        disk_centre_crb(5.0, known=("x0",))
    with pytest.raises(InputError):
        disk_fisher_information(0, 0, 5, 200, 0, noise=0.0)


# --- accuracy ----------------------------------------------------------------------------


def _wide(radius, noise=0.0, **options):
    """Errors ``(N, 2)``, quality and true radii of ``model`` on the wide draw of a band."""
    centres, radii, cov = band_field(radius)
    image = quantise(cov, 8, noise=noise, rng=radius)
    # 5 000 marker images in one frame: more than the default fit budget of a frame this
    # size covers; the accuracy is the fit's, so every one of them is fitted
    options.setdefault("fit_budget", np.inf)
    found = detect_markers(image, threshold=THRESHOLD, method="model", **options)
    j = match(found.xy, centres)
    return found.xy[j] - centres, {k: np.asarray(v)[j] for k, v in found.quality.items()}, radii


def _band_crb(radius, noise=0.01):
    """The bound averaged over the band: RMS of the per-axis bound over 5 radii."""
    lo, hi = BANDS[radius]
    bounds = [disk_centre_crb(r, noise=noise, bits=8, n_positions=40, rng=2).per_axis
              for r in np.linspace(lo, hi, 5)]
    return float(np.sqrt(np.mean(np.square(bounds))))


def test_noise_free_8bit_error_is_quantisation_only():
    errors, quality, radii = _wide(5)
    assert np.all(axis_rms_ci(errors)[1] <= 1e-3)
    assert np.abs(errors).max() <= 3e-3
    np.testing.assert_allclose(quality["radius"], radii, atol=5e-3)
    np.testing.assert_allclose(quality["amplitude"], 0.8 * 255, rtol=5e-3)
    assert np.all(quality["residual"] < 0.005)  # ≈ (1/√12 LSB) / 204 LSB
    assert np.all(quality["converged"])


@pytest.mark.parametrize("blur", [None, 0])
def test_noisy_8bit_within_1_3_crb(blur):
    """8-bit, read noise 1 % of full scale, radius 4.5–5.5: ≤ 1.3 × the bound."""
    bound = _band_crb(5)
    errors, quality, _ = _wide(5, noise=0.01, blur=blur)
    rms, hi = axis_rms_ci(errors)
    assert np.all(hi <= 1.3 * bound), (rms, hi, bound)
    # the estimate is unbiased at this level: |mean| within 3 standard errors
    assert np.all(np.abs(errors.mean(axis=0)) < 3 * rms / np.sqrt(len(errors)))
    # the residual is about noise / amplitude (a little less: the background clips at 0)
    assert 0.6 * 0.01 / 0.8 < np.median(quality["residual"]) < 1.1 * 0.01 / 0.8
    # the standard errors describe the scatter (from the unclipped pixels' residuals)
    assert 0.9 * rms[0] < np.sqrt(np.mean(quality["sigma_x"] ** 2)) < 1.1 * rms[0]
    assert 0.9 * rms[1] < np.sqrt(np.mean(quality["sigma_y"] ** 2)) < 1.1 * rms[1]


def test_clipping_at_zero_background():
    """Read noise below a zero background clips at 0: the plain fit absorbs it into the
    background (≈ σ/√(2π) ≈ 1 count) and the centre is unaffected; ``read_noise`` models
    the clipped mean and recovers background 0 and the true amplitude."""
    frames = list(_frames(4, np.random.default_rng(8), noise=0.01))
    plain_err, plain = _errors(frames)
    clip_err, clipped = _errors(frames, read_noise=0.01 * 255)
    assert 0.6 < np.median(plain["background"]) < 1.4
    assert abs(np.median(clipped["background"])) < 0.25
    assert np.median(clipped["amplitude"]) == pytest.approx(204.0, abs=0.5)
    # the centres hardly change (the clipping is the same all round the edge)
    assert np.sqrt(np.mean((plain_err - clip_err) ** 2)) < 0.3 * np.sqrt(np.mean(plain_err**2))


def test_blurred_disks_fit_blur():
    errors, quality = _errors(_frames(4, np.random.default_rng(9), blur_sigma=0.7), blur=None)
    assert np.all(_rms(errors) <= 1.5e-3)
    np.testing.assert_allclose(quality["blur"], 0.7, atol=0.01)
    np.testing.assert_allclose(quality["radius"], 5.0, atol=0.02)
    # a sharp model on blurred disks is worse, and its residual says so
    sharp_err, sharp = _errors(_frames(4, np.random.default_rng(9), blur_sigma=0.7), blur=0)
    assert np.median(sharp["residual"]) > 5 * np.median(quality["residual"])
    assert np.all(_rms(sharp_err) > 5 * _rms(errors))


def test_fixed_blur_and_sharp_data_with_fitted_blur():
    frames = list(_frames(2, np.random.default_rng(10), blur_sigma=0.7))
    errors, quality = _errors(frames, blur=0.7)
    assert np.all(_rms(errors) <= 1.5e-3)
    assert np.all(quality["blur"] == 0.7)
    errors, quality = _errors(_frames(2, np.random.default_rng(12)))  # default: blur fitted
    assert np.all(_rms(errors) <= 1e-3)
    assert np.all(quality["blur"] < 0.35)  # sharp disks: the blur heads to 0
    errors, quality = _errors(_frames(2, np.random.default_rng(12)), blur=0)
    assert np.all(_rms(errors) <= 1e-3)
    assert np.all(quality["blur"] == 0)


@pytest.mark.parametrize("radius", [3, 10])
def test_noisy_8bit_radius_3_and_10_within_1_3_crb(radius):
    # the sharp model (blur 0): the fitted blur costs three times as much; radius 5 has both
    bound = _band_crb(radius)
    errors, _, _ = _wide(radius, noise=0.01, blur=0)
    rms, hi = axis_rms_ci(errors)
    assert np.all(hi <= 1.3 * bound), (radius, rms, hi, bound)


# --- degenerate inputs -------------------------------------------------------------------


def test_one_pixel_blob():
    image = np.zeros((20, 20), np.uint8)
    image[10, 7] = 200
    found = detect_markers(image, method="model")
    np.testing.assert_allclose(found.xy, [[7.0, 10.0]], atol=1e-6)  # symmetric: the centre
    # a tiny disk (radius 0.6, two pixels above threshold) lands near its true centre
    image = render_disks((20, 20), [[7.2, 10.4]], 0.6)
    found = detect_markers(image, threshold=image.max() / 2, method="model")
    assert np.all(np.abs(found.xy - [7.2, 10.4]) < 0.1)


@pytest.mark.parametrize("centre", [(2.3, 30.6), (-1.2, 30.3), (0.4, 0.7), (57.6, 58.9)])
def test_border_blob_fits_the_visible_part(centre):
    """Pixels outside the image are simply absent: the cut disk is fitted where it shows."""
    image = render_disks((60, 60), [centre], 5.0)
    found = detect_markers(image, threshold=THRESHOLD, method="model")
    assert len(found) == 1 and found.quality["border"][0]
    np.testing.assert_allclose(found.xy[0], centre, atol=5e-3)
    assert found.quality["residual"][0] < 0.005


def test_touching_markers_are_flagged_by_the_residual():
    single = detect_markers(
        render_disks((60, 80), [[30.3, 30.2]], 5.0, noise=0.01, rng=1),
        threshold=THRESHOLD, method="model",
    ).quality["residual"][0]
    merged = detect_markers(
        render_disks((60, 80), [[30.3, 30.2], [39.1, 30.6]], 5.0, noise=0.01, rng=1),
        threshold=THRESHOLD, method="model",
    )
    assert len(merged) == 1  # one blob holds both disks
    assert merged.quality["residual"][0] > 20 * single
    # close but separate: each fit excludes the other's pixels and stays accurate
    truth = np.array([[30.3, 30.2], [41.6, 30.6]])
    near = detect_markers(
        render_disks((60, 80), truth, 5.0, noise=0.01, rng=1), threshold=THRESHOLD,
        method="model",
    )
    assert len(near) == 2
    np.testing.assert_allclose(near.xy, truth, atol=0.015)
    assert np.all(near.quality["residual"] < 2 * single)


def test_options_are_checked():
    image = render_disks((40, 40), [[20.2, 19.7]], 4.0)
    for bad in ({"blurr": 0.5}, {"blur": -1.0}, {"read_noise": 0.0}, {"margin": 1.5}):
        with pytest.raises(InputError):
            detect_markers(image, method="model", **bad)


# --- the frame's fit budget ----------------------------------------------------------------


def _speckled_frame():
    """1600 × 1200 frame of 3 000 bright one-to-four-pixel speckles and 20 marker images
    (radius 4, a known position each)."""
    rng = np.random.default_rng(5)
    truth = np.column_stack([rng.uniform(50, 1550, 20), rng.uniform(50, 1150, 20)])
    image = render_disks((1200, 1600), truth, 4.0)
    ys, xs = rng.integers(0, 1200, 3000), rng.integers(0, 1600, 3000)
    far = np.min(np.hypot(xs[:, None] - truth[:, 0], ys[:, None] - truth[:, 1]), axis=1) > 12
    image[ys[far], xs[far]] = 250
    image[ys[far], np.minimum(xs[far] + 1, 1599)] = 180
    return image, truth


def test_fit_budget_bounds_the_work_and_fits_the_markers_first(monkeypatch):
    import core.detect.estimators.model as model_module

    image, truth = _speckled_frame()
    budgets = []  # (the frame's budget, the cells it started with) of each call
    original = model_module.frame_budget

    def kept(*args, **kwargs):
        budget = original(*args, **kwargs)
        budgets.append((budget, budget.left))
        return budget

    monkeypatch.setattr(model_module, "frame_budget", kept)
    found = detect_markers(image, threshold=THRESHOLD, method="model")
    budget, start = budgets[0]
    # some 3 000 blobs take the front end's share of the frame's work: the least is left
    from core.detect.segments import find_segments

    blobs = find_segments(image, THRESHOLD).n_blobs
    share = max(model_module.FIT_BUDGET * image.size, model_module.MIN_FIT_CELLS) - (
        model_module.BLOB_CELLS * blobs)
    least = model_module.LEAST_FIT_RATE * image.size
    limit = max(share, least)
    assert share < least
    assert start == limit and budget.spent  # the work stops at the budget ...
    assert 0 <= budget.left < 0.01 * limit
    fitted = found.quality["fitted"]
    assert 0 < fitted.sum() < len(found)  # ... which does not cover 3 000 speckles
    assert any("fit_budget" in note and f"{np.count_nonzero(~fitted)} marker" in note
               for note in found.notes)
    # the marker images hold the most signal: they are fitted first, and converge
    j = np.argmin(np.hypot(*(found.xy[:, None] - truth[None]).T), axis=1)
    assert np.all(fitted[j]) and np.all(found.quality["converged"][j])
    np.testing.assert_allclose(found.xy[j], truth, atol=0.01)
    # the blobs left over keep their cheap centre, flagged, without fit figures
    rest = ~fitted
    assert np.all(np.isnan(found.quality["residual"][rest]))
    assert not np.any(found.quality["converged"][rest])
    whole = detect_markers(image, threshold=THRESHOLD, method="model", fit_budget=np.inf)
    assert np.all(whole.quality["fitted"]) and not budgets[1][0].spent
    assert not any("fit_budget" in note for note in whole.notes)


def test_a_frame_of_markers_keeps_its_budget_less_the_blobs_share(monkeypatch):
    """The default budget is 0.08 cells a pixel less 64 a blob: a 1600 × 1200 frame of 60
    marker images keeps nearly all of it and fits every marker."""
    import core.detect.estimators.model as model_module

    rng = np.random.default_rng(6)
    truth = 60.0 + np.stack(np.meshgrid(np.arange(10) * 150.0, np.arange(6) * 180.0),
                            -1).reshape(-1, 2) + rng.random((60, 2))
    image = render_disks((1200, 1600), truth, 4.5)
    starts = []
    original = model_module.frame_budget

    def kept(*args, **kwargs):
        budget = original(*args, **kwargs)
        starts.append(budget.left)
        return budget

    monkeypatch.setattr(model_module, "frame_budget", kept)
    found = detect_markers(image, threshold=THRESHOLD, method="model")
    assert starts == [model_module.FIT_BUDGET * image.size - model_module.BLOB_CELLS * 60]
    assert len(found) == 60 and np.all(found.quality["fitted"]) and not found.notes


def test_small_frames_are_fitted_whole_within_the_floor():
    """A frame smaller than the budget's floor still fits its few markers (its floor
    holds some 7 marker images of radius 5: the rate alone would fit one)."""
    import core.detect.estimators.model as model_module

    rng = np.random.default_rng(3)
    truth = 30.0 + 40.0 * np.stack(np.meshgrid(np.arange(3), np.arange(2)), -1).reshape(-1, 2)
    truth = truth + rng.random(truth.shape)
    image = render_disks((180, 180), truth, 5.0)
    assert 2 * 2_500 > model_module.FIT_BUDGET * image.size  # more than the rate's cells
    found = detect_markers(image, threshold=THRESHOLD, method="model")
    assert len(found) == 6 and np.all(found.quality["fitted"]) and not found.notes


@pytest.mark.parametrize("bad", [-1.0, "lots", True, np.nan])
def test_fit_budget_is_checked(bad):
    image = render_disks((40, 40), [[20.2, 19.7]], 4.0)
    with pytest.raises(InputError, match="fit_budget"):
        detect_markers(image, method="model", fit_budget=bad)
