"""Matching + 3-D reconstruction speed and quality beside an OpenCV-style baseline.

Scenes (:func:`core.synth.point_scenes.marker_scene`): 6 cameras on a ring around a 4 m volume,
1280 × 1024, Brown–Conrady lenses, 0.05 px centre noise, 5 % of the images occluded,
20 % of the markers in ghost-bait pairs. Each matcher runs through
``reconstruct_frame(prepared, points, matcher=...)`` (the live host's call, with the
calibration prepared once).

Baseline, measured in the same run: an epipolar-gated pairwise matcher as open tools build
it — ``cv2.undistortPoints`` per camera, a 2 px gate around the epipolar lines of every
camera pair (fundamental matrix, both images), ``cv2.triangulatePoints`` of every
candidate pair, confirmation by reprojection (``cv2.projectPoints`` with the distortion)
within 2 px in at least 3 cameras, then greedy by support so each 2-D point is used once.

Figures: frame sets per second at 6 cameras × 40 markers for every matcher (minimum time over
interleaved rounds per frame, the least disturbed), the cost per frame set of every matcher from 10 to 300 markers with the growth exponent
fitted on it (log–log least squares; ``n log n`` fits ≈ 1.1–1.2 over this range), and the
ghosts / recall of each method on the timed frames.

    .venv/bin/python benchmarks/bench_matching.py [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.reconstruct.frame import reconstruct_frame  # noqa: E402
from core.reconstruct.geometry import prepare_cameras  # noqa: E402
from core.reconstruct.matching import matcher_names
from core.synth.point_scenes import marker_scene  # noqa: E402

SIZES = (10, 20, 40, 80, 150, 300)
GATE_PX = 2.0


class Baseline:
    """The OpenCV-style matcher (see the module docstring); precomputes P and F."""

    def __init__(self, rig, gate_px=GATE_PX):
        self.cams = list(rig)
        self.gate = gate_px
        self.P = [c.K @ np.column_stack([c.R, c.t]) for c in self.cams]
        C = len(self.cams)
        self.pairs = [(i, j) for i in range(C) for j in range(i + 1, C)]
        self.F = {}
        for i, j in self.pairs:
            ci, cj = self.cams[i], self.cams[j]
            R = cj.R @ ci.R.T
            t = cj.t - R @ ci.t
            tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
            self.F[i, j] = np.linalg.inv(cj.K).T @ tx @ R @ np.linalg.inv(ci.K)  # x_j F x_i

    def __call__(self, points):
        cams, gate = self.cams, self.gate
        und = []
        for c, p in zip(cams, points, strict=True):
            p = np.asarray(p, np.float64).reshape(-1, 1, 2)
            und.append(cv2.undistortPoints(p, c.K, c.dist, P=c.K).reshape(-1, 2)
                       if len(p) else np.zeros((0, 2)))
        trees = [cKDTree(np.asarray(p).reshape(-1, 2)) if len(p) else None for p in points]
        cand_X, cand_support, cand_members = [], [], []
        for i, j in self.pairs:
            if len(und[i]) == 0 or len(und[j]) == 0:
                continue
            hi = np.column_stack([und[i], np.ones(len(und[i]))])
            hj = np.column_stack([und[j], np.ones(len(und[j]))])
            F = self.F[i, j]
            lj = hi @ F.T  # lines in j
            li = hj @ F    # lines in i
            dj = np.abs(lj @ hj.T) / np.hypot(lj[:, 0], lj[:, 1])[:, None]
            di = (np.abs(li @ hi.T) / np.hypot(li[:, 0], li[:, 1])[:, None]).T
            a, b = np.nonzero((dj < gate) & (di < gate))
            if len(a) == 0:
                continue
            Xh = cv2.triangulatePoints(self.P[i], self.P[j], und[i][a].T, und[j][b].T)
            X = (Xh[:3] / Xh[3]).T
            members = np.full((len(a), len(cams)), -1)
            members[:, i], members[:, j] = a, b
            for k, c in enumerate(cams):
                if k in (i, j) or trees[k] is None:
                    continue
                uv, _ = cv2.projectPoints(X, c.rvec, c.t, c.K, c.dist)
                d, idx = trees[k].query(uv.reshape(-1, 2), distance_upper_bound=gate)
                hit = np.isfinite(d) & ((X - c.center) @ c.R[2] > 0)
                members[hit, k] = idx[hit]
            support = (members >= 0).sum(axis=1)
            keep = support >= 3
            cand_X.append(X[keep])
            cand_support.append(support[keep])
            cand_members.append(members[keep])
        if not cand_X:
            return np.zeros((0, 3))
        X = np.vstack(cand_X)
        support = np.concatenate(cand_support)
        members = np.vstack(cand_members)
        used = [set() for _ in cams]
        out = []
        for k in np.argsort(-support, kind="stable"):
            m = members[k]
            if any(m[c] >= 0 and m[c] in used[c] for c in range(len(cams))):
                continue
            for c in range(len(cams)):
                if m[c] >= 0:
                    used[c].add(m[c])
            out.append(X[k])
        return np.array(out).reshape(-1, 3)


def quality(scene, outputs):
    """(ghosts, output points, reconstructed within 5 mm, markers seen by >= 3 cameras)."""
    ghosts = total = ok = want = 0
    for f, xyz in enumerate(outputs):
        truth = scene.markers[f]
        d, i = cKDTree(truth).query(xyz) if len(xyz) else (np.zeros(0), np.zeros(0, int))
        ghosts += int(np.sum(d > 0.005))
        total += len(xyz)
        good = np.zeros(len(truth), bool)
        good[i[d <= 0.005]] = True
        seen = scene.seen[f] >= 3
        want += int(seen.sum())
        ok += int((good & seen).sum())
    return ghosts, total, ok, want


def time_per_frame(funcs, frames, rounds):
    """Seconds per frame set of each function: per frame the minimum over interleaved
    rounds (the least disturbed by other processes on the machine), averaged over frames.
    """
    times = {k: np.full((rounds, len(frames)), np.inf) for k in funcs}
    for r in range(rounds):
        for name, fn in funcs.items():
            for f, pts in enumerate(frames):
                start = time.perf_counter()
                fn(pts)
                times[name][r, f] = time.perf_counter() - start
    return {k: float(v.min(axis=0).mean()) for k, v in times.items()}


def growth_exponent(sizes, seconds):
    """Slope of log(time) against log(n) (least squares)."""
    return float(np.polyfit(np.log(sizes), np.log(seconds), 1)[0])


def main(quick: bool = False) -> list[dict]:
    rows = []
    n_frames = 10 if quick else 40
    rounds = 3 if quick else 7
    scene = marker_scene(n_frames, 40, seed=101)
    prepared = prepare_cameras(scene.rig)
    base = Baseline(scene.rig)
    funcs = {"baseline": base}
    for m in matcher_names():
        funcs[m] = lambda pts, m=m: reconstruct_frame(prepared, pts, matcher=m)
    for fn in funcs.values():  # warm-up (imports, caches)
        fn(scene.points[0])
    t = time_per_frame(funcs, scene.points, rounds)
    b_fps = 1.0 / t["baseline"]
    outputs = {k: [fn(p) for p in scene.points] for k, fn in funcs.items()}
    bq = quality(scene, outputs["baseline"])
    rows.append(dict(stage="matching", figure="baseline 6x40 frame-sets/s", value=b_fps,
                     baseline=None, ratio=None, unit="1/s (cv2 epipolar-gated pairwise)"))
    for m in matcher_names():
        fps = 1.0 / t[m]
        q = quality(scene, [r.xyz for r in outputs[m]])
        rows.append(dict(stage="matching", figure=f"{m} 6x40 frame-sets/s", value=fps,
                         baseline=b_fps, ratio=fps / b_fps, unit="1/s (baseline: cv2)"))
        rows.append(dict(stage="matching", figure=f"{m} 6x40 ghosts", value=q[0],
                         baseline=bq[0], ratio=None,
                         unit=f"of {q[1]} points (baseline {bq[0]} of {bq[1]})"))
        rows.append(dict(stage="matching", figure=f"{m} 6x40 recall (>=3 cams, 5 mm)",
                         value=q[2] / max(q[3], 1), baseline=bq[2] / max(bq[3], 1),
                         ratio=(q[2] / max(q[3], 1)) / max(bq[2] / max(bq[3], 1), 1e-12),
                         unit="fraction (baseline: cv2)"))
    rows.append(dict(stage="matching", figure="plane 6x40 vs 1000 frame-sets/s goal",
                     value=1.0 / t["plane"], baseline=1000.0, ratio=1.0 / t["plane"] / 1000.0,
                     unit="1/s (goal)"))
    # scaling table: every matcher beside the baseline
    sizes = SIZES[:4] if quick else SIZES
    names = list(matcher_names())
    scale = {k: [] for k in ["baseline"] + names}
    for n in sizes:
        sc = marker_scene(max(8, 600 // n) if not quick else 3, n, seed=200 + n)
        prep = prepare_cameras(sc.rig)
        bl = Baseline(sc.rig)
        fs = {"baseline": bl}
        for m in names:
            fs[m] = lambda pts, p=prep, m=m: reconstruct_frame(p, pts, matcher=m)
        for fn in fs.values():
            fn(sc.points[0])
        tt = time_per_frame(fs, sc.points, 3 if quick else 5)
        for k in scale:
            scale[k].append(tt[k])
        qb = quality(sc, [bl(p) for p in sc.points])
        for m in names:
            q = quality(sc, [fs[m](p).xyz for p in sc.points])
            rows.append(dict(stage="matching", figure=f"{m} ms/frame-set, {n} markers",
                             value=1e3 * tt[m], baseline=1e3 * tt["baseline"],
                             ratio=tt[m] / tt["baseline"],
                             unit=f"ms (baseline: cv2); ghosts {q[0]}/{q[1]} vs {qb[0]}/{qb[1]}"))
    sizes = np.array(sizes)
    for lo in (sizes[0], 40):
        sel = sizes >= lo
        ref = growth_exponent(sizes[sel], sizes[sel] * np.log(sizes[sel]))
        for k in scale:
            e = growth_exponent(sizes[sel], np.array(scale[k])[sel])
            rows.append(dict(stage="matching",
                             figure=f"{k} growth exponent {lo}-{sizes[-1]} markers",
                             value=e, baseline=ref, ratio=e / ref,
                             unit="time ~ n^value (baseline column: n log n over the range)"))
    return rows


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer frames and sizes")
    args = parser.parse_args()
    from run_all import format_table  # noqa: E402

    print(format_table(main(quick=args.quick)))
