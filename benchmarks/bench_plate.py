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

A last pair of rows times the shared bundle adjustment at the next issue's size — 8
cameras × 3000 frames × 3 free markers (0.02 px noise; cameras' extrinsics and focal
lengths perturbed, the first camera fixed) — beside scipy's ``least_squares`` (``trf``,
LSMR steps, the aniposelib way) on the same problem, with the camera-centre error of both
(after the best scale about the first camera: no known length fixes the scale here).

Usage: ``.venv/bin/python benchmarks/bench_plate.py`` (or via ``run_all.py plate``).
"""

from __future__ import annotations

import sys
import time

import cv2
import numpy as np

from core.calibration.bundle import Bundle
from core.calibration.grid import plate_coordinates
from core.calibration.plate import calibrate_plate
from core.camera.model import express_in
from core.synth.rigs import observe, plate_poses, plate_recording, ring_rig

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


def _bundle_rows():
    rig = ring_rig(8, radius=4.0, seed=1)
    rng = np.random.default_rng(0)
    X = rng.uniform(-1.5, 1.5, (3000, 3, 3)) * (1, 1, 0.6) + (0, 0, 1)
    obs = observe(rig, X, sigma_px=0.02, seed=2)
    scale = np.diag([1.003, 1.003, 1.0])  # focal lengths 0.3 % off
    start = [rig[0]] + [c.replace(t=c.t + rng.normal(0, 0.01, 3), K=scale @ c.K)
                        for c in list(rig)[1:]]
    X0 = X.reshape(-1, 3) + rng.normal(0, 0.003, (X.size // 3, 3))
    out = {}
    for solver in ("lm", "trf"):
        b = Bundle(start, free={c.name: ("focal", "extrinsics") if i else ("focal",)
                                for i, c in enumerate(rig)})
        blk = b.add_points(X0)
        b.observe_points(blk, obs.camera, obs.frame * 3 + obs.marker, obs.xy)
        t0 = time.perf_counter()
        res = b.solve(solver=solver, reject_k=None)
        # the scale is free here (no known length): compare centres after the best scale
        # about the fixed first camera
        d = np.array([c.center - res.cameras[0].center for c in res.cameras])
        dt = np.array([c.center - rig[0].center for c in rig])
        s = np.sum(d * dt) / np.sum(d * d)
        out[solver] = (time.perf_counter() - t0,
                       np.max(np.linalg.norm(s * d - dt, axis=1)) * 1e3)
    (t, e), (tb, eb) = out["lm"], out["trf"]
    stage = f"bundle 8 cams × 3000 × 3 ({len(obs)} obs)"
    return [
        dict(stage=stage, figure="time", value=t, baseline=tb, ratio=t / tb,
             unit="s (baseline: scipy trf/lsmr)"),
        dict(stage=stage, figure="worst camera centre error (scaled)", value=e, baseline=eb,
             ratio=e / eb, unit="mm (baseline: scipy trf/lsmr)"),
    ]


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
    return rows + _bundle_rows()


if __name__ == "__main__":
    from run_all import format_table

    print(format_table(main(int(sys.argv[1]) if len(sys.argv) > 1 else REPEAT)))
