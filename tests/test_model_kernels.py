"""The ``model`` estimator's compiled kernels equal its array code: the forward model,
the fits, the centre variances, the signal and pixel owners, the fit summary, the windows,
the start, and the budget's admission of a batch (the array code runs where numba is not
installed, so both must give the same numbers)."""

from types import SimpleNamespace

import numpy as np
import pytest
from test_model_estimator import THRESHOLD, _frames, _speckled_frame

from core.detect.processor import detect_markers


def test_compiled_forward_model_is_the_array_code():
    """The compiled model image and Jacobian (each blob padded by its own blur) equal the
    array code's for one blob at a time, sharp, blurred, off-centre and cut by the window."""
    from core.detect.estimators.model_image import blurred_disk
    from core.detect.kernels import model as compiled

    if not compiled.AVAILABLE:
        pytest.skip("numba is not installed: the array code runs alone")
    rng = np.random.default_rng(11)
    h, w = 12, 16
    for fit_blur in (True, False):
        for _ in range(40):
            theta = np.array([[rng.uniform(-2, w + 2) + 100, rng.uniform(-2, h + 2) + 50,
                               rng.uniform(0.3, 6.0), rng.uniform(10, 200), rng.uniform(0, 40),
                               rng.choice([0.0, rng.uniform(0.05, 2.5)])]])
            corner = np.array([100]), np.array([50])
            model, jac = blurred_disk(*corner, (h, w), theta, fit_blur=fit_blur)
            out_model = np.empty((1, h * w))
            out_jac = np.empty((1, h * w, 6 if fit_blur else 5))
            compiled.blurred_disks(corner[0], corner[1], h, w, theta, theta[:, 5].copy(),
                                   fit_blur, out_model, out_jac)
            np.testing.assert_allclose(out_model, model, rtol=0, atol=1e-9)
            np.testing.assert_allclose(out_jac, jac, rtol=0, atol=1e-9)


def test_array_code_fits_as_the_compiled_code(monkeypatch):
    """Without numba the array code runs the same fits (to the blur's truncation)."""
    from core.detect.kernels import model as compiled

    rng = np.random.default_rng(4)
    image, centres = next(_frames(1, rng, noise=0.01, blur_sigma=0.6))
    fast = detect_markers(image, threshold=THRESHOLD, method="model")
    monkeypatch.setattr(compiled, "AVAILABLE", False)
    slow = detect_markers(image, threshold=THRESHOLD, method="model")
    np.testing.assert_allclose(slow.xy, fast.xy, atol=1e-4)
    np.testing.assert_allclose(slow.quality["blur"], fast.quality["blur"], atol=1e-3)


def test_centre_variances_are_the_pseudo_inverse_diagonal():
    """The compiled centre variances equal ``pinv(JᵀJ)``'s first two diagonal entries,
    for full-rank matrices, a parameter without influence (a sharp fit's blur: a zero
    curvature, or one that is rounding noise, solved without the SVD), a matrix scaled
    near the underflow and one whose centre has no influence or a weak blur (the fallback)."""
    from core.detect.estimators.model import _centre_variances
    from core.detect.kernels import model as compiled

    rng = np.random.default_rng(0)
    jac = rng.normal(size=(140, 40, 6))
    jac[120:130, :, 5] *= 1e-12  # a blur whose curvature is rounding noise (a sharp fit)
    jac[130:, :, 5] *= 1e-7  # a weak blur that still counts (1e-14 of the largest)
    normal = np.einsum("gnp,gnq->gpq", jac, jac)
    normal[:40, 5, :] = normal[:40, :, 5] = 0.0
    normal[40:60] *= 1e-200
    normal[60:80, 0, :] = normal[60:80, :, 0] = 0.0
    pseudo = np.linalg.pinv(normal)
    np.testing.assert_allclose(_centre_variances(normal),
                               np.column_stack([pseudo[:, 0, 0], pseudo[:, 1, 1]]), rtol=1e-12)
    if compiled.AVAILABLE:  # only the centre without influence and the weak blur need SVD
        fallback = np.zeros(len(normal), bool)
        compiled.centre_variances(normal, np.empty((len(normal), 2)), fallback,
                                  compiled.REL_PIVOT, compiled.NO_INFLUENCE)
        np.testing.assert_array_equal(np.flatnonzero(fallback),
                                      np.r_[60:80, 130:140])


