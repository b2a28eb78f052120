"""The binary estimators on frames of many blobs: their shortcuts change no answer.

A blob whose ring-fit margin is below ``HOPELESS_MARGIN`` is infeasible under either rule;
blobs of one shape are integrated once and the result shifted; the compiled integration and
boundary scan give the array code's numbers.
"""

import numpy as np
import pytest

from core import jit
from core.detect.estimators import bewri as bewri_module
from core.detect.estimators.bewri import HOPELESS_MARGIN, feasible_mean
from core.detect.estimators.binary import ring_search
from core.detect.estimators.boundary import boundary_pixels
from core.detect.estimators.budget import FrameBudget
from core.detect.processor import detect_markers
from core.detect.segments import find_segments
from core.errors import InputError
from core.synth.disks import render_disks


def _odd_shapes(seed, n=60, size=(48, 48)):
    """Binary images of single blobs no disk rasterises to: ellipses of aspect 1.3-4,
    rings, L shapes and thresholded smooth noise."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[: size[0], : size[1]].astype(float)
    cx, cy = size[1] / 2, size[0] / 2
    for i in range(n):
        kind = i % 4
        if kind == 0:
            a = rng.uniform(3, 12)
            b = a / rng.uniform(1.3, 4)
            t = rng.uniform(0, np.pi)
            u = (xx - cx) * np.cos(t) + (yy - cy) * np.sin(t)
            v = -(xx - cx) * np.sin(t) + (yy - cy) * np.cos(t)
            on = (u / a) ** 2 + (v / b) ** 2 < 1
        elif kind == 1:
            d = np.hypot(xx - cx - rng.uniform(0, 1), yy - cy - rng.uniform(0, 1))
            r = rng.uniform(6, 15)
            on = (d < r) & (d > r - rng.uniform(1.5, 4))
        elif kind == 2:
            w, h, t = rng.integers(6, 20), rng.integers(6, 20), rng.integers(2, 5)
            on = np.zeros(size, bool)
            on[10 : 10 + h, 10 : 10 + t] = True
            on[10 + h - t : 10 + h, 10 : 10 + w] = True
        else:
            noise = rng.normal(size=(6, 6))
            big = np.kron(noise, np.ones((6, 6)))[: size[0] - 8, : size[1] - 8]
            on = np.zeros(size, bool)
            on[4 : 4 + big.shape[0], 4 : 4 + big.shape[1]] = big > 0.3
        yield on.astype(np.uint8)


def _centroids(seg):
    """(B, 2) centroids of the blobs of ``seg`` from their segments."""
    w = seg.dx.astype(float)
    mid = seg.x2 + 0.5 - 0.5 * w
    n = seg.n_blobs
    total = np.bincount(seg.blob, w, n)
    return np.column_stack([np.bincount(seg.blob, w * mid, n) / total,
                            np.bincount(seg.blob, w * seg.y, n) / total])


@pytest.mark.parametrize("seed", range(3))
def test_a_blob_below_the_margin_is_infeasible_under_both_rules(seed):
    hopeless = 0
    for image in _odd_shapes(seed):
        seg = find_segments(image, 0.5)
        bp = boundary_pixels(seg)
        start, r_in, r_out = ring_search(bp, _centroids(seg))
        for k in np.flatnonzero(r_out - r_in < HOPELESS_MARGIN):
            inner = bp.inner[bp.inner_ptr[k] : bp.inner_ptr[k + 1]]
            outer = bp.outer[bp.outer_ptr[k] : bp.outer_ptr[k + 1]]
            for exact in (False, True):
                mean, _, _ = feasible_mean(inner, outer, start[k], exact=exact)
                assert np.isnan(mean).all(), (k, exact, r_out[k] - r_in[k])
            hopeless += 1
    assert hopeless >= 20  # the shapes reach the shortcut


def test_blobs_of_one_shape_are_integrated_once(monkeypatch):
    """The same disk image at whole-pixel shifts gets its centre shifted (to 1e-9 px) and
    is integrated once; another phase is another shape."""
    rng = np.random.default_rng(11)
    phases = rng.uniform(0, 1, (3, 2))
    shifts = np.array([[x, y] for x in (10, 40, 70) for y in (10, 40)], float)
    rows = [shifts + [0, 80 * i] for i in range(len(phases))]  # a band of each phase
    truth = np.concatenate([r + p for r, p in zip(rows, phases, strict=True)])
    image = render_disks((250, 100), truth, 3.3, bits=1)
    calls = []
    real = bewri_module._shape_mean

    def counted(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(bewri_module, "_shape_mean", counted)
    res = detect_markers(image, threshold=0.5, method="bewri")
    assert len(res) == len(truth) and len(calls) == len(phases)
    monkeypatch.setattr(bewri_module, "_shape_mean", real)
    order = np.argmin(np.linalg.norm(res.xy[:, None] - truth[None], axis=2), axis=0)
    for i, p in enumerate(phases):
        got = res.xy[order[i * len(shifts) : (i + 1) * len(shifts)]] - rows[i]
        alone = detect_markers(render_disks((30, 30), [shifts[0] + p - 5], 3.3, bits=1),
                               threshold=0.5, method="bewri").xy[0] - shifts[0] + 5
        np.testing.assert_allclose(got, np.broadcast_to(alone, got.shape), atol=1e-9)
        assert not res.quality["infeasible"][order[i * len(shifts)]]


@pytest.mark.skipif(not jit.AVAILABLE, reason="numba is not installed")
@pytest.mark.parametrize("radius", [0.8, 2.2, 4.5, 9.0])
def test_the_compiled_first_order_mean_is_the_array_mean(radius):
    """bewri's compiled first-order integration gives feasible_mean's centre, radius and
    spread (to 1e-9 px), with and without a radius prior; where it finds no feasible set
    it says so and the array code takes over."""
    rng = np.random.default_rng(int(radius * 10))
    truth = np.column_stack([rng.uniform(12, 188, 30), rng.uniform(12, 188, 30)])
    seg = find_segments(render_disks((200, 200), truth, radius, bits=1), 0.5)
    bp = boundary_pixels(seg)
    start, _, _ = ring_search(bp, _centroids(seg))
    compared = 0
    for k in range(seg.n_blobs):
        inner = bp.inner[bp.inner_ptr[k] : bp.inner_ptr[k + 1]]
        outer = bp.outer[bp.outer_ptr[k] : bp.outer_ptr[k + 1]]
        for prior in (None, (radius - 0.2, radius + 0.2)):
            got = bewri_module._shape_mean(inner, outer, start[k], 24, False, prior,
                                           FrameBudget(np.inf))
            want = feasible_mean(inner, outer, start[k], radius_range=prior)
            np.testing.assert_allclose(np.r_[got[0], got[1:]], np.r_[want[0], want[1:]],
                                       rtol=0, atol=1e-9)
            compared += np.isfinite(want[0][0])
    assert compared >= seg.n_blobs  # the disks are feasible


@pytest.mark.skipif(not jit.AVAILABLE, reason="numba is not installed")
def test_the_vector_radii_are_the_pixel_by_pixel_radii_to_the_bit():
    """The feasible-set kernel's radii, extremes and limits (kernels.feasible) are those of
    bewri's one-pixel rule bit for bit, centres on and 1e-13 px from a pixel centre
    included (the clamp to the smallest radius is taken after the extreme there)."""
    from core.detect.kernels import feasible

    rng = np.random.default_rng(5)
    pixels = rng.integers(-6, 7, size=(41, 2)).astype(float)
    centres = np.vstack([rng.uniform(-2, 2, (200, 2)), pixels[:5], pixels[:5] + 1e-13])
    work = np.empty(len(pixels))
    r_min = bewri_module._R_MIN
    for x, y in centres:
        one = np.array([max(bewri_module._rho(px - x, py - y), r_min) for px, py in pixels])
        feasible._radii_at(pixels[:, 0].copy(), pixels[:, 1].copy(), x, y, work)
        assert max(feasible._largest(work), r_min) == one.max()
        assert max(feasible._smallest(work), r_min) == one.min()
        inner, outer = pixels[:23], pixels[23:]
        want = bewri_module._first_order_limits(inner, outer, np.array([x]), np.array([y]),
                                                0.0, np.inf)
        got = feasible._limits_at(inner[:, 0].copy(), inner[:, 1].copy(), outer[:, 0].copy(),
                                  outer[:, 1].copy(), x, y, r_min, 0.0, np.inf, work, work.copy())
        assert got == (want[0][0], want[1][0])
    assert feasible._largest(work[:0]) == -np.inf and feasible._smallest(work[:0]) == np.inf


@pytest.mark.skipif(not jit.AVAILABLE, reason="numba is not installed")
@pytest.mark.parametrize("seed", range(4))
def test_the_compiled_boundary_scan_is_the_array_scan(seed):
    """The same inner and outer boundary pixels in the same order, on noise blobs that
    touch each other's outer pixels and the image edges."""
    rng = np.random.default_rng(seed)
    image = (rng.random((37, 53)) < [0.1, 0.3, 0.5, 0.7][seed]).astype(np.uint8)
    seg = find_segments(image, 0.5)
    a = boundary_pixels(seg, compiled=True)
    b = boundary_pixels(seg, compiled=False)
    for name in ("inner", "inner_ptr", "outer", "outer_ptr"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert len(a.outer) > 0 and len(a.inner) > 0


def test_the_half_coverage_radius_lies_between_d_and_its_bound():
    """Both rules' radius covering half of a pixel at distance d lies in [d, sqrt(d² + 1/2)]:
    the bound bewri's infeasibility certificate rests on."""
    rng = np.random.default_rng(2)
    pixels = rng.integers(-6, 7, (400, 2)).astype(float)
    cx, cy = rng.uniform(-1, 1, 400), rng.uniform(-1, 1, 400)
    for exact in (False, True):
        rho = np.diagonal(bewri_module._half_radius(pixels, cx, cy, exact=exact))
        d = np.hypot(pixels[:, 0] - cx, pixels[:, 1] - cy)
        assert np.all(rho >= d - 1e-9) and np.all(rho <= np.sqrt(d * d + 0.5) + 1e-9)


@pytest.mark.skipif(not jit.AVAILABLE, reason="numba is not installed")
def test_a_certainly_infeasible_blob_has_no_feasible_centre():
    """Where the grid certificate says no disk fits near the ring centre, the searches of
    both rules find none; it speaks for most of the odd shapes."""
    said = total = 0
    for seed in range(2):
        for image in _odd_shapes(seed, n=40):
            seg = find_segments(image, 0.5)
            bp = boundary_pixels(seg)
            start, _, _ = ring_search(bp, _centroids(seg))
            for k in range(seg.n_blobs):
                inner = bp.inner[bp.inner_ptr[k] : bp.inner_ptr[k + 1]]
                outer = bp.outer[bp.outer_ptr[k] : bp.outer_ptr[k + 1]]
                if not (len(inner) and len(outer)):
                    continue
                total += 1
                if bewri_module._certainly_infeasible(inner, outer, *start[k]):
                    said += 1
                    for exact in (False, True):
                        assert np.isnan(feasible_mean(inner, outer, start[k], exact=exact)[0]).all()
    assert said >= total // 2


def _speckled_binary_frame():
    """1600 × 1200 binary frame: 15 disks of radius 4 at known positions (what the least
    budget of a frame of thousands of blobs searches) and 4 000 speckles of one to three
    pixels, each of its own shape mostly."""
    rng = np.random.default_rng(8)
    truth = np.column_stack([rng.uniform(40, 1560, 15), rng.uniform(40, 1160, 15)])
    image = render_disks((1200, 1600), truth, 4.0, bits=1)
    ys, xs = rng.integers(1, 1199, 4000), rng.integers(1, 1599, 4000)
    far = np.min(np.hypot(xs[:, None] - truth[:, 0], ys[:, None] - truth[:, 1]), axis=1) > 10
    image[ys[far], xs[far]] = 1
    image[ys[far] + rng.integers(0, 2, far.sum()), xs[far] + rng.integers(-1, 2, far.sum())] = 1
    return image, truth


def test_bewri_search_budget_bounds_the_work_and_searches_the_markers_first(monkeypatch):
    image, truth = _speckled_binary_frame()
    spent = []
    original = FrameBudget.take

    def counting(self, units):
        taken = original(self, units)
        spent.append(units if taken else 0.0)
        return taken

    monkeypatch.setattr(FrameBudget, "take", counting)
    found = detect_markers(image, threshold=0.5, method="bewri")
    assert 0 < sum(spent) <= bewri_module.FIT_BUDGET * image.size  # the work is bounded
    fitted = found.quality["fitted"]
    assert not np.all(fitted)
    assert any("fit_budget" in note and f"{np.count_nonzero(~fitted)} marker" in note
               for note in found.notes)
    j = np.argmin(np.hypot(*(found.xy[:, None] - truth[None]).T), axis=1)
    assert np.all(fitted[j]) and not np.any(found.quality["infeasible"][j])
    np.testing.assert_allclose(found.xy[j], truth, atol=0.25)  # binary: the bewri error
    # the blobs it did not reach keep their centroids, neither feasible nor infeasible
    assert np.all(np.isnan(found.quality["posterior_std"][~fitted]))
    assert not np.any(found.quality["infeasible"][~fitted])
    spent.clear()
    whole = detect_markers(image, threshold=0.5, method="bewri", fit_budget=np.inf)
    assert np.all(whole.quality["fitted"]) and sum(spent) > bewri_module.FIT_BUDGET * image.size
    same = np.flatnonzero(fitted)
    assert len(whole) == len(found)  # the same blobs: only the refinement differs
    np.testing.assert_allclose(whole.xy[same], found.xy[same], atol=1e-12)


def test_bewri_fit_budget_is_checked():
    image = render_disks((40, 40), [[20.2, 19.7]], 4.0, bits=1)
    for bad in (-1, "lots", True, np.nan):
        with pytest.raises(InputError, match="fit_budget"):
            detect_markers(image, threshold=0.5, method="bewri", fit_budget=bad)


def test_blobs_beyond_the_budgets_reach_are_not_examined(monkeypatch):
    """On a frame of thousands of speckles the boundary pixels are listed only for the
    blobs the budget can reach (largest first); the centres the search gives are those of
    a search that lists every blob, and the rest keep their centroids, not fitted."""
    image, _ = _speckled_binary_frame()
    listed = []
    original = bewri_module.boundary_pixels

    def counting(seg, **kwargs):
        listed.append(seg.n_blobs)
        return original(seg, **kwargs)

    monkeypatch.setattr(bewri_module, "boundary_pixels", counting)
    found = detect_markers(image, threshold=0.5, method="bewri")
    n = len(found)
    assert listed[0] < n / 4  # most speckles never listed
    monkeypatch.setattr(bewri_module, "_within_reach",
                        lambda seg, radius, units: np.ones(len(radius), dtype=bool))
    every = detect_markers(image, threshold=0.5, method="bewri")
    assert listed[1] >= n == len(every)  # every blob listed (the processor drops a few)
    fitted = found.quality["fitted"]
    assert 15 <= fitted.sum() < n and np.all(every.quality["fitted"][fitted])
    np.testing.assert_array_equal(found.xy[fitted], every.xy[fitted])
    centroids = detect_markers(image, threshold=0.5, method="centroid").xy
    np.testing.assert_array_equal(found.xy[~fitted], centroids[~fitted])
    assert not np.any(found.quality["infeasible"][~fitted])
