"""Tracking and labelling speed (frames per second) and quality on synthetic point streams.

Streams from :mod:`core.synth.takes`: the built-in figure walking (40 of its markers; 5 % of
marker-frames hidden in runs of 5–30 frames, ghosts in 1 % of frames), and 150 crossing
pairs (300 markers passing 6 mm apart at 2 m/s).

Baseline, measured in the same run: a frame-to-frame nearest-neighbour linker as simple
open tools build it — a k-d tree (:class:`scipy.spatial.cKDTree`) of the last frame's
points, each new point linked to its nearest one within the same 20 mm gate (first come,
first served), no prediction, no gap bridging. Quality figures: the fraction of track
samples on the track's majority marker (purity), and labels right on the marker-frames
(:func:`core.synth.takes.label_score`) beside the issue's 99.5 % target. Times are the best
of two runs.

Every point kept (issue 16): three scenes of :mod:`core.synth.tracking_scenes` seen by a
synthetic 4-camera ring and reconstructed (:func:`core.session.takes.reconstruct_take`, the
path of ``primas reconstruct``): the walking figure with its marker set (20 % of the images
occluded), the figure with props at 10 and 25 m/s, and 21 body keypoints with the jitter of
a markerless model at 60 Hz (no marker set). Figures: samples written ÷ points
reconstructed (target exactly 1; before: 0.9986, 0.958 and 0.830), the take's trajectories
beside the scene's points, and the share of samples on trajectories of 30 frames or more.

Usage: ``.venv/bin/python benchmarks/bench_tracking.py`` (or ``run_all.py tracking``).
"""

from __future__ import annotations

import time

import numpy as np
from scipy.spatial import cKDTree

from core.rig.figure import load_figure
from core.rig.markerset import load_markerset
from core.session.takes import reconstruct_take
from core.synth.takes import crossing_stream, label_score, walking_stream
from core.synth.tracking_scenes import keypoint_walk, marker_walk, observe_scene, prop_walk
from core.track.labelling import label_tracks
from core.track.takes import labelled_take
from core.track.tracking import track

DROPPED = ("LFHD", "RFHD", "LBHD", "RBHD", "LFIN", "RFIN")  # 46 - 6 = 40 markers
GATE = 0.02


def _nearest_linker(frames):
    """Baseline: link each point to the nearest point of the previous frame within GATE."""
    ids, prev_ids, prev, next_id = [], np.zeros(0, int), np.zeros((0, 3)), 0
    for pts in frames:
        out = np.full(len(pts), -1)
        if len(prev) and len(pts):
            dist, j = cKDTree(prev).query(pts, distance_upper_bound=GATE)
            taken = set()
            for i in np.argsort(dist):
                if np.isfinite(dist[i]) and j[i] not in taken:
                    taken.add(j[i])
                    out[i] = prev_ids[j[i]]
        new = out < 0
        out[new] = next_id + np.arange(new.sum())
        next_id += int(new.sum())
        ids.append(out)
        prev, prev_ids = pts, out
    return ids


def _impurity_of_ids(stream, ids):
    """Samples of real markers on a track whose majority is another marker (or a ghost);
    points on no track (id -1) are left out."""
    pairs = np.concatenate([np.stack([i, s], 1) for i, s in zip(ids, stream.source,
                                                                  strict=True)])
    pairs = pairs[pairs[:, 0] >= 0]
    pairs = pairs[np.argsort(pairs[:, 0], kind="stable")]
    starts = np.flatnonzero(np.diff(pairs[:, 0], prepend=-1))
    bad = 0
    for a, b in zip(starts, np.append(starts[1:], len(pairs)), strict=True):
        src = pairs[a:b, 1]
        major = np.bincount(src + 1).argmax() - 1
        bad += int(np.count_nonzero((src != major) & (src >= 0)))
    return bad


