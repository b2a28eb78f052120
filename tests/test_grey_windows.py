"""The window paths of the grey estimators give the flat-pixel (CSR) paths' results."""

import numpy as np
import pytest

from core.detect.blobs import extract_blobs, find_blobs_general
from core.detect.estimators.grey import weighted
from core.detect.estimators.interpolated import interpolated, interpolated_rows
from core.detect.image import as_grey
from core.detect.processor import BlobContext
from core.synth.disks import render_disks


class _FlatContext(BlobContext):
    """A context whose estimators take the flat-pixel path."""

    windows_native = False


def _frames():
    rng = np.random.default_rng(5)
    far = np.column_stack([rng.permutation(np.arange(20, 380, 24))[:10] + rng.random(10),
                           rng.permutation(np.arange(20, 280, 24))[:10] + rng.random(10)])
    yield render_disks((300, 400), far, 4.0, bits=8, noise=0.01, rng=1), 102, 25
    radii = rng.uniform(1.0, 6.0, len(far))  # unequal sizes: squares zeroed outside boxes
    yield render_disks((300, 400), far, radii, bits=8, noise=0.01, rng=2), 102, 25
    edges = [(0.3, 30.0), (79.6, 25.0), (40.0, 0.2), (35.0, 59.7), (0.0, 0.0), (79.5, 59.5),
             (40.0, 30.0)]
    img = render_disks((60, 80), edges, 3.5, bits=8, noise=0.01, rng=3)
    yield img, 102, 25
    yield img.astype(np.uint16) * 16, 1632, 400
    yield img / 255.0, 0.4, 0.1


CASES = [(weighted, {}), (interpolated, {}), (interpolated, {"edge": "linear"}),
         (interpolated, {"crossing_fraction": 0.3}), (interpolated_rows, {})]


@pytest.mark.parametrize("estimator, options", CASES)
def test_window_path_equals_flat_path(estimator, options):
    for img, threshold, level in _frames():
        grey = as_grey(img)
        blobs = extract_blobs(grey.data, threshold=threshold, level=level)
        assert blobs.one_pass
        ctx = BlobContext(grey, blobs, threshold, level, options=dict(options))
        assert ctx.windows_native
        flat = _FlatContext(grey, blobs, threshold, level, options=dict(options))
        general = BlobContext(grey, find_blobs_general(grey.data, threshold=threshold,
                                                       level=level), threshold, level,
                              options=dict(options))
        xy, quality = estimator(ctx)
        for other in (flat, general):
            xy_o, quality_o = estimator(other)
            np.testing.assert_allclose(xy, xy_o, rtol=0, atol=1e-9)
            assert quality.keys() == quality_o.keys()
            for k in quality:
                np.testing.assert_allclose(quality[k], quality_o[k], rtol=1e-12, atol=1e-9)


def test_compiled_edge_shifts_are_the_array_codes():
    """weighted-boundary's edge correction, pixel by pixel compiled, sums the same shifts
    as the array code a chunk at a time: 8-bit, 16-bit and float frames, blobs on the image
    edges (their outside neighbours read the background), and a speckled frame whose
    pixels take several chunks."""
    from core.detect.estimators.grey import _fills, _moved_by_arrays
    from core.detect.kernels import windows as compiled

    if not compiled.AVAILABLE:
        pytest.skip("numba is not installed: the array code runs alone")
    rng = np.random.default_rng(12)
    speckled = render_disks((400, 600), rng.uniform(10, 590, (40, 2)) * [1, 0.65], 3.0,
                            bits=8, noise=0.02, rng=4)
    ys, xs = rng.integers(0, 400, 3000), rng.integers(0, 600, 3000)
    speckled[ys, xs] = rng.integers(110, 255, 3000)
    cases = list(_frames()) + [(speckled, 102, 25)]
    for img, threshold, level in cases:
        grey = as_grey(img)
        ctx = BlobContext(grey, extract_blobs(grey.data, threshold=threshold, level=level),
                          threshold, level)
        px = ctx.pixels()
        w, _, fill = _fills(px)
        want = _moved_by_arrays(grey.data, px, w, fill)
        got = compiled.moved_sums(grey.data, px.y, px.x, px.blob, px.background, fill, w,
                                  px.n_blobs)
        assert np.count_nonzero(want) > 0
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
