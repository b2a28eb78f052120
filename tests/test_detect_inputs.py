"""detect_markers on every kind of input: supported formats give the same centres, bad ones
a clear error or an empty result with a reason — never a crash."""

import numpy as np
import pytest

from core import ImageError, InputError, detect_markers, estimator_names
from core.synth.disks import disk_coverage

TRUTH = np.array([[12.3, 10.6], [30.7, 22.2]])


def _signal(shape=(36, 48)):
    return 0.8 * disk_coverage(shape, TRUTH, 3.5)


def _err(result):
    xy = result.xy[np.argsort(result.xy[:, 0])]
    return np.abs(xy - TRUTH).max()


@pytest.mark.parametrize(
    "image, kwargs",
    [
        (np.rint(_signal() * 255).astype(np.uint8), {}),
        (np.rint(_signal() * 65535).astype(np.uint16), {}),
        (np.rint(_signal() * 4095).astype(np.uint16), {"bits": 12}),
        (np.rint(_signal() * 1023).astype(np.uint16), {"bits": 10}),
        (_signal().astype(np.float32), {}),
        (_signal(), {}),
        (np.rint(_signal() * 255).astype(np.int64), {}),
        (np.repeat(np.rint(_signal() * 255).astype(np.uint8)[:, :, None], 3, axis=2), {}),
        (np.rint(_signal() * 255).astype(np.uint8)[:, :, None], {}),
    ],
    ids=["uint8", "uint16", "12-bit", "10-bit", "float32", "float64", "int64", "rgb", "hw1"],
)
def test_supported_inputs_give_the_same_centres(image, kwargs):
    result = detect_markers(image, method="weighted", **kwargs)
    assert len(result) == 2
    assert _err(result) < 0.02


def test_a_boolean_comparator_image():
    result = detect_markers(_signal() > 0.4, method="centroid")
    assert len(result) == 2 and _err(result) < 0.2


@pytest.mark.parametrize(
    "image, match",
    [
        (np.zeros((0, 0), np.uint8), "empty"),
        (np.zeros((5, 0), np.uint8), "empty"),
        (np.zeros((4, 4, 4, 4), np.uint8), "shape"),
        (np.zeros(10, np.uint8), "shape"),
        (np.zeros((4, 4), complex), "dtype"),
        (np.array([["a", "b"]]), "dtype"),
        (np.full((4, 4), np.nan), "NaN"),
        (np.array([[0.0, np.inf], [0.0, 0.0]]), "NaN or infinite"),
        (-np.ones((4, 4), np.int16), "negative"),
    ],
)
def test_bad_images_raise_clear_errors(image, match):
    with pytest.raises(ImageError, match=match):
        detect_markers(image)


def test_values_above_the_declared_bit_depth():
    with pytest.raises(ImageError, match="12-bit"):
        detect_markers(np.full((4, 4), 5000, np.uint16), bits=12)


@pytest.mark.parametrize("method", estimator_names())
def test_black_saturated_and_flat_images_give_empty_results_with_a_reason(method):
    for image in (np.zeros((20, 20), np.uint8), np.full((20, 20), 255, np.uint8),
                  np.full((20, 20), 40, np.uint8)):
        result = detect_markers(image, method=method)
        assert len(result) == 0 and result.xy.shape == (0, 2)
        assert result.notes, "an empty result must say why"


def test_saturated_image_note_says_what_to_do():
    result = detect_markers(np.full((8, 8), 255, np.uint8), threshold=100)
    assert "saturated" in result.notes[0] and "threshold" in result.notes[0]


def test_a_blob_covering_the_whole_image_is_not_a_crash():
    img = np.full((20, 20), 200, np.uint8)
    img[0, 0] = 0
    result = detect_markers(img, threshold=100, method="interpolated")
    assert len(result) <= 1


def test_bad_arguments_name_the_choices():
    img = np.rint(_signal() * 255).astype(np.uint8)
    with pytest.raises(InputError, match="centroid"):
        detect_markers(img, method="nope")
    with pytest.raises(InputError, match="selection"):
        detect_markers(img, selection="all")
    with pytest.raises(InputError, match="finite"):
        detect_markers(img, threshold=float("nan"))
    with pytest.raises(InputError, match="option"):
        detect_markers(img, method="weighted", bogus=1)


def test_threshold_in_raw_counts_and_the_default():
    img = np.rint(_signal() * 255).astype(np.uint8)
    assert detect_markers(img).threshold == 0.5 * img.max()
    assert len(detect_markers(img, threshold=250)) == 0  # above the plateau: nothing


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32, np.float64])
def test_the_compiled_inside_check_is_the_array_check(dtype, monkeypatch):
    """Whether a centre lies on its blob: the compiled check answers as the array code on
    random boxes, centres on their edges and corners, beyond the image's edges and NaN."""
    from core import jit
    from core.detect import processor

    if not jit.AVAILABLE:
        pytest.skip("numba is not installed: the array code runs alone")
    rng = np.random.default_rng(1)
    for _ in range(30):
        h, w = rng.integers(1, 40, 2)
        data = (rng.random((h, w)) * 200).astype(dtype)
        n = 60
        x0, y0 = rng.integers(0, w, n), rng.integers(0, h, n)
        x1 = np.minimum(x0 + rng.integers(0, 5, n), w - 1)
        y1 = np.minimum(y0 + rng.integers(0, 5, n), h - 1)
        boxes = np.column_stack([x0, y0, x1, y1]).astype(np.int64)
        xy = np.column_stack([rng.uniform(-3, w + 2, n), rng.uniform(-3, h + 2, n)])
        xy[:10] = np.column_stack([x0[:10] - 0.5, y1[:10] + 0.5])  # on the boxes' corners
        xy[10:15] = np.column_stack([x1[10:15] + 0.5 + 1e-9, y0[10:15]])  # just beyond
        xy[rng.random(n) < 0.1] = np.nan
        threshold = float(rng.uniform(20, 180))
        fast = processor._inside_blobs(xy, boxes, data, threshold)
        with monkeypatch.context() as patch:
            patch.setattr(jit, "AVAILABLE", False)
            slow = processor._inside_blobs(xy, boxes, data, threshold)
        np.testing.assert_array_equal(fast, slow)
        assert fast.any() and not fast.all()
