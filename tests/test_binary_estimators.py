"""Binary (1-bit) centre estimators: centroid, circle, bewri, ring (issue 2).

Accuracy is measured on the wide draw of an independent simulation
(``tests/independent_disks.py``: disks rasterised by supersampling, not by the estimators'
forward model that ``core.synth.disks`` draws with): 5000 disks per figure, each with its
own centre phase uniform over the pixel and its own radius uniform in the band ("radius
3" is 2.5–3.5 px, 5 is 4.5–5.5, 10 is 9.5–10.5), the comparator at half coverage. Errors
are found − true per axis; every figure is asserted with its 95 % confidence interval
(``tests/accuracy_stats.py``), so that a pass is not the luck of one draw.

The binary limit
----------------
Nothing can do better from a binary image than the posterior mean of the centre given
the blob under the draw's prior (centre uniform, radius uniform on the band): that is
``bewri`` with ``radius_range`` set to the band, checked against a brute-force posterior
mean in ``test_bewri_with_the_band_prior_is_the_brute_force_posterior_mean``. On this
draw its error is 0.82 × the centroid's at radius 3 (interval 0.81–0.83), 0.65 at 5 and
0.54 at 10; plain ``bewri`` (no radius information) 0.83, 0.66 and 0.55. Issue 2's
targets, 0.80, 0.65 and 0.55 × centroid, hold for radius 3 only on the project's own
fixed-phase grid (fig. 3: 0.78): on the wide draw 0.80 is beyond the binary limit (the
lower end of the limit's interval is above it, asserted), and 0.65 and 0.55 lie within
the limit's interval, so no estimator can be shown to meet them with 5000 cases. The
tests assert what ``bewri`` reaches, with its interval, and that it is the limit.
"""

import numpy as np
import pytest
from accuracy_stats import match, ratio_ci, rms_ci
from independent_disks import BANDS, CASES, band_field, wide_field

from core import jit
from core.detect.estimators import bewri as bewri_module
from core.detect.estimators.bewri import feasible_mean
from core.detect.estimators.binary import ring_search
from core.detect.estimators.boundary import boundary_pixels, edge_points
from core.detect.estimators.coverage import pixel_coverage
from core.detect.processor import detect_markers
from core.detect.segments import find_segments
from core.errors import InputError
from core.synth.disks import render_disks

BINARY = ("centroid", "circle", "bewri", "ring")
RADII = (3, 5, 10)


def _field(radius, n, seed):
    """1-bit image of ``n`` disks on a grid with random sub-pixel offsets, and the truth."""
    rng = np.random.default_rng(seed)
    spacing = int(2 * radius + 6)
    k = int(np.ceil(np.sqrt(n)))
    g = (np.arange(k) + 1) * spacing
    gx, gy = np.meshgrid(g, g)
    centres = np.column_stack([gx.ravel(), gy.ravel()])[:n] + rng.uniform(-0.5, 0.5, (n, 2))
    size = (k + 1) * spacing + spacing
    return render_disks((size, size), centres, radius, bits=1), centres


def _errors(image, truth, method, **options):
    if method == "bewri":  # the wide draws hold 5 000 disks a frame: all of them searched
        options.setdefault("fit_budget", np.inf)
    res = detect_markers(image, threshold=0.5, method=method, **options)
    order = match(res.xy, truth)
    return res.xy[order] - truth, {k: np.asarray(v)[order] for k, v in res.quality.items()}


def _rms(err):
    return float(np.sqrt(np.mean(err**2)))


@pytest.fixture(scope="module")
def simulation():
    """``{radius: {run: (errors (N, 2), quality, radii (N,))}}`` on the wide draw of each
    band; the runs are the estimators and ``"limit"`` (bewri with the band's prior)."""
    out = {}
    for radius in RADII:
        centres, radii, cov = band_field(radius)
        image = (cov > 0.5).astype(np.uint8)
        runs = {m: (m, {}) for m in BINARY} | {"limit": ("bewri", {"radius_range": BANDS[radius]})}
        out[radius] = {
            name: _errors(image, centres, method, **kw) + (radii,)
            for name, (method, kw) in runs.items()
        }
    return out


def _ratio(simulation, radius, a, b):
    return ratio_ci(simulation[radius][a][0], simulation[radius][b][0])


