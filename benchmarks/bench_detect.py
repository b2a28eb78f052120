"""Marker detection speed and accuracy: every centre estimator beside an OpenCV baseline.

The frame (issue 2): 1280 × 1024, 8-bit, 50 markers of radius 4 px (exact pixel-area
disks, plateau 0.8 of full scale on a zero background), read noise 1 % of full scale,
threshold half the plateau (102 counts). Baseline, measured in the same run: OpenCV
``threshold`` + ``findContours`` (external, simple chain) + grey ``moments`` of each
contour's bounding-rectangle ROI — the usual "find blobs with OpenCV" code.

Figures: milliseconds per frame of ``detect_markers`` (median over all calls of ``REPEAT``
rounds after warm-up, each method in rounds of its own interleaved with the baseline, whose
time in those rounds is its baseline; in a round each processes the ``FRAMES`` different
frames one after the other, as a camera node does: new image data every call, the same code),
the RMS per-axis error against the truth over the ``FRAMES`` frames, and the absolute budget:
6 cameras at 100 Hz on one core leave 1.6 ms per frame. ``--same-frame`` processes one frame
over and over instead (its image stays in the cache); ``--threads=1`` turns OpenCV's thread
pool off for the baseline and the estimators alike (one core each, as a camera node would
run).

Packing (the node's output, :mod:`core.live.packing`): the data rate of 30 markers at 100 Hz
beside the paper's 30 markers × 4 bytes × 100 Hz = 12 kB/s, and the time to pack and to
unpack (validate) one frame of the bench's 50 markers beside the fastest estimator's time.
"""

from __future__ import annotations

import sys
import time

import cv2
import numpy as np

from core.demo.fig3 import PLATEAU, rms_errors, scatter_disks
from core.detect.estimators.registry import ESTIMATORS
from core.detect.processor import detect_markers
from core.live.packing import data_rate, pack_markers, unpack_frame
from core.synth.disks import render_disks

SHAPE = (1024, 1280)
N_MARKERS = 50
RADIUS = 4.0
NOISE = 0.01
THRESHOLD = 0.5 * PLATEAU * 255
FRAMES = 4
REPEAT = 25
WARMUP = 3
BUDGET_MS = 1000.0 / (6 * 100)  # 6 cameras × 100 Hz on one core
SLOW = ("bewri", "ring", "model")  # per-blob Python loops: fewer rounds


def make_frames(n=FRAMES, seed=2026):
    """``n`` test frames and their true centres."""
    rng = np.random.default_rng(seed)
    frames, truths = [], []
    for _ in range(n):
        truth = scatter_disks(SHAPE, N_MARKERS, RADIUS, rng=rng, gap=4.0)
        frames.append(render_disks(SHAPE, truth, RADIUS, plateau=PLATEAU, bits=8, noise=NOISE, rng=rng))
        truths.append(truth)
    return frames, truths


def opencv_baseline(image, threshold=THRESHOLD):
    """OpenCV threshold + findContours + grey moments per contour (bounding-rect ROI).

    Returns
    -------
    (N, 2) float64
        Centres in the pixel-centre convention (moments use column/row indices).
    """
    _, binary = cv2.threshold(image, threshold, 255, cv2.THRESH_BINARY)
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = np.empty((len(contours), 2))
    for i, c in enumerate(contours):
        x, y, w, h = cv2.boundingRect(c)
        m = cv2.moments(image[y:y + h, x:x + w])
        out[i] = (x + m["m10"] / m["m00"], y + m["m01"] / m["m00"])
    return out


def time_ms(funcs: dict, repeat=REPEAT, warmup=WARMUP, inputs=None) -> dict:
    """Median wall time of each ``funcs[name]()`` in milliseconds.

    The functions are timed in interleaved rounds, so a load change on the shared machine
    affects all of them alike and the ratios stay fair. In a round each function is called
    once per input (``f(x)`` for each of ``inputs`` in turn, or ``f()`` once): consecutive
    calls on new data, as a camera node makes them. The median is over all calls.
    """
    args = [()] if inputs is None else [(x,) for x in inputs]
    for _ in range(warmup):
        for f in funcs.values():
            for arg in args:
                f(*arg)
    times = {name: [] for name in funcs}
    for _ in range(repeat):
        for name, f in funcs.items():
            for arg in args:  # consecutive frames, as a camera node processes them
                t0 = time.perf_counter()
                f(*arg)
                times[name].append(time.perf_counter() - t0)
    return {name: 1e3 * float(np.median(t)) for name, t in times.items()}


def _pooled_rms(found_per_frame, truths):
    errors, missed = [], 0
    for found, truth in zip(found_per_frame, truths, strict=True):
        s = rms_errors(found, truth)
        errors.append(s["errors"])
        missed += s["missed"]
    err = np.vstack(errors)
    return float(np.sqrt(np.mean(err**2))), missed


