"""Marker detection on frames a camera node meets by accident: cost beside one OpenCV pass.

A camera that looks at a window, a lamp or a lit floor, or runs with a wrong exposure,
must neither die nor stall. Each frame below (1600 × 1200 unless named otherwise, the
size of the real uEye frames of ``../shared/data/images``) goes through
:func:`core.detect.detect_markers` with every centre estimator; the figures are

- milliseconds per frame (median of interleaved rounds after a warm-up: as many as fit in
  about :data:`SECONDS` a figure, from :data:`MIN_ROUNDS` to :data:`MAX_ROUNDS`),
  beside one ``cv2.connectedComponentsWithStats`` pass over the same frame thresholded at
  the same level (grey conversion included for colour frames), OpenCV on one thread
  (``cv2.setNumThreads(1)``), and the ratio (the requirement: at most 3), the median of
  each round's ratio: a shared machine's slow spells slow both runs of a round, so the
  paired ratio varies less than the ratio of the medians;
- peak extra memory (``tracemalloc``: numpy's and Python's allocations, OpenCV's
  scratch buffers excepted) beside the frame's bytes, and the ratio (at most 4).

- the time on the frame tiled 2 × 2 (four times the pixels) beside four times the time on
  the frame: the cost is linear in the pixels when the ratio is about 1;
- with ``--rss``, the peak resident memory a process adds while it processes the frame a
  second time (the first run loads the code; then the freed heap is handed back with
  glibc's ``malloc_trim`` and the high-water mark reset through ``/proc/self/clear_refs``;
  ``VmHWM`` after, ``VmRSS`` before; Linux only), beside the frame: the pages really
  touched (a buffer allocated but not written costs none, where tracemalloc counts it
  whole) and what tracemalloc does not trace (OpenCV's buffers, the allocator's own).

The frames are :mod:`core.synth.adversarial`'s (``markers`` is the reference scene); with
``--size=WxH`` each is cut to its centre ``W × H`` pixels (the same content at the same
density on a smaller frame: a VGA camera's, say), where every pixel costs the same but a
frame's fixed costs and each blob's weigh more against one OpenCV pass.

Run: ``.venv/bin/python benchmarks/bench_adversarial.py [estimator ...] [--frames=a,b]
[--size=WxH] [--rss]``.
"""

from __future__ import annotations

import sys
import time
import tracemalloc

import cv2
import numpy as np

from core.detect.estimators.registry import estimator_names
from core.detect.image import as_grey
from core.detect.processor import detect_markers
from core.synth.adversarial import frames

#: Seconds of rounds each time figure takes, about; and the fewest and most rounds.
SECONDS, MIN_ROUNDS, MAX_ROUNDS = 0.6, 3, 400