# --------------------------------------------------------------- accuracy targets


def test_centroid_target_radius_3(simulation):
    rms, lo, hi = rms_ci(simulation[3]["centroid"][0])
    assert hi <= 0.10, (rms, lo, hi)
    assert lo > 0.05  # the binary centroid really is quantised


# What bewri reaches on the wide draw (upper end of the 95 % interval), and the binary
# limit beside it; see the module docstring for issue 2's 0.80 / 0.65 / 0.55.
@pytest.mark.parametrize(("radius", "ratio"), [(3, 0.85), (5, 0.68), (10, 0.57)])
def test_bewri_beats_centroid(simulation, radius, ratio):
    found = _ratio(simulation, radius, "bewri", "centroid")
    assert found[2] <= ratio, found
    # the band's radius prior is the binary limit: never worse, at most 2 % better
    limit = _ratio(simulation, radius, "limit", "centroid")
    assert 0.98 * found[0] <= limit[0] <= found[0] + 1e-4, (found, limit)


def test_issue_target_at_radius_3_is_beyond_the_binary_limit(simulation):
    """0.80 × centroid at radius 3 cannot be met on the wide draw: the posterior mean under
    the draw's own prior, which no estimator beats in mean square, stays above it (pooled
    with a second draw of 5000: 10000 cases)."""
    centres, _, cov = wide_field(*BANDS[3], CASES, seed=2003)
    image = (cov > 0.5).astype(np.uint8)
    limit = np.vstack([simulation[3]["limit"][0],
                       _errors(image, centres, "bewri", radius_range=BANDS[3])[0]])
    base = np.vstack([simulation[3]["centroid"][0], _errors(image, centres, "centroid")[0]])
    found = ratio_ci(limit, base)
    assert found[1] > 0.80, found


def test_bewri_near_binary_limit(simulation):
    # the binary limit with unknown radius is quoted as about 0.066, 0.044, 0.024 px
    for radius, limit in ((3, 0.066), (5, 0.044), (10, 0.024)):
        rms, lo, hi = rms_ci(simulation[radius]["bewri"][0])
        assert hi <= 1.2 * limit, (radius, rms, hi)


def test_bewri_posterior_std_is_calibrated(simulation):
    # the MMSE estimate's error is the posterior spread: its RMS must match the RMS std
    for radius in RADII:
        for run in ("bewri", "limit"):
            err, q, _ = simulation[radius][run]
            assert not q["infeasible"].any()
            found = ratio_ci(err, q["posterior_std"])
            assert 0.9 < found[1] and found[2] < 1.1, (radius, run, found)


def test_ring_within_1p3_bewri_at_radius_5(simulation):
    found = _ratio(simulation, 5, "ring", "bewri")
    assert found[2] <= 1.3, found
    assert _ratio(simulation, 5, "ring", "centroid")[2] < 1.0


def test_circle_fit_accuracy(simulation):
    for radius in RADII:
        err, q, radii = simulation[radius]["circle"]
        found = ratio_ci(err, simulation[radius]["centroid"][0])
        assert found[2] <= 1.05, (radius, found)
        bias = q["fit_radius"] - radii
        assert abs(bias.mean()) + 3 * bias.std() / np.sqrt(len(bias)) < 0.03, radius
        assert np.all(q["distortion"] < 0.45)


def test_radius_estimates(simulation):
    for radius in RADII:
        for run, tol in (("bewri", 0.1), ("limit", 0.1), ("ring", 0.15)):
            _, q, radii = simulation[radius][run]
            found = rms_ci(q["fit_radius"] - radii)
            assert found[2] < tol, (run, radius, found)


def test_ring_quality_of_disks(simulation):
    for radius in RADII:
        q = simulation[radius]["ring"][1]
        assert np.all(q["ring_width"] > 0)
        assert np.all(q["distortion"] == 0)
        assert np.all(q["circularity"] == 1)


def test_limit_run_respects_the_prior(simulation):
    for radius in RADII:
        lo, hi = BANDS[radius]
        q = simulation[radius]["limit"][1]
        assert not q["outside_prior"].any()
        assert np.all((q["fit_radius"] >= lo) & (q["fit_radius"] <= hi))


