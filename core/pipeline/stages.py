"""The stages of ``primas demo`` after rendering, and their scores against the truth.

1. :func:`detect_folder` — marker centres in every image of a rendered folder
   (``CAMERA/NNNNNN.png``) → :class:`core.formats.observations_csv.Observations2D`;
   optionally only whole marker images (:func:`core.pipeline.shape.whole_blobs`);
2. :func:`calibrate_session` — from the recordings alone: the internal parameters of each
   camera from its own plate poses (:func:`core.calibration.plate.calibrate_plate`), the
   external parameters and the scale from the wand
   (:func:`core.calibration.stick.calibrate_stick`, which by default also refines the
   plate's internal parameters: a few poses per camera leave its focal length ~0.1 % and
   its principal point ~1 px off, which moves the camera centres by millimetres), and the
   world axes from the L-frame (:func:`core.calibration.floor.calibrate_floor`);
3. :func:`reconstruct_take` — matching and forward intersection per frame
   (:func:`core.reconstruct.reconstruct_frame`), then tracking and labelling
   (:func:`core.labelling.take_from_points`);
4. :func:`solve_bones` — gap filling (:func:`core.gaps.fill_gaps`) and the bone solve
   (:func:`core.rig.solve`) calibrated on the marker set's nominal positions in the rest
   pose (the figure's static pose).

Scores (:func:`score_calibration`, :func:`score_markers`, :func:`score_bones`) compare with
the scene's ground truth in the world of the L-frame, which lies at the truth's origin:
**no alignment is fitted on the scored take**. The Blender cameras (``calibration.toml`` of
the render) are used only here.

Which frames hold which recording (plate, wand, L-frame, performance) comes from the scene
description: the user records them one after another and knows which is which.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import CalibrationError, ImageError, InputError
from ..formats.observations_csv import Observations2D

__all__ = ["DEMO_SCENE", "FIGURE_MARKER_RADIUS", "demo_scene", "full_level", "detection_threshold", "plate_frames", "detect_folder", "SessionCalibration",
           "calibrate_session", "TRACKING", "Reconstruction", "reconstruct_take", "solve_bones",
           "score_calibration", "score_markers", "score_bones"]

DEMO_SCENE = Path(__file__).resolve().parents[2] / "assets" / "scenes" / "demo6.toml"
"""The demo's capture session: 6 cameras, plate, wand, L-frame and the figure's walk."""

WHOLE_LOW = 0.1
"""Components for the whole-image check are the pixels above this fraction of full coverage."""
QUICK = {"cameras": 4, "plate": 3, "wand": 60, "figure": 40}
QUICK_RING = {"height": 3.5, "azimuth": 75.0}
"""Where the quick session's 4 cameras hang: higher than the full ring's 6 (they look over
the body at more of the markers) and turned so that none looks along the diagonals of the
walk (4 cameras 90 degrees apart leave a marker on the figure's side to one camera there)."""
FULL = {"plate": 5}
FIGURE_MARKER_RADIUS = 0.0172
"""The figure's marker radius (m): the smallest that images at 2.5 px or more in every
camera of the demo (933 px focal length; smallest images 2.51 px in the quick session, 2.57
px in the full one: tests/test_demo.py); larger markers merge more often. The marker set
places marker centres 25 mm outside the body's surface (on a base, 7.8 mm clear of the
skin), so the spheres do not sink into the occluding body, whose cut would pull their
images' centres off the true centres."""


def demo_scene(*, quick: bool = False, path=DEMO_SCENE):
    """The demo's :class:`core.scene.Scene`: ``demo6.toml`` with

    * the plate's poses filling each camera's view (``near`` poses per camera, as one
      records for the internal parameters: 5, or 3 with ``quick``);
    * the wand's rod and the L-frame's bars not occluding their markers (on real tools the
      markers sit on posts; a black rod through a sphere's centre hides part of its image
      and shifts its centre along the rod by up to ~0.1 px here);
    * the figure's markers of :data:`FIGURE_MARKER_RADIUS`;
    * with ``quick``, 4 cameras (placed as :data:`QUICK_RING`), 60 wand frames and 40
      performance frames.
    """
    from ..scene import scene_from_dict

    doc = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    sizes = QUICK if quick else FULL
    if quick:
        doc["cameras"]["ring"].update(count=sizes["cameras"], **QUICK_RING)
    for obj in doc.get("objects", []):
        kind = obj["type"]
        if kind == "plate":
            obj["poses"], obj["near"] = 0, sizes["plate"]
        elif kind == "wand":
            obj["rod_radius"] = 0.0
        elif kind == "lframe":
            obj["bar_radius"] = 0.0
        elif kind == "figure":
            obj["radius"] = FIGURE_MARKER_RADIUS
        if quick and kind in ("wand", "figure"):
            obj["frames"] = sizes[kind]
    if quick:
        doc["scene"]["name"] = doc["scene"].get("name", "demo") + "_quick"
    return scene_from_dict(doc)


def full_level(scene) -> float:
    """The grey value of a fully covered pixel in the 16-bit renders (the markers'
    ``brightness`` of full scale): what a user reads off an image of a marker close up."""
    return scene.brightness * 65535


def detection_threshold(scene) -> float:
    """Comparator level for the 16-bit renders: 30 % of a fully covered pixel's value
    (:func:`full_level`), low enough for the faint peaks of small far markers."""
    return 0.3 * full_level(scene)


def plate_frames(scene) -> dict:
    """Camera name → frames of the plate poses that fill its view (the ``near`` poses of
    :func:`core.synth.rigs.plate_poses`: ``near`` per camera, in camera order)."""
    from ..scene import scene_cameras

    names = scene_cameras(scene).names
    out = {n: [] for n in names}
    for obj in scene.objects:
        if obj.type != "plate":
            continue
        p = obj.params
        per = p["frames_per_pose"]
        first = obj.start + p["poses"] * per
        for i, name in enumerate(names):
            start = first + i * p["near"] * per
            out[name] += list(range(start, start + p["near"] * per))
    return out


def detect_folder(folder, camera_names, frames, *, threshold: float | None = None,
                  method: str = "weighted", whole_only: float | None = None,
                  progress=None) -> Observations2D:
    """Marker centres in the images ``folder/CAMERA/NNNNNN.png`` of the given frames.

    Parameters
    ----------
    folder : path
    camera_names : sequence of str
        Camera subfolders; their order is the observations' camera index.
    frames : iterable of int
    threshold : float, optional
        Comparator level (raw counts); default :func:`core.centres.detect_markers`'s.
    method : str
        Centre estimator.
    whole_only : float, optional
        The grey value of a fully covered pixel (raw counts): keep only whole marker images
        (:func:`core.pipeline.shape.whole_blobs`, components above 5 % of it), dropping those
        cut by an occluder or touching another image. None: keep every blob.
    progress : callable, optional
        ``progress(done, total)`` after every image.

    Returns
    -------
    Observations2D
        Raw pixel centres; blobs touching the image border are dropped (biased centres).
    """
    import cv2

    from ..centres import detect_markers
    from .shape import whole_blobs

    folder = Path(folder)
    frames = list(frames)
    parts, total, done = [], len(frames) * len(camera_names), 0
    for ci, name in enumerate(camera_names):
        for f in frames:
            path = folder / name / f"{f:06d}.png"
            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if image is None:
                raise ImageError(f"image {path} is missing or unreadable; render the scene again")
            found = detect_markers(image, threshold=threshold, method=method, drop_border=True)
            xy = np.asarray(found.xy, float).reshape(-1, 2)
            if whole_only is not None:
                xy = xy[whole_blobs(image, xy, low=WHOLE_LOW * whole_only, full=whole_only)]
            parts.append((np.full(len(xy), f), np.full(len(xy), ci), xy))
            done += 1
            if progress is not None:
                progress(done, total)
    if not parts:
        return Observations2D(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2)),
                              camera_names=list(camera_names))
    return Observations2D(frame=np.concatenate([p[0] for p in parts]),
                          camera=np.concatenate([p[1] for p in parts]),
                          xy=np.vstack([p[2] for p in parts]), camera_names=list(camera_names))