def opencv_pass(image, threshold):
    """One ``connectedComponentsWithStats`` pass over the frame thresholded at ``threshold``
    (grey conversion first for colour frames)."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    binary = cv2.compare(image, threshold, cv2.CMP_GT)
    return cv2.connectedComponentsWithStats(binary, connectivity=8, ltype=cv2.CV_32S)


def peak_memory(f) -> int:
    """Peak bytes allocated (tracemalloc) while ``f()`` runs."""
    tracemalloc.start()
    tracemalloc.reset_peak()
    base = tracemalloc.get_traced_memory()[0]
    f()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak - base


def _round_times(funcs, repeat):
    """Seconds of each of ``funcs`` in ``repeat`` interleaved rounds after a warm-up:
    ``{name: (repeat,) array}``."""
    for f in funcs.values():
        f()
    times = {k: [] for k in funcs}
    for _ in range(repeat):
        for k, f in funcs.items():
            t0 = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t0)
    return {k: np.array(v) for k, v in times.items()}


def _median_ms(funcs, repeat):
    return {k: 1e3 * float(np.median(v)) for k, v in _round_times(funcs, repeat).items()}


def centre_cut(image, size):
    """The centre ``(W, H)`` = ``size`` pixels of ``image`` (all of it where ``size`` is None
    or not smaller)."""
    if size is None:
        return image
    w, h = size
    y0 = max((image.shape[0] - h) // 2, 0)
    x0 = max((image.shape[1] - w) // 2, 0)
    return np.ascontiguousarray(image[y0:y0 + h, x0:x0 + w])


def _frames(names, size):
    """Name → (image, threshold) of the adversarial frames, cut to ``size``."""
    return {name: (centre_cut(f.image, size), f.threshold) for name, f in frames(names).items()}


def _rounds(seconds_each: float) -> int:
    """Rounds that take about :data:`SECONDS` where one takes ``seconds_each``."""
    return int(np.clip(SECONDS / max(seconds_each, 1e-6), MIN_ROUNDS, MAX_ROUNDS))


def main(methods=None, names=None, size=None) -> list[dict]:
    cv2.setNumThreads(1)
    methods = estimator_names() if methods is None else list(methods)
    rows = []
    for name, (image, threshold) in _frames(names, size).items():
        if size is not None:
            name = f"{name} {image.shape[1]}x{image.shape[0]}"
        grey = as_grey(image, channel_order="bgr").data if image.ndim == 3 else image
        rows.append(dict(stage="adversarial", figure=f"{name}: pixels above threshold",
                         value=int(np.count_nonzero(grey > threshold)), baseline=grey.size,
                         ratio=np.count_nonzero(grey > threshold) / grey.size,
                         unit="px (baseline: frame)"))
        tiled = np.tile(image, (2, 2, 1) if image.ndim == 3 else (2, 2))
        for m in methods:
            def run(m=m, image=image, threshold=threshold):
                return detect_markers(image, threshold=threshold, method=m)

            def run_tiled(m=m, image=tiled, threshold=threshold):
                return detect_markers(image, threshold=threshold, method=m)

            def baseline(image=image, threshold=threshold):
                return opencv_pass(image, threshold)

            start = time.perf_counter()
            run()
            rounds = _rounds(time.perf_counter() - start)
            paired = _round_times({"cv": baseline, m: run}, rounds)
            t = {k: 1e3 * float(np.median(v)) for k, v in paired.items()}
            t4 = _median_ms({m: run_tiled}, max(MIN_ROUNDS, rounds // 4))[m]
            found = run()
            mem = peak_memory(run)
            rows.append(dict(stage="adversarial", figure=f"{name}: {m} ms ({len(found)} found)",
                             value=t[m], baseline=t["cv"],
                             ratio=float(np.median(paired[m] / paired["cv"])),
                             unit="ms (baseline: one CC pass, 1 thread)"))
            rows.append(dict(stage="adversarial", figure=f"{name}: {m} peak memory",
                             value=mem / 1e6, baseline=image.nbytes / 1e6,
                             ratio=mem / image.nbytes, unit="MB (baseline: the frame)"))
            rows.append(dict(stage="adversarial", figure=f"{name}: {m} tiled 2 x 2",
                             value=t4, baseline=4 * t[m], ratio=t4 / (4 * t[m]),
                             unit="ms (baseline: 4 x the frame's)"))
    return rows


_RSS_CHILD = """
import ctypes, gc, sys, numpy as np
from core.detect.processor import detect_markers
def status(key):
    for line in open('/proc/self/status'):
        if line.startswith(key):
            return int(line.split()[1]) * 1024
image = np.load(sys.argv[1]); threshold = float(sys.argv[2]); method = sys.argv[3]
detect_markers(image, threshold=threshold, method=method)  # code and caches loaded
gc.collect()
ctypes.CDLL('libc.so.6').malloc_trim(0)  # the freed heap back to the system
with open('/proc/self/clear_refs', 'w') as f:
    f.write('5')
before = status('VmRSS')
detect_markers(image, threshold=threshold, method=method)
print(status('VmHWM') - before)
"""


def resident_rows(methods=None, names=None, size=None) -> list[dict]:
    """Peak resident memory added by :func:`detect_markers` in a fresh process, per frame
    and estimator (the ``--rss`` figures of the module docstring)."""
    import subprocess
    import tempfile
    from pathlib import Path

    methods = estimator_names() if methods is None else list(methods)
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for name, (image, threshold) in _frames(names, size).items():
            path = Path(folder) / "frame.npy"
            np.save(path, image)
            for m in methods:
                out = subprocess.run([sys.executable, "-c", _RSS_CHILD, str(path),
                                      str(threshold), m], capture_output=True, text=True,
                                     check=True, cwd=Path(__file__).resolve().parents[1])
                extra = int(out.stdout.split()[-1])
                rows.append(dict(stage="adversarial", figure=f"{name}: {m} peak resident",
                                 value=extra / 1e6, baseline=image.nbytes / 1e6,
                                 ratio=extra / image.nbytes, unit="MB (baseline: the frame)"))
    return rows


if __name__ == "__main__":
    from run_all import format_table

    chosen = None
    cut = None
    args = []
    for a in sys.argv[1:]:
        if a.startswith("--frames="):
            chosen = a.split("=", 1)[1].split(",")
        elif a.startswith("--size="):
            try:
                cut = tuple(int(v) for v in a.split("=", 1)[1].lower().split("x"))
            except ValueError:
                cut = ()
            if len(cut) != 2 or min(cut) < 1:
                sys.exit(f"--size takes WIDTHxHEIGHT in pixels, e.g. --size=640x480; got {a}")
        elif a != "--rss":
            args.append(a)
    if "--rss" in sys.argv[1:]:
        print(format_table(resident_rows(args or None, chosen, cut)))
    else:
        print(format_table(main(args or None, chosen, size=cut)))