def test_signal_and_owners_are_those_of_the_array_code(monkeypatch):
    """The compiled signal and moments equal the array code's bit for bit, and the
    owners sorted as key and owner pairs equal those sorted by a permutation (a frame of
    many small blobs; and pixels shared by two blobs' selections: the lower blob first,
    as a stable sort keeps them)."""
    from core.detect.estimators import model as model_module
    from core.detect.kernels import model as compiled

    image, _ = _speckled_frame()
    got = []
    monkeypatch.setattr(model_module, "signal_moments",
                        lambda pix, n, original=model_module.signal_moments:
                        got.append((pix, n)) or original(pix, n))
    detect_markers(image, threshold=THRESHOLD, method="model", fit_budget=0)
    pix, n = got[0]
    h, w = image.shape
    fast = model_module.signal_moments(pix, n)
    monkeypatch.setattr(compiled, "AVAILABLE", False)
    slow = model_module.signal_moments(pix, n)
    np.testing.assert_array_equal(fast[0], slow[0])
    np.testing.assert_array_equal(fast[1], slow[1])
    pairs = model_module.pixel_owners(pix, h, w)
    wide = model_module.pixel_owners(pix, 1 << 16, 1 << 16)  # a frame of 2^32 pixels: int64 keys
    key = pix.y * np.int64(w) + pix.x
    order = np.argsort(key, kind="stable")
    np.testing.assert_array_equal(pairs[0], key[order])
    np.testing.assert_array_equal(pairs[1], pix.blob[order])
    assert pairs[0].dtype == np.int32 and wide[0].dtype == np.int64
    # pixels two blobs' selections share (blobs grouped in order, each in raster order):
    # the lower blob first, as a stable sort keeps them
    rng = np.random.default_rng(1)
    blob = np.repeat(np.arange(300), 20)
    cy, cx = rng.integers(0, 60, 300), rng.integers(0, 80, 300)
    ys, xs = cy[blob] + rng.integers(0, 4, len(blob)), cx[blob] + rng.integers(0, 4, len(blob))
    raster = np.lexsort((xs, ys, blob))
    shared = SimpleNamespace(y=ys[raster], x=xs[raster], blob=blob)
    key = shared.y * np.int64(100) + shared.x
    assert len(np.unique(key)) < len(key)
    order = np.argsort(key, kind="stable")
    keys, owners = model_module.pixel_owners(shared, 70, 100)
    np.testing.assert_array_equal(keys, key[order])
    np.testing.assert_array_equal(owners, shared.blob[order])


@pytest.mark.parametrize("read_noise", [None, 2.55])
def test_the_compiled_fit_summary_is_the_array_summary(read_noise, monkeypatch):
    """Residuals and standard errors of a batch of fits from the compiled statistics pass
    equal the array code's (to summation order), with and without a given read noise."""
    from core.detect.estimators import model as model_module
    from core.detect.kernels import model as compiled

    if not compiled.AVAILABLE:
        pytest.skip("numba is not installed: the array code runs alone")
    fits = []
    original = model_module._Fit.summary

    def keep(self, image):
        fits.append((self, image))
        return original(self, image)

    monkeypatch.setattr(model_module._Fit, "summary", keep)
    image, _ = next(_frames(1, np.random.default_rng(9), noise=0.01, blur_sigma=0.6))
    detect_markers(image, threshold=THRESHOLD, method="model", read_noise=read_noise)
    assert fits
    for fit, grey in fits:
        fast = original(fit, grey)
        with monkeypatch.context() as patch:
            patch.setattr(compiled, "AVAILABLE", False)
            slow = original(fit, grey)
        for got, want in zip(fast[1:4], slow[1:4], strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-12)
            assert np.all(np.isfinite(got))


