"""Synthetic streams of unlabelled 3-D points with ground truth, for tracking and labelling.

A *point stream* is what reconstruction hands to tracking: per frame an unordered ``(N_f, 3)``
array of points (metres), their residuals (px) and camera counts. The streams here come with
the truth: which marker each point is (or ``-1`` for a ghost), the true marker positions and
which markers were hidden.

* :func:`walking_stream` — the built-in figure's walk (:func:`core.synth.gait.walk`) with its
  marker set: Gaussian noise, markers hidden for runs of frames (self-occlusion), markers
  missing for the whole take, and ghost points, both near real markers (the stray
  intersections of section 5.1 of the paper) and anywhere in the volume.
* :func:`crossing_stream` — swap bait: pairs of markers whose paths pass within a few
  millimetres of each other at walking speeds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..rig.figure import load_figure
from ..rig.markerset import load_markerset, markers_world
from .gait import walk

__all__ = ["PointStream", "walking_stream", "crossing_stream", "hide_runs", "label_score",
           "track_sources"]


@dataclass(frozen=True, eq=False)
class PointStream:
    """Unlabelled 3-D points per frame with their ground truth.

    Attributes
    ----------
    rate : float
        Frames per second.
    xyz : list of (N_f, 3) float64
        The points of each frame in random order (metres).
    residual : list of (N_f,) float64
        Reprojection residual of each point (px).
    cameras : list of (N_f,) int64
        Number of cameras that saw each point.
    source : list of (N_f,) int64
        The marker each point is (index into ``labels``), ``-1`` for a ghost.
    truth : (F, M, 3) float64
        True marker positions (noise-free), also where hidden.
    visible : (F, M) bool
        True where the marker is among the frame's points.
    labels : tuple of str
        Marker names (M of them).
    """

    rate: float
    xyz: list
    residual: list
    cameras: list
    source: list
    truth: np.ndarray
    visible: np.ndarray
    labels: tuple

    def __len__(self) -> int:
        return len(self.xyz)

    @property
    def n_ghosts(self) -> int:
        return int(sum(np.count_nonzero(s < 0) for s in self.source))


def hide_runs(shape, fraction: float, run=(5, 30), *, rng) -> np.ndarray:
    """A ``(F, M)`` bool mask hiding ``fraction`` of the samples in runs of frames.

    Runs of a random marker, start and length (uniform in ``run``, inclusive) are added until
    the hidden fraction is reached; runs may overlap, so some gaps are longer than ``run[1]``.
    """
    n_frames, n_markers = shape
    if not 0.0 <= fraction < 1.0:
        raise InputError(f"the hidden fraction must be in [0, 1); got {fraction}")
    lo, hi = int(run[0]), int(run[1])
    if not 1 <= lo <= hi:
        raise InputError(f"run must be (shortest, longest) frames with 1 <= shortest <= "
                         f"longest; got {run}")
    hidden = np.zeros(shape, bool)
    target = fraction * hidden.size
    while hidden.sum() < target:
        length = int(rng.integers(lo, hi + 1))
        start = int(rng.integers(0, max(1, n_frames - length)))
        hidden[start:start + length, int(rng.integers(n_markers))] = True
    return hidden


def _assemble(truth, visible, *, noise, ghost_frames, ghosts_near, ghost_distance, rng,
              volume, rate, labels):
    n_frames = truth.shape[0]
    noisy = truth + rng.normal(0.0, noise, truth.shape)
    xyz, residual, cameras, source = [], [], [], []
    for f in range(n_frames):
        idx = np.flatnonzero(visible[f])
        pts = [noisy[f, idx]]
        src = [idx]
        if ghost_frames > 0 and rng.random() < ghost_frames and len(idx):
            near = rng.choice(idx, size=min(ghosts_near, len(idx)), replace=False)
            direction = rng.normal(size=(len(near), 3))
            direction /= np.linalg.norm(direction, axis=1, keepdims=True)
            dist = rng.uniform(*ghost_distance, size=(len(near), 1))
            far = rng.uniform(volume[0], volume[1], size=(1, 3))
            pts += [truth[f, near] + dist * direction, far]
            src += [np.full(len(near) + 1, -1)]
        p, s = np.concatenate(pts), np.concatenate(src)
        order = rng.permutation(len(p))
        xyz.append(p[order])
        source.append(s[order].astype(np.int64))
        residual.append(np.where(s[order] < 0, rng.uniform(0.3, 1.0, len(p)),
                                 rng.uniform(0.02, 0.2, len(p))))
        cameras.append(np.where(s[order] < 0, 2, rng.integers(2, 7, len(p))).astype(np.int64))
    return PointStream(float(rate), xyz, residual, cameras, source, truth, visible,
                       tuple(labels))


def walking_stream(frames: int = 1000, *, rate: float = 100.0, seed: int = 0,
                   noise: float = 3e-4, hidden: float = 0.05, run=(5, 30),
                   ghost_frames: float = 0.01, ghosts_near: int = 2,
                   ghost_distance=(0.008, 0.03), missing=(), markerset=None,
                   figure=None) -> PointStream:
    """The built-in figure walking (with its turn), as unlabelled noisy points with ghosts.

    Parameters
    ----------
    frames : int
    rate : float
        Frames per second.
    seed : int
        Seeds the walk's phase and every random choice here.
    noise : float
        Standard deviation of the Gaussian noise on each coordinate (metres).
    hidden : float
        Fraction of the marker-frames hidden, in runs of ``run`` frames (see
        :func:`hide_runs`).
    ghost_frames : float
        Fraction of the frames that carry ghosts: ``ghosts_near`` points at a distance in
        ``ghost_distance`` (metres) from random visible markers, plus one anywhere in the
        volume around the walk.
    missing : sequence of str
        Markers absent from the whole take.
    markerset, figure : optional
        Default: the built-in ``primas_body`` set on the built-in figure.

    Returns
    -------
    PointStream
    """
    markerset = load_markerset() if markerset is None else markerset
    figure = load_figure() if figure is None else figure
    rng = np.random.default_rng(seed)
    motion = walk(figure, frames=frames, rate=rate, seed=seed)
    truth = markers_world(markerset, figure, motion.transforms)
    visible = ~hide_runs(truth.shape[:2], hidden, run, rng=rng)
    for name in missing:
        visible[:, markerset.index(name)] = False
    flat = truth.reshape(-1, 3)
    volume = (flat.min(axis=0) - 0.3, flat.max(axis=0) + 0.3)
    return _assemble(truth, visible, noise=noise, ghost_frames=ghost_frames,
                     ghosts_near=ghosts_near, ghost_distance=ghost_distance, rng=rng,
                     volume=volume, rate=rate, labels=markerset.names)


def crossing_stream(frames: int = 200, *, pairs: int = 4, rate: float = 100.0,
                    closest: float = 0.006, speed: float = 1.5, seed: int = 0,
                    noise: float = 3e-4) -> PointStream:
    """Swap bait: ``pairs`` pairs of markers on curved paths passing ``closest`` apart.

    Each pair meets at the middle of the take, one marker moving at ``speed`` (m/s) along
    +x and curving up, the other at the same speed along a direction 40–140° away and
    curving down, so at the meeting the markers are ``closest`` metres apart and their
    relative speed is up to twice ``speed``. Pairs are 0.5 m apart from each other.
    """
    if closest <= 0 or speed <= 0:
        raise InputError(f"closest and speed must be > 0; got {closest}, {speed}")
    rng = np.random.default_rng(seed)
    t = (np.arange(frames) - frames / 2) / rate
    truth = np.zeros((frames, 2 * pairs, 3))
    for k in range(pairs):
        centre = np.array([0.5 * k, 0.0, 1.0])
        angle = np.radians(rng.uniform(40, 140))
        da = np.array([1.0, 0.0, 0.0])
        db = np.array([np.cos(angle), np.sin(angle), 0.0])
        bend = rng.uniform(1.0, 4.0)  # m/s^2 curvature of the paths
        up = np.array([0.0, 0.0, 1.0])
        truth[:, 2 * k] = centre + speed * t[:, None] * da + 0.5 * bend * t[:, None] ** 2 * up
        truth[:, 2 * k + 1] = (centre + closest * up + speed * t[:, None] * db
                               - 0.5 * bend * t[:, None] ** 2 * up)
    visible = np.ones(truth.shape[:2], bool)
    labels = [f"P{k // 2}{'ab'[k % 2]}" for k in range(2 * pairs)]
    return _assemble(truth, visible, noise=noise, ghost_frames=0.0, ghosts_near=0,
                     ghost_distance=(0.0, 0.0), rng=rng, volume=(np.zeros(3), np.ones(3)),
                     rate=rate, labels=labels)


def label_score(stream: PointStream, xyz, *, within: float = 0.005) -> np.ndarray:
    """Which labelled marker-frames of an output are right.

    Parameters
    ----------
    stream : PointStream
    xyz : (F, M, 3) array_like
        The output's positions for the stream's M markers, in ``stream.labels`` order
        (NaN where it has none), e.g. ``take.select_markers(stream.labels).xyz``.
    within : float
        A visible marker-frame is right when the output is the frame's point nearest the
        true marker and that point is within ``within`` metres of it.

    Returns
    -------
    (F, M) bool
        Right samples; where the marker was hidden, right only if the output has nothing.
    """
    xyz = np.asarray(xyz, np.float64)
    if xyz.shape != stream.truth.shape:
        raise InputError(f"xyz must be (F, M, 3) = {stream.truth.shape}; got {xyz.shape}")
    out = np.zeros(stream.visible.shape, bool)
    for f, pts in enumerate(stream.xyz):
        has = np.isfinite(xyz[f, :, 0])
        if not len(pts):
            out[f] = ~has
            continue
        d = np.linalg.norm(pts[None] - stream.truth[f][:, None], axis=2)
        near = np.argmin(d, axis=1)
        ok = d[np.arange(len(near)), near] < within
        same = np.all(xyz[f] == pts[near], axis=1)
        out[f] = np.where(stream.visible[f], has & same & ok, ~has)
    return out


def track_sources(stream: PointStream, point) -> np.ndarray:
    """``(F, T)`` source marker of each track's point (-1 ghost, -2 where not seen).

    ``point`` is :attr:`core.track.tracking.Tracks.point`, the row of each track's point in the
    frame's input.
    """
    point = np.asarray(point)
    out = np.full(point.shape, -2, np.int64)
    for f, src in enumerate(stream.source):
        on = point[f] >= 0
        out[f, on] = src[point[f, on]]
    return out