def test_bewri_exact_rule_matches_approximation(rng_seed):
    image, truth = _field(4, 30, rng_seed)
    e_fast, q_fast = _errors(image, truth, "bewri")
    e_exact, q_exact = _errors(image, truth, "bewri", exact=True)
    assert _rms(e_fast - e_exact) < 0.003
    assert np.max(np.abs(q_fast["fit_radius"] - q_exact["fit_radius"])) < 0.01


def test_bewri_feasible_set_contains_truth(rng_seed):
    # the true disk rasterises to the blob, so the feasible set holds the true centre (all
    # 20 blobs searched: more than a small frame's default budget)
    image, truth = _field(3, 20, rng_seed + 1)
    seg = find_segments(image, 0.5)
    bp = boundary_pixels(seg)
    res = detect_markers(image, threshold=0.5, method="bewri", fit_budget=np.inf)
    for k in range(seg.n_blobs):
        j = np.argmin(np.linalg.norm(truth - res.xy[k], axis=1))
        inner = bp.inner[bp.inner_ptr[k] : bp.inner_ptr[k + 1]]
        outer = bp.outer[bp.outer_ptr[k] : bp.outer_ptr[k + 1]]
        mean, radius, std = feasible_mean(inner, outer, truth[j], exact=True)
        assert np.all(np.isfinite(mean))
        assert np.linalg.norm(mean - res.xy[k]) < 0.01


def test_bewri_is_the_brute_force_posterior_mean():
    """Monte-Carlo check: sample (x0, y0, r) uniformly, keep the disks whose exact
    rasterisation equals the blob, and compare their mean with bewri's."""
    rng = np.random.default_rng(7)
    gy, gx = np.mgrid[3:14, 3:14]  # every pixel a disk near (8, 8) of radius < 3 can touch
    for _ in range(3):
        truth = 8.0 + rng.uniform(-0.5, 0.5, 2)
        image = render_disks((17, 17), [truth], 2.5, bits=1)
        res = detect_markers(image, threshold=0.5, method="bewri", exact=True)
        n = 25000
        x = res.xy[0, 0] + rng.uniform(-0.3, 0.3, n)
        y = res.xy[0, 1] + rng.uniform(-0.3, 0.3, n)
        r = rng.uniform(2.2, 2.8, n)
        cov = pixel_coverage(gx.ravel(), gy.ravel(), x[:, None], y[:, None], r[:, None])
        ok = np.all((cov > 0.5) == image[3:14, 3:14].ravel().astype(bool), axis=1)
        assert ok.sum() > 200
        edge = (np.abs(x - res.xy[0, 0]) > 0.28) | (np.abs(y - res.xy[0, 1]) > 0.28)
        assert not np.any(ok & (edge | (r < 2.22) | (r > 2.78)))  # the box holds the set
        se = np.sqrt(x[ok].var() / ok.sum())
        assert abs(x[ok].mean() - res.xy[0, 0]) < 4 * se + 2e-3
        assert abs(y[ok].mean() - res.xy[0, 1]) < 4 * se + 2e-3
        assert abs(r[ok].mean() - res.quality["fit_radius"][0]) < 0.01
        std = np.sqrt(0.5 * (x[ok].var() + y[ok].var()))
        assert abs(std - res.quality["posterior_std"][0]) < 0.1 * std


def _rasterises_to(on, px, py, x, y, r, margin=0.1):
    """(S,) bool: the disks ``(x, y, r)`` (S,) give exactly the states ``on`` (M,) of the
    pixels centred at ``px, py`` (M,) under the exact rule (coverage > 1/2).

    A circle through a pixel's centre covers at most half of it (the disk lies within the
    tangent half-plane, which halves the pixel), and for radii above 2.4 px one larger by
    0.05 px covers more than half (first-order shift ``ℓ²/(24 d)`` <= 0.042 px), so a
    pixel whose centre is more than ``margin`` inside (outside) the circle is on (off); the
    exact coverage is computed for the others only (checked against all in the test)."""
    d = np.hypot(px[None] - x[:, None], py[None] - y[:, None])
    state = d < r[:, None]
    i, j = np.nonzero(np.abs(d - r[:, None]) < margin)
    state[i, j] = pixel_coverage(px[j], py[j], x[i], y[i], r[i]) > 0.5
    return np.all(state == on[None], axis=1)


