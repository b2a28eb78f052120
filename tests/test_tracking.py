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
    # ghosts stay off the confirmed tracks, on short tentative ones of their own
    confirmed = tracks.valid_confirmed()
    on_tracks = np.count_nonzero((sources == -1) & confirmed)
    assert stream.n_ghosts > 50
    assert on_tracks <= 0.02 * stream.n_ghosts
    assert not tracks.confirmed.all() and np.count_nonzero(sources == -1) == stream.n_ghosts
    # every point is on exactly one track; every visible marker-frame on a confirmed one,
    # but for the frames ghosts steal
    assert tracks.valid().sum() == sum(len(p) for p in stream.xyz)
    covered = np.count_nonzero((sources >= 0) & confirmed)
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


def _circle(frames, speed, radius, rate=100.0, centre=(0.0, 0.0, 1.2)):
    angle = speed / radius * np.arange(frames) / rate
    return np.asarray(centre) + radius * np.stack([0 * angle, np.cos(angle),
                                                   np.sin(angle)], axis=1)


def test_the_gate_follows_fast_props():
    """A prop at 10 m/s on a 0.5 m circle (10 cm and 2 cm off the straight line per frame at
    100 Hz) is one track with the defaults; a bat tip at 25 m/s on 1 m (625 m/s²) is one
    track with ``max_speed=30``, its pieces are one-sample tracks without."""
    hand, bat = _circle(200, 10.0, 0.5), _circle(200, 25.0, 1.0, centre=(2.0, 0.0, 1.2))
    frames = [np.array([hand[f], bat[f]]) for f in range(200)]
    tracks = track(frames, rate=100.0)
    held = tracks.track[tracks.point == 0]
    assert len(held) == 200 and len(np.unique(held)) == 1
    assert len(np.unique(tracks.track[tracks.point == 1])) == 200  # unlinked, but kept
    fast = track(frames, rate=100.0, max_speed=30.0)
    assert len(fast) == 2 and fast.confirmed.all()
    tracker = Tracker(rate=100.0)
    for f in range(20):
        tracker.step(hand[f:f + 1])
    assert 0.04 < tracker.gates()[0] < 0.06  # 2.5 × its 2 cm residuals


def test_the_gate_grows_with_jitter_and_stays_bounded():
    """Ten points 30 cm apart at 1 m/s with white noise σ: the gates settle near 2.5 × the
    residual RMS, √18 σ (σ = 5 mm: 5.3 cm), never below ``gate`` nor above ``max_gate``."""
    rng = np.random.default_rng(0)
    path = _line(300, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    rows = np.arange(10)[:, None] * [0.0, 0.3, 0.0]
    for sigma, low, high in ((0.0002, 0.02, 0.02), (0.005, 0.035, 0.07), (0.012, 0.08, 0.1)):
        tracker = Tracker(rate=100.0)
        for f in range(300):
            tracker.step(path[f] + rows + rng.normal(0.0, sigma, (10, 3)))
        gates = tracker.gates()[tracker._hits >= 20]
        assert len(gates) and np.all(gates >= 0.02) and np.all(gates <= 0.1), (sigma, gates)
        assert low - 1e-12 <= np.median(gates) <= high + 1e-12, (sigma, gates)
    with pytest.raises(InputError, match="max_gate"):
        Tracker(rate=100.0, gate=0.05, max_gate=0.02)


def test_a_keypoint_back_from_a_slip_goes_back_to_its_track():
    """A detection slips 3 cm for a frame and comes back 1.2 cm off the prediction: the
    track that knows the keypoint's velocity takes it back before the slip's young track
    (2.1 cm away, but with a gate of 15 cm) may."""
    path = _line(30, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    side = np.array([0.0, 1.0, 0.0])
    frames = [path[f:f + 1].copy() for f in range(30)]
    frames[10] = frames[10] + 0.03 * side
    frames[11] = frames[11] + 0.012 * side
    tracks = track(frames, rate=100.0)
    main = tracks.track[0, tracks.point[0] == 0][0]
    ids = [tracks.track[f, tracks.point[f] == 0][0] for f in range(30)]
    assert ids[:10] == [main] * 10 and ids[11:] == [main] * 19
    assert ids[10] != main and not tracks.confirmed[np.searchsorted(tracks.ids, ids[10])]


def test_jittery_keypoints_keep_long_pure_tracks():
    """21 keypoints with the jitter of a markerless model at 60 Hz (median jump 1.5 cm,
    95th percentile 6.6 cm): with the fixed 2 cm gate only 27 % of the samples were on
    tracks of 30 frames or more, and 13 % on another keypoint's track."""
    from core.synth.tracking_scenes import keypoint_walk

    scene = keypoint_walk(600, seed=1)
    tracks = track(list(scene.truth), rate=scene.rate)
    seen = tracks.point >= 0
    assert seen.sum() == scene.truth.shape[0] * scene.truth.shape[1]
    ids, length = np.unique(tracks.track[seen], return_counts=True)
    assert length[length >= 30].sum() >= 0.85 * seen.sum()
    major = sum(np.bincount(tracks.point[seen][tracks.track[seen] == t]).max() for t in ids)
    assert major >= 0.95 * seen.sum()
