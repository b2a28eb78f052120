"""``primas demo``: the marker processor on a generated camera image, beside the truth.

Until the end-to-end demo exists this renders a 1280 × 1024 8-bit test image (40 markers
of radius 2–6 px, 1 % read noise, exact pixel-area integration), writes it to
``DIR/demo.png`` with the true centres in ``DIR/truth.csv``, runs a few centre estimators on
it, and prints their centres beside the truth, their RMS error and the time per frame.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..errors import InputError

NAME = "demo"
HELP = "run the marker processor on a generated test image and compare it with the truth"

DEFAULT_METHODS = ("centroid", "bewri", "weighted", "interpolated", "model")
SHAPE = (1024, 1280)


def add_arguments(parser) -> None:
    parser.add_argument("--out", default="out/demo", metavar="DIR",
                        help="folder for demo.png and truth.csv (default out/demo)")
    parser.add_argument("--methods", default=",".join(DEFAULT_METHODS),
                        help=f"comma-separated estimators (default {','.join(DEFAULT_METHODS)})")
    parser.add_argument("--markers", type=int, default=40, help="number of markers (default 40)")
    parser.add_argument("--noise", type=float, default=0.01,
                        help="read noise, fraction of full scale (default 0.01)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--repeat", type=int, default=3,
                        help="runs per estimator for the time per frame (median; default 3)")


def run(args) -> int:
    import cv2

    from ..centres import ESTIMATORS, detect_markers
    from ..fig3 import PLATEAU, match_centres, rms_errors, scatter_disks
    from ..synth.disks import render_disks

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = [m for m in methods if m not in ESTIMATORS]
    if unknown or not methods:
        raise InputError(f"unknown method(s) {unknown}; choose from {', '.join(ESTIMATORS)}")
    if not 1 <= args.markers <= 2000 or args.repeat < 1 or args.noise < 0:
        raise InputError("--markers must be 1 to 2000, --repeat at least 1, --noise >= 0")
    rng = np.random.default_rng(args.seed)
    radii = rng.uniform(2.0, 6.0, args.markers)
    truth = scatter_disks(SHAPE, args.markers, radii, rng=rng, gap=6.0)
    image = render_disks(SHAPE, truth, radii, plateau=PLATEAU, bits=8, noise=args.noise, rng=rng)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out / "demo.png"), image):
        raise InputError(f"could not write {out / 'demo.png'}")
    np.savetxt(out / "truth.csv", np.column_stack([truth, radii]), delimiter=",",
               header="x,y,radius", comments="", fmt="%.6f")
    threshold = 0.5 * PLATEAU * 255
    print(f"test image {out / 'demo.png'}: {SHAPE[1]}x{SHAPE[0]} 8-bit, {args.markers} markers "
          f"of radius 2-6 px, plateau {PLATEAU:g}, noise {args.noise:g} of full scale, "
          f"threshold {threshold:g} counts")
    results = {}
    for m in methods:
        detect_markers(image, threshold=threshold, method=m)  # warm-up (imports, caches)
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            found = detect_markers(image, threshold=threshold, method=m)
            times.append(time.perf_counter() - t0)
        results[m] = (found, 1e3 * float(np.median(times)))
    _print_centres(truth, radii, methods, results, match_centres)
    print()
    print(f"{'method':<18} {'found':>7} {'rms x px':>9} {'rms y px':>9} {'ms/frame':>9}")
    for m in methods:
        found, ms = results[m]
        s = rms_errors(found.xy, truth)
        print(f"{m:<18} {s['n']:>3}/{len(truth):<3} {s['rms_x']:>9.4f} {s['rms_y']:>9.4f} {ms:>9.2f}")
    return 0


def _print_centres(truth, radii, methods, results, match_centres):
    head = f"{'true x':>9} {'true y':>9} {'r':>4}"
    for m in methods:
        head += f" | {m[:17]:>17}"
    print(head)
    picks = {m: match_centres(results[m][0].xy, truth) for m in methods}
    for k in np.lexsort((truth[:, 0], truth[:, 1])):
        line = f"{truth[k, 0]:9.3f} {truth[k, 1]:9.3f} {radii[k]:4.1f}"
        for m in methods:
            i = picks[m][k]
            xy = results[m][0].xy
            line += " | " + (f"{xy[i, 0]:8.3f} {xy[i, 1]:8.3f}" if i >= 0 else f"{'missed':>17}")
        print(line)