def _posterior(image, truth, radius, band, rng, samples=10000, reach=0.8):
    """Brute-force posterior of ``(x0, y0, r)`` given the blob of one disk of the wide
    draw: uniform samples in a box around the truth (radius within the band) are kept when
    their exact rasterisation is the observed blob; the box is shrunk onto the kept ones
    (grown where they touch its sides) until none lies near a side but the band's ends,
    then sampled again, for about 2000 kept samples.
    The box stays within ``reach`` of the truth, so only the pixels within ``2 reach +
    0.1`` px of the true circle can change state. Returns the kept samples (K, 3)."""
    x0, y0 = truth
    gy, gx = np.nonzero(np.ones(image.shape, bool))
    d = np.hypot(gx - x0, gy - y0)
    near_edge = np.abs(d - radius) < 2 * reach + 0.1
    px, py = gx[near_edge] * 1.0, gy[near_edge] * 1.0
    on = image[gy[near_edge], gx[near_edge]].astype(bool)
    truth3 = np.array([x0, y0, radius])
    floor, ceiling = np.array([-np.inf, -np.inf, band[0]]), np.array([np.inf, np.inf, band[1]])
    lo, hi = np.maximum(truth3 - 0.05, floor), np.minimum(truth3 + 0.05, ceiling)
    for _ in range(16):
        u = rng.uniform(lo, hi, (samples, 3))
        kept = u[_rasterises_to(on, px, py, u[:, 0], u[:, 1], u[:, 2])]
        if len(kept) < 30:  # a thin set: more samples (the truth is in it and in the box)
            samples *= 4
            assert samples <= 200_000
            continue
        a, b = kept.min(axis=0), kept.max(axis=0)
        side = 0.05 * (hi - lo)
        low, high = (a - lo < side) & (lo > floor), (hi - b < side) & (hi < ceiling)
        if not (low | high).any():  # the box holds the set: enough samples in it
            u = rng.uniform(lo, hi, (int(samples * max(1.0, 2000 / len(kept))), 3))
            return u[_rasterises_to(on, px, py, u[:, 0], u[:, 1], u[:, 2])]
        lo, hi = (np.maximum(np.where(low, lo - 0.5 * (hi - lo), a - 0.2 * (b - a) - 1e-3), floor),
                  np.minimum(np.where(high, hi + 0.5 * (hi - lo), b + 0.2 * (b - a) + 1e-3), ceiling))
        assert np.all(lo >= truth3 - reach) and np.all(hi <= truth3 + reach), "box too wide"
    raise AssertionError("the feasible set did not settle in its box")


@pytest.mark.parametrize("radius", [3, 5])
def test_bewri_with_the_band_prior_is_the_brute_force_posterior_mean(radius):
    """On cases of the wide draw (the first few and those nearest the band's ends, where the
    prior cuts the feasible set), bewri with ``radius_range`` = the band is the posterior
    mean of the centre under the draw's prior, computed by brute force: the binary limit."""
    centres, radii, cov = band_field(radius)
    band = BANDS[radius]
    ends = np.argsort(np.minimum(radii - band[0], band[1] - radii))[:4]
    rng = np.random.default_rng(radius)
    z = []
    for n, i in enumerate(np.concatenate([np.arange(4), ends])):
        # the disk's own window (its neighbours are farther than k px)
        k = int(np.ceil(radii[i])) + 3
        r0, c0 = int(round(centres[i, 1])) - k, int(round(centres[i, 0])) - k
        image = (cov[r0 : r0 + 2 * k + 1, c0 : c0 + 2 * k + 1] > 0.5).astype(np.uint8)
        truth = centres[i] - [c0, r0]
        res = detect_markers(image, threshold=0.5, method="bewri", radius_range=band, exact=True)
        assert len(res) == 1 and not res.quality["outside_prior"][0]
        kept = _posterior(image, truth, radii[i], band, rng)
        if n == 0:  # the shortcut of _rasterises_to against the exact rule on every pixel
            gy, gx = np.nonzero(np.ones(image.shape, bool))
            u = np.vstack([kept[:500], rng.uniform(kept.min(0), kept.max(0), (1500, 3))])
            full = _rasterises_to(image[gy, gx].astype(bool), gx * 1.0, gy * 1.0, *u.T,
                                  margin=np.inf)
            fast = _rasterises_to(image[gy, gx].astype(bool), gx * 1.0, gy * 1.0, *u.T)
            assert np.array_equal(full, fast) and full[:500].all()
        se = kept[:, :2].std(axis=0) / np.sqrt(len(kept))
        z.append((res.xy[0] - kept[:, :2].mean(axis=0)) / np.hypot(se, 5e-4))
    z = np.abs(np.array(z))
    assert z.max() < 4.5, z.round(1)
    assert np.sqrt(np.mean(z**2)) < 1.6, z.round(1)


