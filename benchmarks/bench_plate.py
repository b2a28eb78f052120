"""Plate (SMAC) calibration beside ``cv2.calibrateCamera`` on the same identified points.

Two simulated recordings of a 6 × 8 plate (0.2 m spacing) by 6 cameras (1280 × 1024,
realistic distortion, 0.05 px centre noise):

- ``5 poses``: the issue's case, 6 cameras × 5 poses × 48 markers in the middle of the
  volume (each camera sees one or two of them);
- ``12+24 poses``: 12 middle poses and 4 poses close to each camera (the tests' recording).

``primas`` calibrates all cameras jointly (intrinsics, extrinsics, plate poses);
OpenCV calibrates each camera alone from its own views (``CALIB_FIX_K3``, the others
free; ``primas`` likewise leaves k3 at 0). Times are medians of ``repeat`` runs; the
baseline of every figure is OpenCV's, measured in the same run. Accuracy: worst camera's
focal length error (%), principal point error (px) and reprojection RMS (px).

Usage: ``.venv/bin/python benchmarks/bench_plate.py`` (or via ``run_all.py plate``).
"""

from __future__ import annotations

import sys
import time

import cv2
import numpy as np

from core.calibration.grid import plate_coordinates
from core.calibration.plate import calibrate_plate
from core.synth.rigs import express_in, plate_poses, plate_recording, ring_rig

SIGMA = 0.05
REPEAT = 3


def _recording(n_mid, near, seed):
    rig = ring_rig(6, seed=3)
    plate = plate_coordinates(6, 8, 0.2)
    for s in range(seed, seed + 50):  # the first seed where every camera sees a full view
        obs, _, ref = plate_recording(rig, plate, plate_poses(rig, n_mid, near=near, seed=s),
                                      sigma_px=SIGMA, seed=s + 1)
        full = {(int(c), int(f)) for c, f in zip(obs.camera, obs.frame, strict=True)
                if np.sum((obs.camera == c) & (obs.frame == f)) == 48}
        if {c for c, _ in full} == set(range(6)):
            return rig, plate, obs, express_in(rig, ref)
    raise RuntimeError("no seed gives every camera a full view")


def _primas(rig, plate, obs):
    cs, _ = calibrate_plate(rig.names, obs.frame, obs.camera, obs.xy, plate, marker=obs.marker,
                            sizes=[c.size for c in rig])
    return [(c.K, c.dist) for c in cs], [max(v) for v in cs.metadata[
        "reprojection_rms_px"].values()]


def _opencv(rig, plate, obs):
    out, rms = [], []
    for ci, cam in enumerate(rig):
        objp, imgp = [], []
        for f in np.unique(obs.frame[obs.camera == ci]):
            m = (obs.camera == ci) & (obs.frame == f)
            if m.sum() >= 6:
                objp.append(plate[obs.marker[m]].astype(np.float32))
                imgp.append(obs.xy[m].astype(np.float32))
        err, K, D, _, _ = cv2.calibrateCamera(objp, imgp, cam.size, None, None,
                                              flags=cv2.CALIB_FIX_K3)
        out.append((K, D.ravel()))
        rms.append(err / np.sqrt(2))  # OpenCV's figure is the RMS of the 2-D error norm
    return out, rms


def _timed(fn, repeat):
    times, result = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), result


def _accuracy(est, truth):
    f = max(abs(K[0, 0] / t.K[0, 0] - 1) * 100 for (K, _), t in zip(est, truth, strict=True))
    pp = max(np.max(np.abs(K[:2, 2] - t.K[:2, 2])) for (K, _), t in zip(est, truth, strict=True))
    return f, pp


def main(repeat=REPEAT) -> list[dict]:
    rows = []
    for label, n_mid, near in (("5 poses", 5, 0), ("12+24 poses", 12, 4)):
        rig, plate, obs, truth = _recording(n_mid, near, seed=5)
        t_ours, (est, rms) = _timed(lambda r=rig, p=plate, o=obs: _primas(r, p, o), repeat)
        t_cv, (est_cv, rms_cv) = _timed(lambda r=rig, p=plate, o=obs: _opencv(r, p, o), repeat)
        f, pp = _accuracy(est, truth)
        f_cv, pp_cv = _accuracy(est_cv, truth)
        stage = f"plate {label}"
        n = len(obs)
        rows += [
            dict(stage=stage, figure=f"time ({n} points)", value=t_ours * 1e3,
                 baseline=t_cv * 1e3, ratio=t_ours / t_cv, unit="ms (baseline: cv2 per camera)"),
            dict(stage=stage, figure="worst focal error", value=f, baseline=f_cv,
                 ratio=f / f_cv, unit="% (baseline: cv2)"),
            dict(stage=stage, figure="worst principal point error", value=pp, baseline=pp_cv,
                 ratio=pp / pp_cv, unit="px (baseline: cv2)"),
            dict(stage=stage, figure="worst reprojection RMS", value=max(rms),
                 baseline=max(rms_cv), ratio=max(rms) / max(rms_cv),
                 unit=f"px per axis (noise {SIGMA})"),
        ]
    return rows


if __name__ == "__main__":
    from run_all import format_table

    print(format_table(main(int(sys.argv[1]) if len(sys.argv) > 1 else REPEAT)))
