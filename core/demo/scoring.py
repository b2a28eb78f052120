"""Scores of a demo run against the scene's ground truth: calibration, markers, bones.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..session.takes import labelled_xyz


def _rotation_angle_deg(Ra, Rb) -> np.ndarray:
    c = (np.einsum("...ij,...ij->...", Ra, Rb) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def score_calibration(estimated, truth) -> dict:
    """Calibrated against true cameras (same names): centre (mm), axes (deg), focal length
    (%), principal point (px), and the calibration's own 1 : N (from the wand lengths)."""
    md = estimated.metadata
    cams = {}
    for cam in estimated:
        t = truth[truth.index(cam.name)]
        cams[cam.name] = {
            "center_error_mm": float(np.linalg.norm(cam.center - t.center) * 1e3),
            "rotation_error_deg": float(_rotation_angle_deg(cam.R, t.R)),
            "focal_error_percent": float(100 * (cam.K[0, 0] / t.K[0, 0] - 1)),
            "principal_point_error_px": float(np.linalg.norm(cam.K[:2, 2] - t.K[:2, 2])),
            "reprojection_rms_px": md.get("reprojection_rms_px", {}).get(cam.name),
        }
    return {"one_in": float(md.get("one_in", float("nan"))),
            "length_rms_mm": float(md.get("length_rms_mm", float("nan"))),
            "cameras": cams}


def score_markers(take, truth_names, truth_xyz, *, gate_m: float = 0.01) -> dict:
    """Labels and positions of ``take`` against the truth (same frames, same world).

    A true marker-frame is *reconstructed* when some sample of the take lies within
    ``gate_m`` of it, and *correctly labelled* when the take's column of its label does.
    ``labelled_fraction`` = correctly labelled / reconstructed; positions are scored on the
    correctly labelled samples (``marker_rms_mm``, per frame in ``rms_mm_per_frame``).
    ``wrong`` counts samples carrying a marker's label that lie farther than ``gate_m``
    from that marker.
    """
    truth_xyz = np.asarray(truth_xyz, float)
    labels = [n.split(".", 1)[-1] for n in truth_names]
    if truth_xyz.shape != (take.n_frames, len(labels), 3):
        raise InputError(f"truth_xyz must be ({take.n_frames}, {len(labels)}, 3) for the take's "
                         f"frames and the true markers; got {truth_xyz.shape}")
    mine = labelled_xyz(take, labels)
    err = np.linalg.norm(mine - truth_xyz, axis=2)  # NaN where not labelled
    correct = err < gate_m
    d_any = np.linalg.norm(take.xyz[:, :, None] - truth_xyz[:, None], axis=3)
    reconstructed = np.any(d_any < gate_m, axis=1)
    wrong = np.isfinite(err) & ~correct
    e = err[correct]
    per_frame = np.array([np.sqrt(np.mean(err[f, correct[f]] ** 2)) if correct[f].any()
                          else np.nan for f in range(len(err))])
    n_rec = int(reconstructed.sum())
    return {
        "marker_rms_mm": float(np.sqrt(np.mean(e * e)) * 1e3) if len(e) else float("nan"),
        "marker_max_mm": float(e.max() * 1e3) if len(e) else float("nan"),
        "labelled_fraction": float(correct.sum() / n_rec) if n_rec else 0.0,
        "reconstructed_fraction": float(n_rec / reconstructed.size),
        "correct": int(correct.sum()), "reconstructed": n_rec, "wrong": int(wrong.sum()),
        "marker_frames": int(reconstructed.size),
        "rms_mm_per_frame": (per_frame * 1e3).tolist(),
        "labelled_per_frame": (correct.sum(axis=1) / len(labels)).tolist(),
        "reconstructed_per_frame": (reconstructed.sum(axis=1) / len(labels)).tolist(),
        "rms_mm_per_marker": {lab: (float(np.sqrt(np.mean(err[correct[:, j], j] ** 2)) * 1e3)
                                    if correct[:, j].any() else None)
                              for j, lab in enumerate(labels)},
    }


def score_bones(solution, truth_transforms, names) -> dict:
    """Angle (deg) between solved and true bone orientations over the solved bone-frames.

    ``truth_transforms (F, S, 4, 4)`` are the figure's world segment transforms, in the
    order of ``names`` (the skeleton's).
    """
    T = np.asarray(truth_transforms, float)
    W = solution.world
    if T.shape != W.shape:
        raise InputError(f"truth_transforms must be {W.shape} like the solution; got {T.shape}")
    angle = np.full(solution.valid.shape, np.nan)
    v = solution.valid
    angle[v] = _rotation_angle_deg(W[v][:, :3, :3], T[v][:, :3, :3])
    pos = np.full(v.shape, np.nan)
    pos[v] = np.linalg.norm(W[v][:, :3, 3] - T[v][:, :3, 3], axis=1) * 1e3
    a = angle[v]
    return {
        "bone_error_deg": float(np.sqrt(np.mean(a * a))) if len(a) else float("nan"),
        "bone_error_max_deg": float(a.max()) if len(a) else float("nan"),
        "bone_position_rms_mm": float(np.sqrt(np.nanmean(pos[v] ** 2))) if len(a) else float("nan"),
        "solved_fraction": float(v.mean()),
        "per_bone_rms_deg": {n: (float(np.sqrt(np.mean(angle[v[:, s], s] ** 2)))
                                 if v[:, s].any() else None) for s, n in enumerate(names)},
        "rms_deg_per_frame": [float(np.sqrt(np.mean(angle[f, v[f]] ** 2))) if v[f].any()
                              else float("nan") for f in range(len(angle))],
    }