def _in_run(obs: Observations2D, obj) -> Observations2D:
    return obs.select((obs.frame >= obj.start) & (obs.frame < obj.start + obj.frames))


@dataclass
class SessionCalibration:
    """The calibration of a session and the steps that made it.

    Attributes
    ----------
    cameras : CameraSet
        The final calibration (L-frame world, metres).
    plate : list of CameraSet
        Each camera's own plate calibration (its internal parameters).
    stick : CameraSet
        The wand calibration (world = the first camera's frame).
    stick_result, floor_result
        :class:`core.calibration.stick.StickResult`, :class:`core.calibration.floor.FloorResult`.
    notes : list of str
    """

    cameras: object
    plate: list
    stick: object
    stick_result: object
    floor_result: object
    notes: list = field(default_factory=list)


def _object_of(scene, kind: str):
    found = [o for o in scene.objects if o.type == kind]
    if not found:
        raise InputError(f"the scene {scene.name!r} records no {kind}; the demo needs a plate, a "
                         "wand, an L-frame and the figure")
    return found[0]


def calibrate_session(obs: Observations2D, scene, sizes, *,
                      refine_intrinsics: bool = True) -> SessionCalibration:
    """Plate → wand → L-frame calibration from the session's detected centres.

    Parameters
    ----------
    obs : Observations2D
        Every recording's centres (raw pixels), cameras in the scene's order.
    scene : core.scene.Scene
        For the frame runs of the recordings and the objects' dimensions (plate grid,
        wand marker positions) — what a user knows of the tools.
    sizes : list of (w, h)
        Image size per camera.
    refine_intrinsics : bool
        False: the wand adjustment holds the plate's internal parameters; True: it adjusts
        them too, starting from the plate's (focal length, principal point, k1, k2,
        tangential terms).
    """
    from ..calibration.floor import calibrate_floor
    from ..calibration.grid import plate_coordinates
    from ..calibration.plate import calibrate_plate
    from ..calibration.stick import calibrate_stick

    names = list(obs.camera_names)
    plate, wand, lframe = (_object_of(scene, k) for k in ("plate", "wand", "lframe"))
    p = plate.params
    local = plate_coordinates(p["rows"], p["cols"], p["spacing"], offset=p["offset"])
    plate_obs = _in_run(obs, plate)
    intrinsics, plates, notes = [], [], []
    for ci, name in enumerate(names):
        mine = plate_obs.select(plate_obs.camera == ci)
        frames, counts = np.unique(mine.frame, return_counts=True)
        full = frames[counts == len(local)]
        if len(full) < 3:
            raise CalibrationError(
                f"camera {name} saw the whole plate ({len(local)} markers) in {len(full)} "
                "pose(s); record at least 3 poses of the plate filling its view")
        sel = mine.select(np.isin(mine.frame, full))
        cs, pr = calibrate_plate([name], sel.frame, np.zeros(len(sel.frame), np.int64), sel.xy,
                                 local, grid=(p["rows"], p["cols"], p["offset"]),
                                 sizes=[sizes[ci]])
        plates.append(cs)
        intrinsics.append(cs[0].replace(R=np.eye(3), t=np.zeros(3)))
        notes += [f"plate {name}: {s['reason']}" for s in pr.skipped]
    w = _in_run(obs, wand)
    stick, stick_result = calibrate_stick(intrinsics, w.frame, w.camera, w.xy,
                                          positions=wand.params["positions"],
                                          intrinsics=not refine_intrinsics)
    notes += [f"wand: {n}" for n in stick_result.notes]
    lf = _in_run(obs, lframe)
    final, floor_result = calibrate_floor(stick, lf.frame, lf.camera, lf.xy)
    return SessionCalibration(final, plates, stick, stick_result, floor_result, notes)