# --------------------------------------------------------------- symmetric cases


@pytest.mark.parametrize("method", BINARY)
@pytest.mark.parametrize("offset", [0.0, 0.5])
@pytest.mark.parametrize("radius", [1.3, 2.5, 4.2, 6.7])
def test_symmetric_disk_gives_its_centre(method, offset, radius):
    centre = np.array([[20.0 + offset, 17.0 + offset]])
    image = render_disks((40, 41), centre, radius, bits=1)
    res = detect_markers(image, threshold=0.5, method=method)
    assert len(res) == 1
    np.testing.assert_allclose(res.xy, centre, atol=1e-9)


# --------------------------------------------------------------- degenerate cases


def _mask_image(points, shape=(12, 14)):
    img = np.zeros(shape, np.uint8)
    for x, y in points:
        img[y, x] = 1
    return img


@pytest.mark.parametrize("method", BINARY)
def test_one_pixel_blob(method):
    res = detect_markers(_mask_image([(5, 4)]), threshold=0.5, method=method)
    np.testing.assert_allclose(res.xy, [[5.0, 4.0]], atol=1e-9)
    if method == "bewri":
        assert not res.quality["infeasible"][0]
        assert 0.39 < res.quality["fit_radius"][0] < 0.75


@pytest.mark.parametrize("method", BINARY)
def test_two_pixel_blob(method):
    res = detect_markers(_mask_image([(5, 4), (6, 4)]), threshold=0.5, method=method)
    np.testing.assert_allclose(res.xy, [[5.5, 4.0]], atol=1e-9)
    res = detect_markers(_mask_image([(5, 4), (6, 5)]), threshold=0.5, method=method)
    np.testing.assert_allclose(res.xy, [[5.5, 4.5]], atol=1e-9)


@pytest.mark.parametrize("method", BINARY)
def test_blob_touching_border(method):
    truth = np.array([[0.7, 15.2], [20.3, 15.6]])
    image = render_disks((30, 40), truth, 4.0, bits=1)
    res = detect_markers(image, threshold=0.5, method=method)
    assert len(res) == 2
    assert res.quality["border"].tolist() == [True, False]
    assert np.all(np.isfinite(res.xy))
    assert np.linalg.norm(res.xy[1] - truth[1]) < 0.3
    # cut blobs are biased towards the inside but stay in it
    assert 0.0 <= res.xy[0, 0] < 3.0 and abs(res.xy[0, 1] - truth[0, 1]) < 0.3


def test_merged_blobs_flagged():
    truth = np.array([[12.0, 12.3], [19.6, 12.8]])
    image = render_disks((25, 32), truth, 4.0, bits=1)
    for method in BINARY:
        res = detect_markers(image, threshold=0.5, method=method)
        assert len(res) == 1
        assert abs(res.xy[0, 0] - truth[:, 0].mean()) < 0.6
    ring = detect_markers(image, threshold=0.5, method="ring").quality
    assert ring["distortion"][0] > 1.0 and ring["circularity"][0] < 0.7
    bewri = detect_markers(image, threshold=0.5, method="bewri")
    assert bewri.quality["infeasible"][0]
    centroid = detect_markers(image, threshold=0.5, method="centroid")
    np.testing.assert_allclose(bewri.xy, centroid.xy)


def test_touching_separate_blobs():
    # diagonal contact only: 8-connected, so one blob — must still give finite output
    img = _mask_image([(3, 3), (4, 3), (3, 4), (4, 4), (5, 5), (6, 5), (5, 6), (6, 6)])
    for method in BINARY:
        res = detect_markers(img, threshold=0.5, method=method)
        assert len(res) == 1
        np.testing.assert_allclose(res.xy, [[4.5, 4.5]], atol=1e-9)


