"""Marker centres on the real IR camera frames of ``../shared/data/images``, beside an
independent reference: the worst distance of each estimator's LED centres from OpenCV's.

The reference is the test's (:func:`tests.test_real_frames.opencv_reference`): the
components of the frame thresholded at the same level (``cv2.connectedComponentsWithStats``),
each grown by 2 px, weighted by its grey values less the median of a ring of its own
surroundings. For each frame and threshold (60 and 100 counts, as in issue 16, and the
default, half the frame's maximum) and each estimator the figure is the largest distance
(px) from a reference LED to the nearest centre found, beside the 0.2 px the grey
estimators must meet (a budget, not a measured baseline; the binary ones are not held to
it). The frames are real data: without ``../shared/data`` the module prints nothing.

Run: ``.venv/bin/python benchmarks/bench_real_frames.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from test_real_frames import FRAMES, THRESHOLDS, opencv_reference  # noqa: E402

from core.detect.estimators.registry import estimator_names  # noqa: E402
from core.detect.processor import detect_markers  # noqa: E402

IMAGES = ROOT.parent / "shared" / "data" / "images"
#: what the grey estimators must meet on these frames (issue 16), px
REQUIRED = 0.2


def main(methods=None) -> list[dict]:
    rows = []
    if not IMAGES.is_dir():
        print(f"bench_real_frames: {IMAGES} is absent: no real frames to measure",
              file=sys.stderr)
        return rows
    for name in FRAMES:
        image = cv2.imread(str(IMAGES / name), cv2.IMREAD_UNCHANGED)
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        for threshold in THRESHOLDS:
            level = 0.5 * float(grey.max()) if threshold is None else threshold
            reference, _ = opencv_reference(grey, level)
            for method in methods or estimator_names():
                found = detect_markers(image, threshold=level, method=method)
                gap = np.sqrt(((found.xy[:, None] - reference[None]) ** 2).sum(-1)).min(0)
                rows.append(dict(stage="real frames",
                                 figure=f"{Path(name).stem} at {level:g}: {method} worst px",
                                 value=float(gap.max()), baseline=REQUIRED,
                                 ratio=float(gap.max()) / REQUIRED, unit="px (baseline: 0.2 px)"))
    return rows


if __name__ == "__main__":
    from run_all import format_table

    print(format_table(main(sys.argv[1:] or None)))