@dataclass
class Reconstruction:
    """The performance reconstructed, tracked and labelled.

    Attributes
    ----------
    take : core.take.Take
        Labelled trajectories (rows = the performance's frames in order).
    frames : (F,) int
        Scene frame numbers of the rows.
    points : list of core.reconstruct.Points3D
        Per frame, before tracking.
    image_residuals : dict
        Camera name → ``(K,)`` reprojection error norms (px) of the reconstructed points.
    """

    take: object
    frames: np.ndarray
    points: list
    image_residuals: dict


TRACKING = {"gate": 0.03, "max_gap": 10, "confirm": 2}
"""The tracker's settings for the demo (:class:`core.tracking.Tracker`): a marker hidden
for up to 10 frames (0.1 s: a wrist passing behind the body) is taken back by its track
within 3 cm of the prediction, and a track is confirmed on its second sample. With few
cameras a marker often reappears where its segment shows fewer than three markers, which
the labeller cannot identify afresh; carried by its track it keeps its label (quick run:
99.4 % labelled instead of 98.4 %, no wrong label in either run)."""


def reconstruct_take(cameras, obs: Observations2D, frames, *, rate: float, markerset=None,
                     figure=None, progress=None, tracking=None, **options) -> Reconstruction:
    """Match, intersect, track and label the frames ``frames`` of ``obs``.

    ``cameras`` is the calibration (its order is the observations' camera index);
    ``tracking`` the tracker's options (default :data:`TRACKING`); ``options`` go to
    :func:`core.reconstruct.reconstruct_frame` (e.g. ``gate_px``).
    """
    from ..labelling import take_from_points
    from ..matching import prepare_cameras
    from ..reconstruct import reconstruct_frame

    cams = list(cameras)
    prepared = prepare_cameras(cameras)
    frames = np.asarray(list(frames), np.int64)
    order = np.lexsort((obs.camera, obs.frame))
    f_sorted, c_sorted, xy_sorted = obs.frame[order], obs.camera[order], obs.xy[order]
    points, residuals = [], {c.name: [] for c in cams}
    for k, f in enumerate(frames):
        a, b = np.searchsorted(f_sorted, [f, f + 1])
        cam, xy = c_sorted[a:b], xy_sorted[a:b]
        per_camera = [xy[cam == ci] for ci in range(len(cams))]
        p3 = reconstruct_frame(prepared, per_camera, **options)
        points.append(p3)
        for ci, c in enumerate(cams):
            used = p3.indices[:, ci] >= 0
            if np.any(used):
                d = c.project(p3.xyz[used]) - per_camera[ci][p3.indices[used, ci]]
                residuals[c.name].append(np.linalg.norm(d, axis=1))
        if progress is not None:
            progress(k + 1, len(frames))
    take = take_from_points([p.xyz for p in points], [p.residual for p in points],
                            [p.cameras for p in points], rate=rate, markerset=markerset,
                            figure=figure, tracking=TRACKING if tracking is None else tracking)
    residuals = {n: np.concatenate(r) if r else np.zeros(0) for n, r in residuals.items()}
    return Reconstruction(take, frames, points, residuals)