def main(methods=None, repeat=REPEAT, same_frame=False) -> list[dict]:
    methods = list(ESTIMATORS) if methods is None else list(methods)
    frames, truths = make_frames()
    frame = frames[0]
    inputs = frames[:1] if same_frame else frames
    # each method in rounds of its own with the baseline (so a slow method's long loops
    # never sit between another method and its baseline)
    timing, paired = {}, {}
    for m in methods:
        t = time_ms({"opencv": opencv_baseline,
                     m: lambda image, m=m: detect_markers(image, threshold=THRESHOLD, method=m)},
                    repeat if m not in SLOW else max(3, repeat // 5), inputs=inputs)
        timing[m], paired[m] = t[m], t["opencv"]
    base_ms = float(np.median(list(paired.values())))
    base_rms, base_missed = _pooled_rms([opencv_baseline(f) for f in frames], truths)
    rows = [
        dict(stage="detect", figure="opencv baseline ms/frame", value=base_ms,
             baseline=BUDGET_MS, ratio=base_ms / BUDGET_MS, unit="ms (baseline: 6 cam x 100 Hz budget)"),
        dict(stage="detect", figure="opencv baseline RMS error", value=base_rms,
             baseline=None, ratio=None, unit=f"px ({base_missed} missed)"),
    ]
    for m in methods:
        ms = timing[m]
        rms, missed = _pooled_rms(
            [detect_markers(f, threshold=THRESHOLD, method=m).xy for f in frames], truths)
        rows += [
            dict(stage="detect", figure=f"{m} ms/frame", value=ms, baseline=paired[m],
                 ratio=ms / paired[m], unit="ms (baseline: opencv, in the same rounds)"),
            dict(stage="detect", figure=f"{m} vs 1.6 ms budget", value=ms, baseline=BUDGET_MS,
                 ratio=ms / BUDGET_MS, unit="ms (6 cam x 100 Hz)"),
            dict(stage="detect", figure=f"{m} RMS error", value=rms, baseline=base_rms,
                 ratio=rms / base_rms, unit=f"px (baseline: opencv; {missed} missed)"),
        ]
    rows += _selection_rows(frame)
    rows += _packing_rows(detect_markers(frame, threshold=THRESHOLD, method="interpolated"),
                          min(timing[m] for m in methods), repeat)
    return rows


def _selection_rows(frame):
    """Bytes per frame the camera sends under each data-selector mode (paper section 3),
    beside the 1-bit segments alone."""
    segments_only = detect_markers(frame, threshold=THRESHOLD, method="centroid").bytes_per_frame
    rows = [dict(stage="select", figure="1-bit segments (Y, X2, dX)", value=segments_only,
                 baseline=None, ratio=None, unit="bytes/frame")]
    for mode in ("above", "neighbours", "boundary"):
        grey = detect_markers(frame, threshold=THRESHOLD, method="weighted", selection=mode)
        rows.append(dict(stage="select", figure=f"grey values, {mode}", value=grey.bytes_per_frame,
                         baseline=segments_only, ratio=grey.bytes_per_frame / segments_only,
                         unit="bytes/frame (baseline: 1-bit segments)"))
    return rows


def _packing_rows(markers, fastest_ms, repeat):
    paper = 30 * 4 * 100 / 1000  # kB/s
    packet = pack_markers(markers, camera=0, frame=1, timestamp_us=0)
    t = time_ms({
        "pack": lambda: pack_markers(markers, camera=0, frame=1, timestamp_us=0),
        "unpack": lambda: unpack_frame(packet),
    }, repeat)
    rows = []
    for quality in (False, True):
        rate = data_rate(30, 100, quality=quality) / 1000
        rows.append(dict(stage="pack", figure=f"30 markers @ 100 Hz{' + quality' if quality else ''}",
                         value=rate, baseline=paper, ratio=rate / paper,
                         unit="kB/s (baseline: paper 12 kB/s)"))
    for name in ("pack", "unpack"):
        rows.append(dict(stage="pack", figure=f"{name} {len(markers)} markers + quality",
                         value=t[name], baseline=fastest_ms, ratio=t[name] / fastest_ms,
                         unit="ms (baseline: fastest estimator)"))
    return rows


if __name__ == "__main__":
    from run_all import format_table

    args = [a for a in sys.argv[1:] if a != "--same-frame" and not a.startswith("--threads=")]
    for a in sys.argv[1:]:  # --threads=N: OpenCV's thread pool for both (1: one core each)
        if a.startswith("--threads="):
            cv2.setNumThreads(int(a.split("=", 1)[1]))
    print(format_table(main(args or None, same_frame="--same-frame" in sys.argv[1:])))
