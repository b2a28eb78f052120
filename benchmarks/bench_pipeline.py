"""Stage-by-stage cost of ``detect_markers`` on the issue-2 frame, beside the OpenCV baseline.

The frame and the baseline are those of :mod:`bench_detect` (1280 × 1024, 8-bit, 50 markers
of radius 4 px, 1 % read noise; OpenCV threshold + findContours + grey moments per
contour). Every figure is the median over ``REPEAT`` interleaved rounds (one call of each
stage per round, so a load change on the shared machine affects all alike) in
microseconds, with its ratio to the baseline's time in the same run.

Stages are cumulative where they build on each other (``extract + windows`` includes the
extraction) so the differences show what each step adds; ``... alone`` rows time one step
on inputs prepared beforehand (for the estimators: a context whose segments, windows and
pixels are built already). ``detect_markers`` runs with its defaults (threshold half the
maximum), as the issue states the requirement.
"""

from __future__ import annotations

import sys

import cv2
import numpy as np
from bench_detect import NOISE, RADIUS, make_frames, opencv_baseline, time_ms

from core.demo.fig3 import PLATEAU
from core.detect.blobs import extract_blobs
from core.detect.components import component_boxes, row_pair_max
from core.detect.estimators.registry import resolve_estimator
from core.detect.image import as_grey
from core.detect.kernels import scan as compiled_scan
from core.detect.processor import BlobContext, detect_markers
from core.synth.disks import render_disks

REPEAT = 200
METHODS = ("centroid", "weighted", "interpolated")


def _levels(data):
    """The default threshold and selection level of :func:`detect_markers` (as there: the
    maximum from the row-pair maxima, a sparse sample's minimum)."""
    pairs = row_pair_max(data)
    hi = float(np.maximum.reduce(pairs.ravel()))
    lo = float(np.minimum.reduce(data[::4], axis=0)[::4].min())
    threshold = 0.5 * hi
    return pairs, threshold, lo + 0.25 * (threshold - lo)


def stages(frame, truth) -> dict:
    """Name → zero-argument callable of each stage on ``frame`` (true centres ``truth``)."""
    pairs, threshold, level = _levels(frame)
    grey = as_grey(frame)

    def contours():  # the pixel-rate stages of extract_blobs without numba, on row pairs
        return component_boxes(cv2.threshold(pairs, level, 1, cv2.THRESH_BINARY)[1])

    def scan():  # the pixel-rate stage of extract_blobs: the compiled scan
        return compiled_scan.find_components(frame, threshold, level)

    def extract():
        return extract_blobs(frame, threshold=threshold, level=level, row_pairs=pairs)

    def prepared(method):  # a context with the forms the estimator reads built already
        binary = method == "centroid"
        blobs = extract_blobs(frame, threshold=threshold, level=threshold if binary else level,
                              mode="above" if binary else "neighbours")
        ctx = BlobContext(grey, blobs, threshold, level)
        _ = (ctx.segments, ctx.windows(), ctx.pixels())
        return ctx

    out = {
        "opencv baseline": lambda: opencv_baseline(frame),
        "as_grey + default levels": lambda: (as_grey(frame), _levels(frame)),
        "compiled scan: runs, components, boxes": scan,
        "threshold + findContours + boxes (row pairs; no numba)": contours,
        "extract (one pass)": extract,
        "extract + windows (masks, background)": lambda: extract().windows,
        "extract + windows + pixels (CSR)": lambda: (lambda b: (b.windows, b.pixels))(extract()),
        "extract + segments": lambda: extract().segments,
        "extract + areas + border": lambda: (lambda b: (b.areas(), b.touches_border()))(extract()),
    }
    for m in METHODS:
        estimate, ctx = resolve_estimator(m), prepared(m)
        out[f"{m} estimator alone"] = lambda e=estimate, c=ctx: e(c)
    for m in METHODS:
        out[f"detect_markers {m}"] = lambda m=m: detect_markers(frame, method=m)
    for n in (1, 20):
        paired = with_touching_pairs(frame, truth, n)
        for m in METHODS[1:]:
            out[f"detect_markers {m}, + {n} touching pair(s) (crops)"] = (
                lambda m=m, image=paired: detect_markers(image, method=m))
    return out


def with_touching_pairs(frame, truth, n=1):
    """``frame`` plus ``n`` pairs of markers 9.3 px apart (each one component above the
    selection level, two comparator blobs), away from the others: those take the general
    path on crops."""
    h, w = frame.shape
    rng = np.random.default_rng(7)
    taken = list(truth)
    pairs = []
    while len(pairs) < 2 * n:
        x, y = rng.uniform(20, w - 30), rng.uniform(20, h - 20)
        if np.min(np.hypot(*(np.array(taken) - (x, y)).T)) > 30:
            pairs += [(x, y), (x + 9.3, y + 1.0)]
            taken.append((x, y))
    drawn = render_disks(frame.shape, pairs, RADIUS, plateau=PLATEAU, bits=8, noise=NOISE,
                         rng=rng)
    return np.maximum(frame, drawn)


def main(repeat=REPEAT) -> list[dict]:
    frames, truths = make_frames(1)
    timing = time_ms(stages(frames[0], truths[0]), repeat)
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