def _labelled_xyz(take, labels) -> np.ndarray:
    """``(F, len(labels), 3)``: the take's columns of ``labels``, NaN where absent."""
    out = np.full((take.n_frames, len(labels), 3), np.nan)
    where = {label: k for k, label in enumerate(take.labels)}
    for j, label in enumerate(labels):
        if label in where:
            out[:, j] = take.xyz[:, where[label]]
    return out


def solve_bones(take, figure, markerset, mapping, *, gate_m: float = 0.006, passes: int = 3,
                max_spline_gap: int = 5):
    """Gap-filled markers solved onto the figure's skeleton.

    The rig is calibrated on the marker set's nominal positions in the rest pose (the
    figure's static pose, whose bone transforms are the rest frames). The marker sample
    that fits its rigid bone worst, by more than ``gate_m`` (a wrong label, or a gap filled
    across one; :func:`_rigid_outliers`), is dropped, for ``passes`` rounds; a bone left with
    fewer than three markers on a frame is not solved there (the solution says so rather
    than posing it from inconsistent markers). Gaps of up
    to ``max_spline_gap`` frames are bridged by splines (longer ones by the segment's rigid
    body, :func:`core.gaps.fill_gaps`): over 10 frames (0.1 s) a spline through a swinging
    arm's marker strays by centimetres, which a three-marker bone's fit cannot detect.

    Returns
    -------
    solution : core.rig.Solution
    filled : core.take.Take
        The gap-filled take the bones were solved from.
    """
    from ..figure import static_pose
    from ..gaps import fill_gaps
    from ..markerset import markers_world
    from ..rig import Skeleton, calibrate, solve

    filled = fill_gaps(take, markerset, figure=figure, max_spline_gap=max_spline_gap)
    skeleton = Skeleton.from_figure(figure)
    labels = list(markerset.names)
    static = markers_world(markerset, figure, static_pose(figure).transforms)[0]
    cal = calibrate(mapping, skeleton, labels, static)
    xyz = _labelled_xyz(filled, labels)
    for _ in range(passes):
        bad = _rigid_outliers(cal, xyz, gate_m)
        if not bad.any():
            break
        xyz[bad] = np.nan
    return solve(cal, xyz), filled


