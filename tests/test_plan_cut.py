"""The compiled plan of the one-pass cut (core.detect.kernels.plan) is the array code's
decision to the bit: the same components cut as windows, the same window side and squares,
on frames that take each of its branches (touching markers, oversized blobs, components
leaving their blob's inner box, the window budget shrinking the side, image edges, a
tall component without a blob among noise components above the selection level)."""

import numpy as np
import pytest

from core import jit
from core.detect.components import MAX_WINDOW, boxes_that_meet, oversized
from core.detect.crops import REACH, reach_boxes
from core.detect.windows import MARGIN

pytestmark = pytest.mark.skipif(not jit.AVAILABLE, reason="the plan kernel needs numba")


def _array_plan(found, shape, big, n_pixels):
    """The plan by array code: ``core.detect.components._scanned`` before the kernel, with
    the windows' geometry of the sweep it called (``boxes_that_meet`` for the meetings)."""
    h, w = shape
    boxes = found.boxes
    one = np.full(len(boxes), -1, np.int64)
    single = found.blobs[found.blob_component] == 1
    one[found.blob_component[single]] = np.flatnonzero(single)
    aside = found.blobs > 1
    has_one = one >= 0
    contained = np.zeros(len(boxes), dtype=bool)
    if has_one.any():
        c = np.flatnonzero(has_one)
        inner = reach_boxes(found.blob_boxes[one[c]], (h, w))[1]
        box = boxes[c]
        contained[c] = ~((box[:, :2] < inner[:, :2]) | (box[:, 2:] > inner[:, 2:])).any(axis=1)
        aside[c] = ~contained[c] | big[one[c]]
    grown = np.column_stack([np.maximum(boxes[:, 0] - 1, 0), np.maximum(boxes[:, 1] - 1, 0),
                             np.minimum(boxes[:, 2] + 1, w - 1),
                             np.minimum(boxes[:, 3] + 1, h - 1)])
    edge = (boxes[:, 0] == 0) | (boxes[:, 1] == 0) | (boxes[:, 2] == w - 1) | (
        boxes[:, 3] == h - 1)
    extent = grown[:, 2:] - grown[:, :2]
    side = extent.max(axis=1) + 1
    meeting = aside | boxes_that_meet(grown) | (side > min(MAX_WINDOW, h, w))
    cut = ~meeting & (found.blobs > 0)
    size = int(side[cut].max()) if cut.any() else 0
    corner = np.minimum(np.maximum(grown[:, :2] - (size - 1 - extent) // 2, 0),
                        [w - size, h - size])
    alone = np.flatnonzero(~meeting & has_one)
    cells = max(n_pixels // 8, 1 << 12)
    if len(alone) and len(alone) * (size + MARGIN) ** 2 > cells:
        sides = np.sort(side[alone])
        fits = np.arange(1, len(sides) + 1) * (sides + MARGIN) ** 2 <= cells
        if not fits.any():
            alone = alone[:0]
        else:
            size = int(sides[np.flatnonzero(fits)[-1]])
            alone = alone[side[alone] <= size]
            corner[alone] = np.minimum(np.maximum(
                grown[alone, :2] - (size - 1 - extent[alone]) // 2, 0), [w - size, h - size])
    return alone, size, grown, corner, edge, contained, one


def _frame(rng, h, w, kind):
    image = rng.normal(28 if kind == "lit" else 20, 4, (h, w))  # lit: noise above the level
    if kind == "lit":  # a tall region above the level and no comparator pixel (a halo)
        image[h // 8:h - h // 8, w // 3:w // 3 + 5] = 60
    n = {"sparse": 6, "crowded": 400, "large": 12, "lit": 30}[kind]
    for _ in range(n):
        cx, cy = rng.uniform(-3, w + 3), rng.uniform(-3, h + 3)
        r = rng.uniform(0.6, 2.0) if kind in ("crowded", "lit") else rng.uniform(1.5, 30.0)
        reach = r + rng.uniform(0, 8)
        x0, x1 = max(int(cx - reach), 0), min(int(cx + reach) + 2, w)
        y0, y1 = max(int(cy - reach), 0), min(int(cy + reach) + 2, h)
        if x0 >= x1 or y0 >= y1:
            continue
        yy, xx = np.mgrid[y0:y1, x0:x1]
        d2 = (xx - cx) ** 2 + (yy - cy) ** 2
        patch = image[y0:y1, x0:x1]  # a view: drawn in place
        patch[d2 <= reach * reach] = np.maximum(patch[d2 <= reach * reach], rng.uniform(40, 90))
        patch[d2 <= r * r] = rng.uniform(120, 255)
    return np.clip(image, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("kind", ["sparse", "crowded", "large", "lit"])
@pytest.mark.parametrize("shape", [(240, 320), (61, 97), (480, 640)])
def test_the_compiled_plan_is_the_array_codes(kind, shape):
    from core.detect.kernels import plan, scan

    rng = np.random.default_rng(hash((kind, shape)) % 2 ** 32)
    for trial in range(6):
        image = _frame(rng, *shape, kind)
        found = scan.find_components(image, 100.0, 35.0)
        assert found is not None
        max_area, max_extent = [(None, None), (300, 40), (5000, 200)][trial % 3]
        big = oversized(found.blob_areas, found.blob_boxes, max_area, max_extent)
        got = plan.plan_cut(found, shape, big, reach=REACH, max_window=MAX_WINDOW,
                            margin=MARGIN, n_pixels=image.size)
        want = _array_plan(found, shape, big, image.size)
        alone = want[0]
        np.testing.assert_array_equal(got[0], alone)
        assert got[1] == want[1]
        np.testing.assert_array_equal(got[2], want[2])
        np.testing.assert_array_equal(got[3][alone], want[3][alone])
        np.testing.assert_array_equal(got[4], want[4])
        np.testing.assert_array_equal(got[5], want[5])
        np.testing.assert_array_equal(got[6], want[6])
        if len(alone):  # each cut square holds its grown box and lies inside the image
            c, g, size = got[3][alone], got[2][alone], got[1]
            assert (c >= 0).all() and (c + size <= [shape[1], shape[0]]).all()
            assert (c <= g[:, :2]).all() and (g[:, 2:] < c + size).all()


def test_the_plan_shrinks_the_side_under_the_window_budget():
    """A crowded frame beside a few large markers: the window budget cuts the small ones
    and sends the large ones to crops (the branch the adversarial speckles frame takes)."""
    from core.detect.kernels import plan, scan

    rng = np.random.default_rng(5)
    image = _frame(rng, 240, 320, "crowded")
    yy, xx = np.mgrid[:240, :320]
    for cx, cy in [(40.3, 50.2), (250.6, 180.1)]:
        image[(xx - cx) ** 2 + (yy - cy) ** 2 <= 64] = 250
    found = scan.find_components(image, 100.0, 35.0)
    big = np.zeros(len(found.blob_boxes), bool)
    alone, size, grown, *_ = plan.plan_cut(found, image.shape, big, reach=REACH,
                                           max_window=MAX_WINDOW, margin=MARGIN,
                                           n_pixels=image.size)
    side = (grown[:, 2:] - grown[:, :2]).max(axis=1) + 1
    assert 0 < len(alone) < len(found.boxes)
    assert side[alone].max() <= size < side.max()
    assert len(alone) * (size + MARGIN) ** 2 <= max(image.size // 8, 1 << 12)