@pytest.mark.parametrize("method", BINARY)
def test_neighbouring_blobs_one_pixel_apart(method):
    # separate blobs whose outer boundary pixels overlap: each keeps its own estimate
    truth = np.array([[10.2, 10.4], [19.1, 10.7]])
    image = render_disks((21, 30), truth, 4.0, bits=1)
    seg = find_segments(image, 0.5)
    assert seg.n_blobs == 2
    gap = seg.x1[seg.blob == 1].min() - seg.x2[seg.blob == 0].max()
    assert gap == 2  # one empty column between them
    res = detect_markers(image, threshold=0.5, method=method)
    assert np.all(np.linalg.norm(res.xy - truth, axis=1) < 0.3)
    if method == "bewri":
        assert not res.quality["infeasible"].any()
    if method == "ring":
        assert np.all(res.quality["distortion"] == 0)


def test_half_disk_large_distortion():
    truth = np.array([[15.3, 14.6]])
    full = render_disks((30, 30), truth, 6.0, bits=1)
    half = full.copy()
    half[:, 16:] = 0
    q_full = detect_markers(full, threshold=0.5, method="ring").quality
    q_half = detect_markers(half, threshold=0.5, method="ring").quality
    assert q_full["distortion"][0] == 0
    assert q_half["distortion"][0] > 1.5
    assert q_half["circularity"][0] < 0.75
    c_full = detect_markers(full, threshold=0.5, method="circle").quality["distortion"][0]
    c_half = detect_markers(half, threshold=0.5, method="circle").quality["distortion"][0]
    assert c_half > 2 * c_full
    assert detect_markers(half, threshold=0.5, method="bewri").quality["infeasible"][0]
    kept = detect_markers(half, threshold=0.5, method="ring", min_circularity=0.9)
    assert len(kept) == 0


def test_elongated_ellipse_flagged():
    gy, gx = np.mgrid[0:30, 0:40]
    image = ((((gx - 19.7) / 9.0) ** 2 + ((gy - 14.2) / 4.5) ** 2) < 1).astype(np.uint8)
    ring = detect_markers(image, threshold=0.5, method="ring")
    assert ring.quality["distortion"][0] > 2.0
    assert 0.35 < ring.quality["circularity"][0] < 0.65  # about b/a = 0.5
    np.testing.assert_allclose(ring.xy[0], [19.7, 14.2], atol=0.3)
    assert detect_markers(image, threshold=0.5, method="bewri").quality["infeasible"][0]


def test_blob_filling_image():
    image = np.ones((6, 7), np.uint8)
    image[0, 0] = 0
    for method in BINARY:
        res = detect_markers(image, threshold=0.5, method=method)
        assert len(res) == 1 and np.all(np.isfinite(res.xy))


# --------------------------------------------------------------- pieces and options


def test_boundary_pixels_of_a_square():
    image = _mask_image([(x, y) for x in range(3, 6) for y in range(2, 5)])
    bp = boundary_pixels(find_segments(image, 0.5))
    assert bp.inner_ptr.tolist() == [0, 8]  # all but the middle pixel
    assert (4.0, 3.0) not in map(tuple, bp.inner)
    assert bp.outer_ptr.tolist() == [0, 16]  # the 5 × 5 ring around the 3 × 3 square
    assert set(map(tuple, bp.outer)) == {
        (x, y) for x in range(2, 7) for y in range(1, 6) if not (3 <= x <= 5 and 2 <= y <= 4)
    }


def test_outer_pixel_shared_by_two_blobs():
    bp = boundary_pixels(find_segments(_mask_image([(2, 4), (4, 4)]), 0.5))
    assert bp.outer_ptr.tolist() == [0, 8, 16]
    assert (3.0, 4.0) in map(tuple, bp.outer[:8]) and (3.0, 4.0) in map(tuple, bp.outer[8:])


def test_edge_points_of_a_pixel_and_border():
    pts, blob = edge_points(find_segments(_mask_image([(5, 4)]), 0.5))
    assert sorted(map(tuple, pts)) == [(4.5, 4.0), (5.0, 3.5), (5.0, 4.5), (5.5, 4.0)]
    assert blob.tolist() == [0, 0, 0, 0]
    pts, _ = edge_points(find_segments(_mask_image([(0, 0)]), 0.5), columns=False)
    assert pts.tolist() == [[0.5, 0.0]]


