"""The independent disk simulation of the accuracy tests, checked (tests/independent_disks.py).

The wide-draw figures of ``test_binary_estimators``, ``test_grey_estimators`` and
``test_model_estimator`` are measured on disks rasterised by supersampling instead of by
``core.synth.disks`` (which draws with the estimators' own forward model). Here: the
supersampled count is the count of every sample point, it converges to the exact pixel
area of ``core.synth.disks`` at the supersampling error, its 1-bit and 8-bit images are
``core.synth``'s but where a pixel sits within that error of a decision level, the wide
draw is what it claims, and the confidence intervals of ``tests/accuracy_stats.py`` agree
with a bootstrap and cover the truth at their nominal rate.
"""

import numpy as np
from accuracy_stats import bootstrap_ratio_ci, ratio_ci, rms_ci
from independent_disks import BANDS, quantise, supersampled_coverage, wide_draw

from core.synth.disks import disk_coverage, quantize


def _point_count(shape, centres, radii, n):
    """Coverage by testing every one of the ``n × n`` points of every pixel."""
    h, w = shape
    t = (np.arange(n) + 0.5) / n - 0.5
    py = (np.arange(h)[:, None] + t[None, :]).ravel()  # (h n,) sample heights
    px = (np.arange(w)[:, None] + t[None, :]).ravel()
    out = np.zeros(shape)
    for (x0, y0), r in zip(centres, radii, strict=True):
        inside = (px[None, :] - x0) ** 2 + (py[:, None] - y0) ** 2 < r * r
        out += inside.reshape(h, n, w, n).sum(axis=(1, 3)) / (n * n)
    return np.minimum(out, 1.0)


def test_supersampling_counts_every_sample_point():
    rng = np.random.default_rng(1)
    centres = rng.uniform(6, 18, (6, 2))
    radii = rng.uniform(0.4, 5.5, 6)
    for n in (7, 16):
        for c, r in zip(centres, radii, strict=True):
            np.testing.assert_array_equal(
                supersampled_coverage((25, 24), [c], [r], n=n), _point_count((25, 24), [c], [r], n)
            )


def test_agrees_with_core_synth_to_the_supersampling_error():
    shape, centres, radii = wide_draw(36, 1.5, 10.5, rng=2)
    exact = disk_coverage(shape, centres, radii)
    errors = {}
    for n in (64, 256, 1024):
        diff = supersampled_coverage(shape, centres, radii, n=n) - exact
        errors[n] = np.abs(diff).max()
        assert errors[n] <= 0.25 / n, (n, errors[n])
        assert np.sqrt(np.mean(diff[exact > 0] ** 2)) <= 0.02 / n
    assert errors[1024] < 0.25 * errors[256] < 0.25**2 * errors[64]
    # the images: equal but where the exact value is within that error of a decision
    cov = supersampled_coverage(shape, centres, radii)
    differ = (cov > 0.5) != (exact > 0.5)
    assert np.all(np.abs(exact[differ] - 0.5) < errors[256])
    ours, theirs = quantise(cov, 8), quantize(0.8 * exact, 8)
    off = ours != theirs
    assert np.abs(ours.astype(int) - theirs).max() <= 1
    level = 0.8 * 255 * exact[off]  # where they differ it is next to a rounding step
    assert np.all(np.abs(level - np.floor(level) - 0.5) < 0.8 * 255 * errors[256])


def test_the_wide_draw():
    for lo, hi in BANDS.values():
        shape, centres, radii = wide_draw(5000, lo, hi, rng=3, gap=8)
        assert np.all((radii >= lo) & (radii <= hi))
        # disks at least the gap apart and from the image edge
        assert np.all(centres - radii[:, None] >= 8)
        assert np.all(centres + radii[:, None] <= shape[0] - 8)
        phase = centres - np.rint(centres)
        assert np.all(np.abs(phase) <= 0.5)
        # phases and radii uniform: 10 bins each, counts within 5 sigma of 500
        for values, a, b in ((phase[:, 0], -0.5, 0.5), (phase[:, 1], -0.5, 0.5), (radii, lo, hi)):
            counts = np.histogram(values, bins=10, range=(a, b))[0]
            assert np.all(np.abs(counts - 500) < 5 * np.sqrt(450)), counts
        # neighbouring cells' centres at least 2 r_hi + gap − 1 apart
        side = int(np.ceil(np.sqrt(5000)))
        assert np.diff(centres[:side, 0]).min() >= 2 * hi + 8 - 1
        assert np.diff(centres[::side, 1]).min() >= 2 * hi + 8 - 1


def test_confidence_intervals():
    rng = np.random.default_rng(4)
    # heavy-tailed, correlated errors of two "estimators"
    a = rng.standard_t(5, (5000, 2)) * 0.05
    b = 0.8 * a + rng.normal(0, 0.03, (5000, 2))
    delta, boot = ratio_ci(b, a), bootstrap_ratio_ci(b, a, rounds=1000)
    assert abs(delta[0] - boot[0]) < 1e-12
    assert abs(delta[1] - boot[1]) < 0.004 and abs(delta[2] - boot[2]) < 0.004
    # the intervals cover the true value in about 95 % of draws (bounded errors, as the
    # estimators' are: uniform, and a second one 0.8 × the first plus its own)
    def draw(m):
        a = rng.uniform(-0.15, 0.15, (m, 2))
        return a, 0.8 * a + rng.uniform(-0.05, 0.05, (m, 2))

    rms_true = 0.15 / np.sqrt(3)
    ratio_true = np.sqrt(0.64 + (0.05 / 0.15) ** 2)
    hits = []
    for _ in range(400):
        a, b = draw(500)
        _, lo, hi = rms_ci(a)
        _, r_lo, r_hi = ratio_ci(b, a)
        hits.append((lo <= rms_true <= hi, r_lo <= ratio_true <= r_hi))
    rate = np.mean(hits, axis=0)
    assert np.all((0.92 < rate) & (rate < 0.98)), rate
