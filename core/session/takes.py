"""Takes of a session: reconstruction, tracking and labelling of a performance, and the
bone solve.

* :func:`reconstruct_take` — the frames of 2-D observations matched, intersected, tracked
  and labelled;
* :func:`reconstruct_recording` — a recording's observations file and its calibration file
  into a written take, gap-filled and low-passed on request (``primas reconstruct``);
* :func:`solve_bones` — a labelled take solved onto the figure's skeleton.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from ..errors import InputError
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
        Camera name → ``(K,)`` reprojection error norms (px) of the reconstructed points
        (empty when not computed).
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
                     figure=None, progress=None, tracking=None, image_residuals: bool = True,
                     **options) -> Reconstruction:
    """Match, intersect, track and label the frames ``frames`` of ``obs``.

    ``cameras`` is the calibration (its order is the observations' camera index);
    ``tracking`` the tracker's options (default :data:`TRACKING`); ``progress(done, total)``
    is called after every frame; ``image_residuals=False`` skips the reprojection errors
    (:attr:`Reconstruction.image_residuals` is then empty; they cost about a tenth of the
    matching time); ``options`` go to :func:`core.reconstruct.reconstruct_frame` (e.g.
    ``gate_px``).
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
        for ci, c in enumerate(cams if image_residuals else ()):
            used = p3.indices[:, ci] >= 0
            if np.any(used):
                d = c.project(p3.xyz[used]) - per_camera[ci][p3.indices[used, ci]]
                residuals[c.name].append(np.linalg.norm(d, axis=1))
        if progress is not None:
            progress(k + 1, len(frames))
    take = take_from_points([p.xyz for p in points], [p.residual for p in points],
                            [p.cameras for p in points], rate=rate, markerset=markerset,
                            figure=figure, tracking=TRACKING if tracking is None else tracking)
    residuals = {n: np.concatenate(r) if r else np.zeros(0) for n, r in residuals.items()
                 if image_residuals}
    return Reconstruction(take, frames, points, residuals)


@dataclass
class RecordingTake:
    """A recording reconstructed into a take (:func:`reconstruct_recording`).

    Attributes
    ----------
    take : core.take.Take
        The trajectories as written: tracked, labelled with a marker set, gap-filled and
        low-passed as asked; row ``i`` is the recording's frame ``take.first_frame + i``.
    reconstruction : Reconstruction
        The per-frame points and the take before gap filling and low-pass.
    matching_s : float
        Seconds of matching and intersecting the frames.
    total_s : float
        Seconds from the first frame's matching to the written file (reading excluded).
    """

    take: object
    reconstruction: Reconstruction
    matching_s: float
    total_s: float

    @property
    def n_frames(self) -> int:
        return len(self.reconstruction.frames)

    @property
    def n_points(self) -> int:
        """3-D points reconstructed over all frames, before tracking."""
        return sum(len(p.xyz) for p in self.reconstruction.points)

    def summary(self) -> str:
        """One line: frames, points, trajectories (unlabelled ones), the points on them (all,
        before gap filling), residual RMS, speed."""
        from ..track.takes import UNLABELLED

        n, points, take = self.n_frames, self.n_points, self.take
        valid = take.valid()
        res = take.residual[valid] if take.residual is not None else np.zeros(0)
        rms = np.sqrt(np.mean(res**2)) if res.size else float("nan")
        loose = sum(label.startswith(UNLABELLED) for label in take.labels)
        before = self.reconstruction.take.valid().sum()  # before gap filling and low-pass
        return (f"{n} frames, {points} 3-D points ({points / max(n, 1):.1f} per frame), "
                f"{take.n_markers} trajectories ({loose} unlabelled), {before} of the points "
                f"on them ({before / max(points, 1):.1%}), "
                f"residual RMS {rms:.3f} px; matching {self.matching_s:.1f} s "
                f"({n / max(self.matching_s, 1e-9):.0f} frames/s), total {self.total_s:.1f} s")


def _markerset_and_figure(markerset):
    """``(MarkerSet, Figure)`` of a marker set path; ``"builtin"``: the built-in figure's
    marker set and the figure; None: ``(None, None)``."""
    from ..rig.figure import load_figure
    from ..rig.markerset import load_markerset

    if markerset is None:
        return None, None
    if markerset == "builtin":
        return load_markerset(), load_figure()
    return load_markerset(markerset), None


def reconstruct_recording(observations, calibration, out, *, rate: float = 100.0,
                          markerset=None, fill_gaps: int = 0, lowpass: float = 0.0,
                          **options) -> RecordingTake:
    """A recording's 2-D centres into 3-D trajectories, written to ``out``.

    Every frame from the first to the last of the observations (frames without points
    stay empty) is matched and intersected (:func:`reconstruct_take`, with the tracker's
    own defaults), tracked and, with a marker set, labelled; then optionally gap-filled
    and low-passed. The take keeps the recording's frame numbers (``first_frame``) and
    every point reconstructed, as reconstructed (before gap filling and low-pass): the
    labelled ones in their markers' columns, the others as unlabelled trajectories ``*1``,
    ``*2`` … (:mod:`core.track.takes`), however short.

    Parameters
    ----------
    observations : path
        2-D observations CSV (``frame,camera,x,y``, raw pixels, cameras by name).
    calibration : path
        Calibration TOML of every camera the observations name.
    out : path
        The take: ``.c3d`` (mm), ``.trc`` or ``.csv`` (metres), by the extension.
    rate : float
        Frames per second (Hz).
    markerset : path or "builtin", optional
        Marker set TOML for labelling; ``"builtin"``: the built-in figure's (and the figure,
        for hinge markers and rigid gap filling). None: unlabelled trajectories ``*1``,
        ``*2`` … only.
    fill_gaps : int
        Fill gaps up to this many frames by spline, and longer ones rigidly from the
        segment's markers when a marker set is given (:func:`core.track.gaps.fill_gaps`);
        0: off.
    lowpass : float
        Zero-lag Butterworth cutoff (Hz, :func:`core.track.smoothing.lowpass`); 0: off.
    **options
        Of :func:`core.reconstruct.reconstruct_frame` (``matcher``, ``gate_px``,
        ``min_rays``, ...).

    Returns
    -------
    RecordingTake

    Raises
    ------
    InputError
        The observations name a camera the calibration does not hold, hold no row, or no
        3-D point could be reconstructed from them.
    """
    from ..formats.calibration_toml import load_calibration
    from ..formats.markers3d import write_markers
    from ..formats.observations_csv import read_observations
    from ..track import gaps, smoothing

    cameras = load_calibration(calibration)
    obs = read_observations(observations)
    unknown = sorted(set(obs.camera_names) - set(cameras.names))
    if unknown:
        raise InputError(
            f"{observations} has camera(s) {', '.join(unknown)} that {calibration} "
            f"does not calibrate (it has {', '.join(cameras.names)}); use the calibration of "
            "this recording or rename the cameras")
    ms, figure = _markerset_and_figure(markerset)
    obs = obs.reorder_cameras(cameras.names)
    if len(obs.frame) == 0:
        raise InputError(f"{observations} holds no observations (only a header); give the "
                         "2-D centres of the recording (frame,camera,x,y)")
    first, last = int(obs.frame.min()), int(obs.frame.max())
    started = time.perf_counter()
    matched = [started]

    def progress(done, total):
        if done == total:
            matched[0] = time.perf_counter()

    rec = reconstruct_take(cameras, obs, range(first, last + 1), rate=rate, markerset=ms,
                           figure=figure, progress=progress, tracking={},
                           image_residuals=False, **options)
    if not any(len(p.xyz) for p in rec.points):
        raise InputError(
            f"no 3-D point could be reconstructed in any of the {last - first + 1} frames of "
            f"{observations}: a point needs at least {options.get('min_rays', 2)} cameras "
            f"whose rays meet within the gate; check that {calibration} is this recording's "
            "calibration, or raise --gate-px")
    take = replace(rec.take, first_frame=first)
    if fill_gaps:
        take = gaps.fill_gaps(take, ms, figure=figure, max_spline_gap=fill_gaps,
                              rigid=ms is not None)
    if lowpass:
        take = smoothing.lowpass(take, lowpass)
    write_markers(out, take)
    return RecordingTake(take, rec, matched[0] - started, time.perf_counter() - started)


def labelled_xyz(take, labels) -> np.ndarray:
    """``(F, len(labels), 3)``: the take's columns of ``labels``, NaN where absent."""
    from ..rig.drive import select_columns

    return select_columns(take.labels, take.xyz, labels)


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
