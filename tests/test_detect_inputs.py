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