def _impurity_of_tracks(stream, tracks):
    ids = []
    for f in range(len(stream)):
        out = np.full(len(stream.xyz[f]), -1)
        on = tracks.point[f] >= 0
        out[tracks.point[f, on]] = tracks.track[f, on]
        ids.append(out)
    return _impurity_of_ids(stream, ids)


def _timed(fn, repeat=2):
    best, result = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t)
    return best, result


def main() -> list[dict]:
    rows = []
    markerset, figure = load_markerset(), load_figure()
    walking = walking_stream(1500, seed=1, missing=DROPPED)
    crossing = crossing_stream(200, pairs=150, closest=0.006, speed=2.0, seed=2)
    for name, stream in (("walk 40 markers", walking), ("crossing 300 markers", crossing)):
        n = len(stream)
        t_ours, tracks = _timed(lambda s=stream: track(s.xyz, rate=s.rate))
        t_base, ids = _timed(lambda s=stream: _nearest_linker(s.xyz))
        rows.append(dict(stage=f"track {name}", figure="frames/s", value=n / t_ours,
                         baseline=n / t_base, ratio=t_base / t_ours,
                         unit="frames/s (baseline: k-d tree nearest linker)"))
        bad, bad_base = _impurity_of_tracks(stream, tracks), _impurity_of_ids(stream, ids)
        rows.append(dict(stage=f"track {name}", figure="swapped samples", value=bad,
                         baseline=bad_base, ratio=bad / max(bad_base, 1),
                         unit="marker samples on another marker's track (baseline: linker)"))
    tracks = track(walking.xyz, rate=walking.rate)
    t_label, labels = _timed(lambda: label_tracks(tracks, markerset, figure))
    take = labelled_take(tracks, labels, markerset)
    right = label_score(walking, take.select_markers(walking.labels).xyz).mean()
    n = len(walking)
    rows += [
        dict(stage="label walk 40 markers", figure="frames/s", value=n / t_label,
             baseline=1000.0, ratio=n / t_label / 1000.0, unit="frames/s (budget: 1000)"),
        dict(stage="label walk 40 markers", figure="labels right", value=100 * right,
             baseline=99.5, ratio=right / 0.995, unit="% marker-frames (target: 99.5)"),
    ]
    return rows + _kept(markerset, figure)


def _kept(markerset, figure) -> list[dict]:
    """Samples written ÷ points reconstructed on the three scenes of issue 16."""
    scenes = (
        ("walk 46 markers", marker_walk(300, rate=100.0, seed=3), markerset, {"occlusion": 0.2}),
        ("props 10, 25 m/s", prop_walk(300, rate=100.0, seed=3), markerset,
         {"occlusion": 0.05}),
        ("jitter 21 keypoints", keypoint_walk(600, seed=1), None, {"radius": 7.0}),
    )
    rows = []
    for name, scene, ms, options in scenes:
        rig, obs = observe_scene(scene, **options)
        rec = reconstruct_take(rig, obs, range(len(scene.truth)), rate=scene.rate,
                               markerset=ms, figure=figure if ms is not None else None,
                               tracking={}, image_residuals=False)
        points = sum(len(p.xyz) for p in rec.points)
        length = rec.take.valid().sum(axis=0)
        rows += [
            dict(stage=f"keep {name}", figure="written / reconstructed",
                 value=length.sum() / points, baseline=1.0,
                 ratio=length.sum() / points, unit="samples ÷ points (target: exactly 1)"),
            dict(stage=f"keep {name}", figure="trajectories", value=rec.take.n_markers,
                 baseline=scene.truth.shape[1], ratio=rec.take.n_markers / scene.truth.shape[1],
                 unit="columns of the take (baseline: points of the scene)"),
            dict(stage=f"keep {name}", figure="on long trajectories",
                 value=100 * length[length >= 30].sum() / length.sum(), baseline=100.0,
                 ratio=length[length >= 30].sum() / length.sum(),
                 unit="% of samples on trajectories of >= 30 frames"),
        ]
    return rows


if __name__ == "__main__":
    from run_all import format_table

    print(format_table(main()))
