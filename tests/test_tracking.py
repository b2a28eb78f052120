"""Tracker: identity over frames, ambiguities, births and deaths, on synthetic point streams."""

import numpy as np
import pytest

from core.errors import InputError
from core.synth.takes import crossing_stream, track_sources, walking_stream
from core.track.tracking import Tracker, track


def _majority_purity(sources, tracks):
    """Fraction of track samples that come from each track's majority marker."""
    seen = sources > -2
    ids, src = tracks.track[seen], sources[seen]
    good = sum(np.bincount(src[ids == t] + 1).max() for t in np.unique(ids))
    return good / len(src)


@pytest.mark.parametrize("model", ["velocity", "acceleration"])
def test_crossing_pairs_keep_their_identities(model):
    stream = crossing_stream(200, pairs=6, closest=0.006, speed=2.0, seed=3)
    tracks = track(stream.xyz, rate=stream.rate, model=model)
    sources = track_sources(stream, tracks.point)
    assert len(tracks) == len(stream.labels)  # no track broken at the meeting
    for k in range(len(tracks)):
        seen = sources[:, k][sources[:, k] > -2]
        assert len(np.unique(seen)) == 1, f"track {k} holds markers {np.unique(seen)}"
        assert len(seen) == len(stream)


def test_walking_tracks_are_pure_and_ghosts_stay_off():
    stream = walking_stream(1000, seed=11, ghost_frames=0.03)
    tracks = track(stream.xyz, stream.residual, stream.cameras, rate=stream.rate)
    sources = track_sources(stream, tracks.point)
    assert _majority_purity(sources, tracks) > 0.9999
    assert tracks.n_lanes < 0.5 * len(tracks)  # tracks after occlusions share lanes
    for t in range(len(tracks)):  # each track in its lane from its first to its last frame
        span = tracks.track[tracks.first[t]:tracks.last[t] + 1, tracks.lane[t]]
        assert np.all(span == tracks.ids[t])
    on_tracks = np.count_nonzero(sources == -1)
    assert stream.n_ghosts > 50
    assert on_tracks <= 0.02 * stream.n_ghosts
    # every visible marker-frame is on some track, but for the frames ghosts steal
    covered = np.count_nonzero(sources >= 0)
    assert covered >= stream.visible.sum() - on_tracks - 5
    # residuals and camera counts travel with the points
    f, k = np.argwhere(tracks.valid())[0]
    assert tracks.residual[f, k] == stream.residual[f][tracks.point[f, k]]
    assert tracks.cameras[f, k] == stream.cameras[f][tracks.point[f, k]]


def _line(frames, start, velocity, rate=100.0):
    return np.asarray(start) + np.arange(frames)[:, None] * np.asarray(velocity) / rate


def test_ghost_next_to_a_marker_loses_to_the_track():
    path = _line(20, [0.0, 0.0, 1.0], [1.5, 0.0, 0.0])
    tracker = Tracker(rate=100.0)
    for f in range(10):
        tracker.step(path[f:f + 1])
    ghost = path[10] + [0.0, 0.006, 0.0]  # a stray intersection 6 mm beside the marker
    ids = tracker.step(np.array([ghost, path[10]]))
    assert ids[1] >= 0 and ids[0] == -1


def test_births_need_confirmation_and_short_occlusions_keep_the_id():
    path = _line(40, [0.0, 0.0, 1.0], [0.0, 1.0, 0.5])
    tracker = Tracker(rate=100.0, confirm=3, max_gap=5)
    ids = [tracker.step(path[f:f + 1])[0] for f in range(5)]
    assert ids[:2] == [-1, -1] and ids[2] >= 0 and ids[3] == ids[4] == ids[2]
    for _ in range(4):  # hidden for 4 frames
        assert len(tracker.step(np.zeros((0, 3)))) == 0
    assert tracker.step(path[9:10])[0] == ids[2]
    for _ in range(7):  # hidden longer than max_gap: the track dies
        tracker.step(np.zeros((0, 3)))
    assert tracker.step(path[17:18], include_tentative=True)[0] not in (-1, ids[2])
    assert len(tracker.ids) == 0  # the new one is still tentative


def test_online_steps_match_offline_tracks():
    stream = walking_stream(200, seed=5)
    tracks = track(stream.xyz, rate=stream.rate)
    tracker = Tracker(rate=stream.rate)
    for f, pts in enumerate(stream.xyz):
        ids = tracker.step(pts)
        for row in np.flatnonzero(ids >= 0):
            lane = tracks.lane[np.searchsorted(tracks.ids, ids[row])]
            assert tracks.track[f, lane] == ids[row] and tracks.point[f, lane] == row


def test_bad_input_and_empty_frames():
    tracker = Tracker(rate=100.0)
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        tracker.step(np.zeros((4, 2)))
    with pytest.raises(InputError, match="rate"):
        Tracker(rate=0.0)
    with pytest.raises(InputError, match="model"):
        Tracker(rate=100.0, model="kalman")
    assert tracker.step(np.zeros((0, 3))).shape == (0,)
    ids = tracker.step(np.array([[np.nan, 0.0, 0.0], [0.0, 0.0, 1.0]]), include_tentative=True)
    assert ids[0] == -1 and ids[1] >= 0
    tracks = track([np.zeros((0, 3))] * 3, rate=100.0)
    assert tracks.xyz.shape == (3, 0, 3)
