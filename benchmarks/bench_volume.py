"""Volume calibration (``ball``, ``stick``) beside OpenCV's ``stereoCalibrate`` chained pairwise.

The issue's rig: 8 cameras around a 4 m volume (:func:`core.synth.volume.volume_rig`,
1280 × 1024, realistic distortion), 0.02 px centre noise, true internal parameters given,
3000 frames:

- ``ball``: one marker waved through the volume, unidentified, plus 1500 frames of a rod
  with two markers 0.5 m apart for the scale (:func:`core.calibration.ball.calibrate_ball`,
  from no initial estimate);
- ``stick``: the default wand (markers at 0, 0.2, 0.5 m), unidentified
  (:func:`core.calibration.stick.calibrate_stick`);
- ``ball one-sided``: as ``ball`` but a flat marker turning slowly, seen by the cameras
  within 60° of its normal only, so each camera shares frames with its neighbours alone
  and the pairwise chain runs around the ring (in the other two cases every camera sees
  every frame, the tree is a star around the first camera: the chain's best case).

Baseline, on the same observations: the OpenCV pipeline of pairwise stereo calibration,
chained over the same maximum spanning tree of the camera graph — per edge
``findEssentialMat`` + ``recoverPose`` (``USAC_ACCURATE``, normalised coordinates), the
shared points triangulated (``triangulatePoints``) and scaled by the known lengths seen by that pair (the
wand's distances, or the rod's), then ``stereoCalibrate`` (``CALIB_FIX_INTRINSIC``) on
those points as one view, raw pixels with the true distortion. The baseline is handed the
true marker identities (``stick``) and rod identities (``ball``), which ``primas`` works
out itself. Both worlds are the first camera's frame.

Rows: wall time (s) of each method beside the baseline's, the 10 s goal, and the accuracy
on an independent test recording (:func:`core.synth.volume.accuracy`): differential
accuracy 1 : N (a 0.5 m rod, 400 positions) and the 3-D error of its triangulated markers
(mm), each beside the baseline's; the true cameras give 1 : ~83 000 and ~0.085 mm.

Usage: ``.venv/bin/python benchmarks/bench_volume.py`` (or ``run_all.py volume``).
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from core.calibration.ball import calibrate_ball
from core.calibration.initial import camera_graph, spanning_tree
from core.calibration.stick import DEFAULT_WAND, calibrate_stick, rescaled
from core.reconstruct.triangulation import triangulate
from core.synth.rigs import observe
from core.synth.volume import accuracy, ball_wave, volume_rig, wand_wave

SIGMA = 0.02
FRAMES = 3000
ROD = 0.5


def _normalized(cams, camera, xy):
    out = np.empty_like(xy)
    for ci, c in enumerate(cams):
        m = camera == ci
        out[m] = c.normalize(xy[m])
    return out


def opencv_chain(cams, camera, point, xy, lengths):
    """Pairwise ``stereoCalibrate`` chained over the maximum spanning tree.

    ``lengths``: ``(pairs (K, 2) of point ids, true lengths (K,))`` that scale each edge.
    """
    C = len(cams)
    P = int(point.max()) + 1
    norm = _normalized(cams, camera, xy)
    table = -np.ones((C, P), np.int64)
    table[camera, point] = np.arange(len(camera))
    tree = spanning_tree(camera_graph(camera, point, C, P), [c.name for c in cams],
                         min_shared=15)
    pairs, true_len = lengths
    R, t = {0: np.eye(3)}, {0: np.zeros(3)}
    for p, c, _ in tree:
        both = np.flatnonzero((table[p] >= 0) & (table[c] >= 0))
        a, b = norm[table[p, both]], norm[table[c, both]]
        f = 0.5 * (cams[p].K[0, 0] + cams[c].K[0, 0])
        E, mask = cv2.findEssentialMat(a, b, np.eye(3), method=cv2.USAC_ACCURATE,
                                       prob=0.9999,
                                       threshold=1.0 / f)
        _, Rr, tr, mask = cv2.recoverPose(E, a, b, np.eye(3), mask=mask)
        Xh = cv2.triangulatePoints(np.hstack([np.eye(3), np.zeros((3, 1))]),
                                   np.hstack([Rr, tr]), a.T, b.T)
        X = np.full((P, 3), np.nan)
        X[both] = (Xh[:3] / Xh[3]).T
        meas = np.linalg.norm(X[pairs[:, 0]] - X[pairs[:, 1]], axis=1)
        s = float(np.nanmedian(true_len / meas))
        obj = (s * X[both]).astype(np.float32)
        ip = xy[table[p, both]].astype(np.float32)
        ic = xy[table[c, both]].astype(np.float32)
        out = cv2.stereoCalibrate([obj], [ip], [ic], cams[p].K.copy(), cams[p].dist.copy(),
                                  cams[c].K.copy(), cams[c].dist.copy(), cams[p].size,
                                  flags=cv2.CALIB_FIX_INTRINSIC)
        Rpc, Tpc = out[5], out[6].ravel()
        R[c] = Rpc @ R[p]
        t[c] = Rpc @ t[p] + Tpc
    return [cam.replace(R=R[i], t=t[i]) for i, cam in enumerate(cams)]


def _ball_case(rig, *, one_sided=False):
    normals = None
    if one_sided:  # a flat marker turning slowly: each frame seen from one side of the ring
        a = np.linspace(0, 6 * np.pi, FRAMES)
        normals = np.column_stack([np.cos(a), np.sin(a), np.zeros(FRAMES)])
    ball = observe(rig, ball_wave(FRAMES, seed=21), sigma_px=SIGMA, normals=normals,
                   max_angle_deg=60, seed=22)
    rod = observe(rig, wand_wave(FRAMES // 2, positions=(0.0, ROD), seed=23), sigma_px=SIGMA,
                  seed=24)
    t0 = time.perf_counter()
    cs, _ = calibrate_ball(list(rig), ball.frame, ball.camera, ball.xy,
                           rod=(rod.frame, rod.camera, rod.xy), rod_length=ROD)
    t_primas = time.perf_counter() - t0
    # baseline: ball points and identified rod markers together, the rod's length scales
    n_ball = FRAMES
    camera = np.concatenate([ball.camera, rod.camera])
    point = np.concatenate([ball.frame, n_ball + 2 * rod.frame + rod.marker])
    xy = np.vstack([ball.xy, rod.xy])
    k = np.arange(FRAMES // 2)
    pairs = np.column_stack([n_ball + 2 * k, n_ball + 2 * k + 1])
    t0 = time.perf_counter()
    base = opencv_chain(list(rig), camera, point, xy, (pairs, np.full(len(k), ROD)))
    base = _rod_scaled(base, rod)
    t_base = time.perf_counter() - t0
    return cs, base, t_primas, t_base


def _rod_scaled(cams, rod):
    """The chain rescaled (about the first camera) so the rod has its length on average."""
    X, _ = triangulate(cams, rod.camera, 2 * rod.frame + rod.marker, rod.xy,
                       2 * (int(rod.frame.max()) + 1))
    meas = np.linalg.norm(X[0::2] - X[1::2], axis=1)
    return rescaled(cams, float(ROD / np.nanmedian(meas)))


def _stick_case(rig):
    wand = observe(rig, wand_wave(FRAMES, seed=31), sigma_px=SIGMA, seed=32)
    t0 = time.perf_counter()
    cs, _ = calibrate_stick(list(rig), wand.frame, wand.camera, wand.xy)
    t_primas = time.perf_counter() - t0
    M = len(DEFAULT_WAND)
    pos = np.asarray(DEFAULT_WAND)
    i, j = np.triu_indices(M, 1)
    f = np.arange(FRAMES)
    pairs = np.concatenate([np.column_stack([M * f + a, M * f + b]) for a, b in zip(i, j,
                                                                                   strict=True)])
    lengths = np.concatenate([np.full(FRAMES, pos[b] - pos[a]) for a, b in zip(i, j,
                                                                                strict=True)])
    t0 = time.perf_counter()
    base = opencv_chain(list(rig), wand.camera, M * wand.frame + wand.marker, wand.xy,
                        (pairs, lengths))
    t_base = time.perf_counter() - t0
    return cs, base, t_primas, t_base


def main() -> list[dict]:
    rig = volume_rig(seed=1)
    rows = []
    cases = (("ball", _ball_case), ("stick", _stick_case),
             ("ball one-sided", lambda r: _ball_case(r, one_sided=True)))
    for name, case in cases:
        cs, base, t_p, t_b = case(rig)
        a, b = accuracy(cs, rig), accuracy(base, rig)
        stage = f"volume {name.split()[0]}"
        rows += [
            dict(stage=stage, figure=f"{name} 8 cams x {FRAMES} frames s (vs OpenCV chain)",
                 value=t_p, baseline=t_b, ratio=t_p / t_b, unit="s"),
            dict(stage=stage, figure=f"{name} s (vs the 10 s goal)", value=t_p, baseline=10.0,
                 ratio=t_p / 10.0, unit="s"),
            dict(stage=stage, figure=f"{name} differential accuracy 1:N (vs OpenCV chain)",
                 value=a["one_in"], baseline=b["one_in"], ratio=a["one_in"] / b["one_in"],
                 unit="N"),
            dict(stage=stage, figure=f"{name} 1:N (vs true cameras)", value=a["one_in"],
                 baseline=a["one_in_true"], ratio=a["one_in"] / a["one_in_true"], unit="N"),
            dict(stage=stage, figure=f"{name} test point 3-D error (vs OpenCV chain)",
                 value=a["point_rms_mm"], baseline=b["point_rms_mm"],
                 ratio=a["point_rms_mm"] / b["point_rms_mm"], unit="mm"),
            dict(stage=stage, figure=f"{name} test point 3-D error (vs true cameras)",
                 value=a["point_rms_mm"], baseline=a["point_rms_mm_true"],
                 ratio=a["point_ratio"], unit="mm"),
        ]
    _print(rows)
    return rows


def _print(rows):
    try:
        from run_all import format_table
    except ImportError:  # run as a script from elsewhere
        for r in rows:
            print(r)
        return
    print(format_table(rows))


if __name__ == "__main__":
    main()