def _calls_on_speckles(monkeypatch, name, **options):
    """The unwrapped function ``name`` of the model estimator and the arguments of each of
    its calls while the estimator runs compiled on the speckled frame (skipped without
    numba: the array code then runs alone)."""
    from core.detect.estimators import model as model_module
    from core.detect.kernels import model as compiled

    if not compiled.AVAILABLE:
        pytest.skip("numba is not installed: the array code runs alone")
    calls = []
    original = getattr(model_module, name)

    def keep(*args):
        calls.append(args)
        return original(*args)

    monkeypatch.setattr(model_module, name, keep)
    image, _ = _speckled_frame()
    detect_markers(image, threshold=THRESHOLD, method="model", **options)
    assert calls
    return original, calls


def test_the_compiled_windows_are_the_array_windows(monkeypatch):
    """The fit windows cut compiled (values, mask: cells of other blobs' selections, the
    window's box and the image edge excluded) equal the array code's, on a frame of many
    small blobs that share pixels and reach the image edge."""
    from core.detect.kernels import model as compiled

    original, calls = _calls_on_speckles(monkeypatch, "fit_windows")
    for args in calls:
        fast = original(*args)
        with monkeypatch.context() as patch:
            patch.setattr(compiled, "AVAILABLE", False)
            slow = original(*args)
        for got, want in zip(fast, slow, strict=True):
            np.testing.assert_array_equal(got, want)
        assert 0 < fast[1].sum() < fast[1].size


@pytest.mark.parametrize("n_par", [5, 6])
def test_the_compiled_start_is_the_array_start(monkeypatch, n_par):
    """The fits' start computed compiled (weighted centroid, equivalent radius, contrast,
    background, start blur) equals the array code's to rounding, on the windows of a frame
    of many small blobs (some without any value above their background: centre 0, radius
    1/2, as the array code gives them)."""
    from core.detect.kernels import model as compiled

    original, calls = _calls_on_speckles(monkeypatch, "_start",
                                         **({} if n_par == 6 else {"blur": 0.6}))
    for values, mask, gx, gy, background, plateau, opts, n in calls:
        assert n == n_par
        fast = original(values, mask, gx, gy, background, plateau, opts, n)
        with monkeypatch.context() as patch:
            patch.setattr(compiled, "AVAILABLE", False)
            slow = original(values, mask, gx, gy, background, plateau, opts, n)
        np.testing.assert_allclose(fast, slow, rtol=1e-12, atol=1e-12)
        # some zero-signal windows: the start of a blob with nothing above its background
        dark = original(np.zeros_like(values), mask, gx, gy, background + 1.0, plateau, opts, n)
        np.testing.assert_array_equal(dark[:, :3], np.column_stack(
            [np.zeros(len(values)), np.zeros(len(values)), np.full(len(values), 0.5)]))


@pytest.mark.parametrize("units, share", [(1000.0, 1.0), (1000.0, 1 / 16), (0.0, 1.0),
                                          (np.inf, 1 / 16), (999.0, 1.0)])
def test_blobs_of_equal_cost_are_admitted_as_by_their_costs(units, share):
    """The budget takes blobs of one cost (a batch's window shape) as it takes them from
    their costs: the same count from the first, the same units left, the same spent flag;
    none above the one-blob cap, without spending it."""
    from core.detect.estimators.budget import FrameBudget

    for count in (0, 1, 3, 12):
        for cost in (0.0, 1.0, 62.5, 144.0, 400.0, 2000.0):
            by_costs, equal = FrameBudget(units, blob_share=share), FrameBudget(units,
                                                                               blob_share=share)
            for _ in range(3):  # several batches in a row
                took = by_costs.admit(np.full(count, cost))
                assert equal.admit_equal(count, cost) == len(took)
                np.testing.assert_array_equal(took, np.arange(len(took)))
                assert (equal.left, equal.spent) == (by_costs.left, by_costs.spent)
