"""Stage-by-stage cost of ``detect_markers`` on the issue-2 frame, beside the OpenCV baseline.

The frame and the baseline are those of :mod:`bench_detect` (1280 × 1024, 8-bit, 50 markers
of radius 4 px, 1 % read noise; OpenCV threshold + findContours + grey moments per
contour). Every figure is the median over ``REPEAT`` interleaved rounds (one call of each
stage per round, so a load change on the shared machine affects all alike) in
microseconds, with its ratio to the baseline's time in the same run.

Stages are cumulative where they build on each other (``extract + pixels`` includes the
extraction) so the differences show what each step adds; ``... alone`` rows time one step
on inputs prepared beforehand (for the estimators: a context whose pixels are cached).
"""

from __future__ import annotations

import sys

import cv2
import numpy as np
from bench_detect import make_frames, opencv_baseline, time_ms

from core.blobs import component_boxes, extract_blobs
from core.centres import BlobContext, _resolve, detect_markers
from core.image import as_grey

REPEAT = 200
METHODS = ("centroid", "weighted", "interpolated")


def _levels(data):
    """The default threshold and selection level of :func:`detect_markers`."""
    hi = float(np.maximum.reduce(data.ravel()))
    lo = float(np.minimum.reduce(data[::4], axis=0)[::4].min())
    threshold = 0.5 * hi
    return threshold, lo + 0.25 * (threshold - lo)


def stages(frame) -> dict:
    """Name → zero-argument callable of each stage on ``frame``."""
    threshold, level = _levels(frame)
    grey = as_grey(frame)

    def contours():  # the pixel-rate stages of extract_blobs (row pairs, as there)
        pairs = cv2.max(frame[0::2], frame[1::2])
        return component_boxes(cv2.threshold(pairs, level, 1, cv2.THRESH_BINARY)[1])

    def extract():
        return extract_blobs(frame, threshold=threshold, level=level)

    def context(method):
        binary = method == "centroid"
        blobs = extract_blobs(frame, threshold=threshold, level=threshold if binary else level,
                              mode="above" if binary else "neighbours")
        return BlobContext(grey, blobs, threshold, level)

    def prepared(method):  # the form the estimator reads, built beforehand
        ctx = context(method)
        _ = ctx.segments if method == "centroid" else ctx.pixels()
        return ctx

    out = {
        "opencv baseline": lambda: opencv_baseline(frame),
        "as_grey + default levels": lambda: (as_grey(frame), _levels(frame)),
        "row pairs + threshold + findContours + boxes": contours,
        "extract (one pass)": extract,
        "extract + pixels (CSR)": lambda: extract().pixels,
        "extract + windows": lambda: extract().windows,
        "extract + segments": lambda: extract().segments,
        "extract + areas + border": lambda: (lambda b: (b.areas(), b.touches_border()))(extract()),
    }
    for m in METHODS:
        ctx = prepared(m)
        estimate = _resolve(m)
        out[f"{m} estimator alone"] = lambda e=estimate, c=ctx: e(c)
    for m in METHODS:
        out[f"detect_markers {m}"] = lambda m=m: detect_markers(frame, method=m)
    return out


def main(repeat=REPEAT) -> list[dict]:
    frame = make_frames(1)[0][0]
    timing = time_ms(stages(frame), repeat)
    base = timing.pop("opencv baseline")
    rows = [dict(stage="pipeline", figure="opencv baseline", value=1e3 * base, baseline=None,
                 ratio=None, unit="us/frame")]
    for name, ms in timing.items():
        rows.append(dict(stage="pipeline", figure=name, value=1e3 * ms, baseline=1e3 * base,
                         ratio=ms / base, unit="us (baseline: opencv)"))
    return rows


if __name__ == "__main__":
    from run_all import format_table

    print(format_table(main(int(sys.argv[1]) if len(sys.argv) > 1 else REPEAT)))
