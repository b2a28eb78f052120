"""Takes of a session: reconstruction, tracking and labelling of a performance, and the
bone solve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..formats.observations_csv import Observations2D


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
"""The tracker's settings for the demo (:class:`core.track.tracking.Tracker`): a marker hidden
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
    from ..reconstruct.frame import reconstruct_frame
    from ..reconstruct.geometry import prepare_cameras
    from ..track.takes import take_from_points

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


def labelled_xyz(take, labels) -> np.ndarray:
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
    body, :func:`core.track.gaps.fill_gaps`): over 10 frames (0.1 s) a spline through a swinging
    arm's marker strays by centimetres, which a three-marker bone's fit cannot detect.

    Returns
    -------
    solution : core.rig.Solution
    filled : core.take.Take
        The gap-filled take the bones were solved from.
    """
    from ..rig import Skeleton, calibrate, solve
    from ..rig.figure import static_pose
    from ..rig.markerset import markers_world
    from ..track.gaps import fill_gaps

    filled = fill_gaps(take, markerset, figure=figure, max_spline_gap=max_spline_gap)
    skeleton = Skeleton.from_figure(figure)
    labels = list(markerset.names)
    static = markers_world(markerset, figure, static_pose(figure).transforms)[0]
    cal = calibrate(mapping, skeleton, labels, static)
    xyz = labelled_xyz(filled, labels)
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
