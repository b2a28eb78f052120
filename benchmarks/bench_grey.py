"""Speed of the grey-scale centre estimators against an OpenCV baseline.

One 1280 × 1024 8-bit frame with 50 markers of radius 4 px and read noise of 1 % of full
scale (issue 2). Each estimator runs through ``detect_markers``; the baseline is
``cv2.threshold`` + ``cv2.findContours`` + ``cv2.moments`` of the grey ROI of each
contour's bounding rectangle. Prints milliseconds per frame (median of repeats), the ratio
to the baseline and the RMS centre error of each against the true centres.

    .venv/bin/python benchmarks/bench_grey.py [--repeats N] [--profile METHOD]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.centres import detect_markers  # noqa: E402
from core.synth.disks import render_disks  # noqa: E402

METHODS = ("weighted", "weighted-boundary", "interpolated", "interpolated-rows")
SHAPE = (1024, 1280)
THRESHOLD = 0.4 * 255


def make_frame(seed=7, n=50, radius=4.0):
    rng = np.random.default_rng(seed)
    # markers on a jittered grid so that none touch
    gx, gy = np.meshgrid(np.linspace(60, 1220, 10), np.linspace(80, 940, 5))
    centres = np.column_stack([gx.ravel(), gy.ravel()])[:n] + rng.uniform(-20, 20, (n, 2))
    img = render_disks(SHAPE, centres, radius, bits=8, noise=0.01, rng=rng)
    return img, centres


def baseline(img):
    _, binary = cv2.threshold(img, THRESHOLD, 255, cv2.THRESH_BINARY)
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = np.empty((len(contours), 2))
    for i, c in enumerate(contours):
        x, y, w, h = cv2.boundingRect(c)
        m = cv2.moments(img[y:y + h, x:x + w])
        out[i] = (x + m["m10"] / m["m00"], y + m["m01"] / m["m00"])
    return out


def time_it(fn, repeats):
    fn()  # warm up (imports, caches)
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(t))


def rms_error(xy, truth):
    d = np.linalg.norm(xy[:, None, :] - truth[None, :, :], axis=2)
    err = xy - truth[np.argmin(d, axis=1)]
    return np.sqrt(np.mean(err**2, axis=0)).max()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--profile", metavar="METHOD", help="cProfile one estimator")
    args = ap.parse_args(argv)
    img, truth = make_frame()
    if args.profile:
        prof = cProfile.Profile()
        prof.enable()
        for _ in range(args.repeats):
            detect_markers(img, threshold=THRESHOLD, method=args.profile)
        prof.disable()
        pstats.Stats(prof).sort_stats("tottime").print_stats(25)
        return 0
    t_base = time_it(lambda: baseline(img), args.repeats)
    print(f"{'method':<20}{'ms/frame':>10}{'ratio':>8}{'RMS px':>9}")
    print(f"{'opencv baseline':<20}{t_base:>10.3f}{1.0:>8.2f}{rms_error(baseline(img), truth):>9.4f}")
    for method in METHODS:
        t = time_it(lambda m=method: detect_markers(img, threshold=THRESHOLD, method=m),
                    args.repeats)
        xy = detect_markers(img, threshold=THRESHOLD, method=method).xy
        print(f"{method:<20}{t:>10.3f}{t / t_base:>8.2f}{rms_error(xy, truth):>9.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