def _rigid_outliers(cal, xyz, gate_m: float) -> np.ndarray:
    """``(F, K)`` bool: at most one sample per rigid bone and frame, the one that fits the
    bone worst. With four or more of its markers present: the marker without which the
    others fit the bone best (:func:`core.rig.solve.kabsch`), if that fit puts it more than
    ``gate_m`` off. With three: the marker whose distances to both others
    are more than ``gate_m`` off their nominal values (the calibrated local positions')."""
    from ..rig.solve import kabsch

    bad = np.zeros(xyz.shape[:2], bool)
    for bone in cal.mapping.bones:
        if bone.solve != "rigid":
            continue
        cols, local = np.asarray(cal.columns[bone.bone]), cal.local[bone.bone]
        obs = xyz[:, cols]
        present = np.isfinite(obs).all(axis=2)
        count = present.sum(axis=1)
        miss, rest = np.zeros(present.shape), np.full(present.shape, np.inf)
        for k in range(len(cols)):
            others = obs.copy()
            others[:, k] = np.nan
            R, t, ok = kabsch(local, others)
            pred = np.einsum("fij,kj->fki", R, local) + t[:, None]
            err = np.linalg.norm(pred - obs, axis=2)
            use = ok & present[:, k]
            miss[:, k] = np.where(use, err[:, k], 0.0)
            err[:, k] = np.nan
            rest[:, k] = np.where(use, np.nan_to_num(err, nan=-1.0).max(axis=1), np.inf)
        nominal = np.linalg.norm(local[:, None] - local[None], axis=2)
        d = np.linalg.norm(obs[:, :, None] - obs[:, None], axis=3)
        off = np.abs(np.nan_to_num(d - nominal, nan=0.0)) > gate_m
        three = (count == 3)[:, None] & present & (off.sum(axis=2) == 2)
        worst = np.argmin(rest, axis=1)  # the others fit best without it
        four = (count >= 4) & (miss[np.arange(len(miss)), worst] > gate_m)
        flag = three.copy()
        flag[np.flatnonzero(four), worst[four]] = True
        bad[:, cols] |= flag
    return bad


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
    mine = _labelled_xyz(take, labels)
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
