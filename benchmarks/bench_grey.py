"""Speed of the grey-scale centre estimators against an OpenCV baseline.

One 1280 × 1024 8-bit frame with 50 markers of radius 4 px and read noise of 1 % of full
scale (issue 2). Each estimator runs through ``detect_markers``; the baseline is
``cv2.threshold`` + ``cv2.findContours`` + ``cv2.moments`` of the grey ROI of each
contour's bounding rectangle. Prints milliseconds per frame (minimum and median over rounds), the
ratio to the baseline and the per-axis RMS centre error of each against the true centres
(``centroid``, the framework's 1-bit path, shows the cost of the shared stages).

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


def time_all(fns, repeats):
    """Milliseconds per call of each function: (min, median) over ``repeats`` rounds.

    The functions take turns in every round, so load from other processes on the machine
    hits them alike; the minimum is the least disturbed figure.
    """
    for fn in fns.values():
        fn()  # warm up (imports, caches)
    times = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    return {k: (1e3 * min(v), 1e3 * float(np.median(v))) for k, v in times.items()}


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
    fns = {"opencv baseline": lambda: baseline(img)}
    for method in ("centroid", *METHODS):
        fns[method] = lambda m=method: detect_markers(img, threshold=THRESHOLD, method=m)
    times = time_all(fns, args.repeats)
    base_min, base_med = times["opencv baseline"]
    print(f"{img.shape[1]}x{img.shape[0]} 8-bit, {len(truth)} markers of radius 4 px, 1 % noise; "
          f"{args.repeats} rounds")
    print(f"{'method':<18}{'min ms':>8}{'ratio':>7}{'median ms':>11}{'ratio':>7}{'RMS px':>9}")
    for name, (t_min, t_med) in times.items():
        xy = baseline(img) if name == "opencv baseline" else detect_markers(
            img, threshold=THRESHOLD, method=name).xy
        print(f"{name:<18}{t_min:>8.3f}{t_min / base_min:>7.2f}{t_med:>11.3f}"
              f"{t_med / base_med:>7.2f}{rms_error(xy, truth):>9.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