@pytest.mark.skipif(not jit.AVAILABLE, reason="numba is not installed")
def test_compiled_and_array_paths_agree():
    """ring_search and bewri's first-order limits run compiled where numba is installed;
    the array code (without numba) gives the same numbers (to rounding: the compiled
    search runs once per shape and shifts the result to the blob's copies)."""
    image, truth = _field(3.3, 60, 5)
    seg = find_segments(image, 0.5)
    bp = boundary_pixels(seg)
    start = detect_markers(image, threshold=0.5, method="centroid").xy
    fast = ring_search(bp, start, compiled=True)
    slow = ring_search(bp, start, compiled=False)
    for a, b in zip(fast, slow, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    rng = np.random.default_rng(0)
    for k in range(seg.n_blobs):
        inner = bp.inner[bp.inner_ptr[k] : bp.inner_ptr[k + 1]]
        outer = bp.outer[bp.outer_ptr[k] : bp.outer_ptr[k + 1]]
        cx, cy = (fast[0][k, :, None] + rng.uniform(-0.3, 0.3, (2, 50)))
        for prior in ((0.0, np.inf), (3.0, 3.6)):
            a = bewri_module._limits(inner, outer, cx, cy, exact=False, prior=prior, compiled=True)
            b = bewri_module._limits(inner, outer, cx, cy, exact=False, prior=prior, compiled=False)
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_quality_keys():
    image, _ = _field(4, 4, 3)
    keys = {
        "circle": {"fit_radius", "distortion"},
        "ring": {"fit_radius", "ring_width", "distortion", "circularity"},
        "bewri": {"fit_radius", "posterior_std", "infeasible"},
    }
    for method, expected in keys.items():
        q = detect_markers(image, threshold=0.5, method=method).quality
        assert expected | {"area", "radius", "border"} <= set(q)
        assert all(len(v) == 4 for v in q.values())


@pytest.mark.parametrize("method", ["circle", "ring", "bewri"])
def test_unknown_option_rejected(method):
    with pytest.raises(InputError, match="unknown option"):
        detect_markers(_mask_image([(5, 4)]), threshold=0.5, method=method, colour=3)


def test_bewri_grid_option_checked():
    with pytest.raises(InputError, match="grid"):
        detect_markers(_mask_image([(5, 4)]), threshold=0.5, method="bewri", grid=2)


def test_bewri_radius_range_option():
    truth = np.array([[10.3, 11.6], [30.7, 11.2]])
    image = render_disks((24, 42), truth, 4.0, bits=1)
    plain = detect_markers(image, threshold=0.5, method="bewri")
    assert "outside_prior" not in plain.quality
    inside = detect_markers(image, threshold=0.5, method="bewri", radius_range=(3.5, 4.5))
    assert not inside.quality["outside_prior"].any()
    assert np.all((inside.quality["fit_radius"] >= 3.5) & (inside.quality["fit_radius"] <= 4.5))
    assert np.all(np.linalg.norm(inside.xy - truth, axis=1) < 0.2)
    # no disk of the range fits: the mean without the prior, flagged (proving that takes
    # the array code's search, more than the default budget of so small a frame)
    outside = detect_markers(image, threshold=0.5, method="bewri", radius_range=(2.0, 3.0),
                             fit_budget=np.inf)
    assert outside.quality["outside_prior"].all() and not outside.quality["infeasible"].any()
    np.testing.assert_array_equal(outside.xy, plain.xy)
    for bad in ((3.0, 2.0), (-1.0, 2.0), (1.0,), "wide", (np.nan, 2.0), (2.0, 2.0)):
        with pytest.raises(InputError, match="radius_range"):
            detect_markers(image, threshold=0.5, method="bewri", radius_range=bad)


def test_circle_rows_only_one_row_blob_falls_back_to_centroid():
    res = detect_markers(_mask_image([(5, 4), (6, 4), (7, 4)]), threshold=0.5,
                         method="circle", columns=False)
    np.testing.assert_allclose(res.xy, [[6.0, 4.0]])
    assert np.isnan(res.quality["fit_radius"][0])
