"""Replay files of a simulated capture, for live-capture tests and benchmarks.

A *replay file* holds one camera's precomputed marker centres, a CSV with the header
``frame,x,y`` and one row per marker image (pixels, OpenCV convention); a frame without
markers has no rows. ``primas node --source replay:FILE.csv`` plays it at a given rate.

:func:`live_scene` makes the files of the built-in figure walking
(:func:`core.synth.gait.walk`) with its marker set (:data:`core.rig.markerset.DEFAULT_MARKERSET`),
seen by the ring of :func:`core.synth.point_scenes.capture_rig`, with Gaussian centre noise,
so that the host's reconstructions and labels can be compared with the true positions.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..camera.model import CameraSet
from ..errors import InputError
from ..formats.calibration_toml import save_calibration
from ..formats.files import atomic_write
from ..rig.figure import load_figure
from ..rig.markerset import DEFAULT_MARKERSET, load_markerset, markers_world
from .gait import walk
from .point_scenes import capture_rig
from .rigs import observe

__all__ = ["LiveScene", "live_scene", "write_replay", "write_marker_video", "HIDDEN_FOR_40"]

#: Markers left out of the 46 of ``primas_body`` to leave 40: the one-marker hands and toes
#: (fingers, halluces) and one each of the four-marker trunk and head (every rigid segment
#: keeps three, so it can still be labelled and solved).
HIDDEN_FOR_40 = ("LFIN", "RFIN", "LHLX", "RHLX", "STRN", "RBHD")


def write_replay(path, frames, points) -> Path:
    """Write one camera's centres as a replay CSV.

    Parameters
    ----------
    frames : (F,) int
        Frame numbers.
    points : sequence of (N_f, 2) array_like
        Centres of each frame (pixels).
    """
    path = Path(path)
    if len(frames) != len(points):
        raise InputError(f"need one point array per frame number; got {len(frames)} frames "
                         f"and {len(points)} arrays")
    rows = [np.column_stack([np.full(len(p), f), np.asarray(p, np.float64).reshape(-1, 2)])
            for f, p in zip(frames, points, strict=True)]
    table = np.vstack(rows) if rows else np.zeros((0, 3))
    with atomic_write(path, encoding="ascii") as out:
        out.write("frame,x,y\n")
        for f, x, y in table.tolist():
            out.write(f"{int(f)},{x:.4f},{y:.4f}\n")
    return path


def write_marker_video(path, centres, *, size=(640, 480), radius: float = 3.0,
                       fps: float = 100.0, fourcc: str = "FFV1", noise: float = 0.0,
                       seed: int = 0) -> Path:
    """Render marker disks (:func:`core.synth.disks.render_disks`, 8 bits) into a grey
    video written with ``cv2.VideoWriter`` (``FFV1``: lossless).

    Parameters
    ----------
    centres : sequence of (K_f, 2) array_like
        True disk centres of each frame (pixels).
    size : (int, int)
        ``(W, H)``.
    """
    import cv2

    from .disks import render_disks

    path = Path(path)
    w, h = size
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), float(fps), (w, h),
                             isColor=False)
    if not writer.isOpened():
        raise InputError(f"OpenCV cannot write {fourcc} video to {path}; try fourcc='MJPG'")
    rng = np.random.default_rng(seed)
    try:
        for xy in centres:
            writer.write(render_disks((h, w), np.asarray(xy, float).reshape(-1, 2), radius,
                                      noise=noise, rng=rng))
    finally:
        writer.release()
    return path


@dataclass(frozen=True, eq=False)
class LiveScene:
    """Replay files of a simulated walk with their truth.

    Attributes
    ----------
    rig : CameraSet
    calibration : Path
        The rig saved as calibration TOML.
    markerset : Path
        The marker-set file of the labels.
    replays : list of Path
        One replay CSV per camera, in calibration order.
    truth : (F, K, 3) float64
        True positions of the marker set's markers (NaN for hidden markers).
    names : tuple of str
        The marker set's labels (K).
    rate : float
    """

    rig: CameraSet
    calibration: Path
    markerset: Path
    replays: list
    truth: np.ndarray
    names: tuple
    rate: float


def live_scene(folder, n_frames: int, *, n_cameras: int = 6, rate: float = 100.0,
               hidden=HIDDEN_FOR_40, sigma_px: float = 0.05, turn: float | None = None,
               walk_options: dict | None = None, seed: int = 0) -> LiveScene:
    """Write the calibration and one replay per camera of ``n_frames`` of walking.

    Parameters
    ----------
    folder : str or Path
        Created if needed; gets ``calibration.toml`` and ``cam<i>.csv``.
    n_frames : int
    n_cameras : int
    rate : float
        Frames per second of the walk.
    hidden : sequence of str
        Marker labels left out (default: 6 of 46, leaving 40).
    sigma_px : float
        Gaussian centre noise per axis (px).
    turn : float, optional
        Heading change over the take (degrees); default ``0.64`` per frame at 100 Hz
        (about a circle every 5.6 s), so that long takes wind round instead of leaving.
        The camera ring (:func:`core.synth.point_scenes.capture_rig`) is sized to the path: its
        floor square is the path's extent plus 1 m, so every camera sees every marker.
    walk_options : dict, optional
        Passed to :func:`core.synth.gait.walk` instead of the winding turn (``{}``: the
        default walk, as ``primas.build_figure`` bakes it).
    seed : int
    """
    if n_frames < 1:
        raise InputError(f"n_frames must be >= 1; got {n_frames}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    markerset, figure = load_markerset(), load_figure()
    if walk_options is None:
        turn = 0.64 * n_frames * 100.0 / rate if turn is None else float(turn)
        walk_options = dict(turn=turn, turn_start=0.0, turn_end=1.0)
    motion = walk(figure, frames=n_frames, rate=rate, seed=seed, **walk_options)
    truth = markers_world(markerset, figure, motion.transforms).copy()
    extent = float(np.abs(truth[..., :2]).max())
    rig = capture_rig(n_cameras, volume=max(4.0, 2 * extent + 1.0), seed=seed)
    for name in hidden:
        truth[:, markerset.index(name)] = np.nan
    obs = observe(rig, truth, sigma_px=sigma_px, seed=seed)
    calibration = folder / "calibration.toml"
    save_calibration(calibration, rig)
    rng = np.random.default_rng(seed)
    replays = []
    for c in range(n_cameras):
        mine = obs.camera == c
        frame, xy = obs.frame[mine], obs.xy[mine]
        bounds = np.searchsorted(frame, np.arange(n_frames + 1))
        points = [rng.permutation(xy[bounds[f]:bounds[f + 1]]) for f in range(n_frames)]
        replays.append(write_replay(folder / f"cam{c}.csv", np.arange(n_frames), points))
    return LiveScene(rig, calibration, Path(DEFAULT_MARKERSET), replays, truth,
                     tuple(markerset.names), float(rate))
