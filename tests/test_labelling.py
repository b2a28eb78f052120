"""Labelling from the marker set's rigid geometry: the walking figure with self-occlusion."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.errors import InputError
from core.rig.figure import load_figure, static_pose
from core.rig.markerset import load_markerset, markers_world
from core.synth.takes import label_score, walking_stream
from core.track.labelling import Labeller, label_tracks
from core.track.rigid_fit import rigid_fit
from core.track.takes import labelled_take
from core.track.tracking import track


@pytest.fixture(scope="module")
def markerset():
    return load_markerset()


@pytest.fixture(scope="module")
def figure():
    return load_figure()


def _run(stream, markerset, figure):
    tracks = track(stream.xyz, stream.residual, stream.cameras, rate=stream.rate)
    labels = label_tracks(tracks, markerset, figure)
    return tracks, labels, labelled_take(tracks, labels, markerset)


def test_rigid_fit_recovers_a_pose_and_never_reflects():
    rng = np.random.default_rng(0)
    local = rng.normal(size=(5, 6, 3))
    r_true = Rotation.random(5, random_state=1).as_matrix()
    t_true = rng.normal(size=(5, 3))
    world = np.einsum("bij,bkj->bki", r_true, local) + t_true[:, None]
    r, t, rms = rigid_fit(local, world)
    assert np.allclose(r, r_true) and np.allclose(t, t_true) and np.all(rms < 1e-12)
    mirrored = world * [-1.0, 1.0, 1.0]
    r, _, rms = rigid_fit(local, mirrored)
    assert np.allclose(np.linalg.det(r), 1.0) and np.all(rms > 0.1)
    weights = np.ones((5, 6))
    world[:, 0] = np.nan  # a missing marker weighs nothing
    weights[:, 0] = 0.0
    r, t, rms = rigid_fit(local, world, weights)
    assert np.allclose(r, r_true) and np.all(rms < 1e-12)
    with pytest.raises(InputError, match="shapes"):
        rigid_fit(local, world[..., :2])


def test_walking_figure_labels_at_least_995_permille(markerset, figure):
    stream = walking_stream(1500, seed=7, hidden=0.05, run=(5, 30), ghost_frames=0.01)
    _, _, take = _run(stream, markerset, figure)
    right = label_score(stream, take.select_markers(stream.labels).xyz)
    assert right.mean() >= 0.995, f"labels right on {right.mean():.4%} of marker-frames"
    # no marker ever carries another marker's point
    wrong_marker = 0
    for f, pts in enumerate(stream.xyz):
        out = take.xyz[f, :len(stream.labels)]
        rows = [np.flatnonzero(np.all(pts == p, axis=1)) for p in out]
        wrong_marker += sum(len(r) and stream.source[f][r[0]] not in (m, -1)
                            for m, r in enumerate(rows))
    assert wrong_marker == 0


def test_closest_marker_pairs_are_never_swapped(markerset, figure):
    stream = walking_stream(1000, seed=8, hidden=0.0, ghost_frames=0.0)
    _, _, take = _run(stream, markerset, figure)
    truth = stream.truth
    d = np.linalg.norm(truth[:, :, None] - truth[:, None], axis=3).min(axis=0)
    d[np.diag_indices_from(d)] = np.inf
    bait = np.argwhere(d < 0.06)  # toe/hallux/MT5 pairs pass within 2–6 cm
    assert len(bait) >= 4
    xyz = take.select_markers(stream.labels).xyz
    for a, b in bait:
        assert np.nanmax(np.linalg.norm(xyz[:, a] - truth[:, a], axis=1)) < 0.003
        assert np.nanmax(np.linalg.norm(xyz[:, b] - truth[:, b], axis=1)) < 0.003


@pytest.mark.parametrize("segment", ["thigh_L", "thigh_R", "shin_L", "shin_R", "upper_arm_L",
                                     "upper_arm_R", "forearm_L", "forearm_R", "foot_L",
                                     "foot_R", "spine3"])
def test_a_lone_segment_is_labelled_and_never_mirrored(markerset, figure, segment):
    """Only one segment's markers, no neighbours: the distances alone decide, and the
    asymmetric placement makes the mirror side's labels fail them."""
    truth = markers_world(markerset, figure, static_pose(figure).transforms)[0]
    idx = markerset.markers_of(segment)
    rng = np.random.default_rng(len(segment))
    pts = truth[idx] @ Rotation.random(random_state=rng).as_matrix().T + rng.normal(size=3)
    order = rng.permutation(len(idx))
    labels = Labeller(markerset).step(np.arange(len(idx)), pts[order])
    assert list(labels) == list(idx[order])


def test_everything_labelled_in_one_frame_in_any_pose(markerset, figure):
    truth = markers_world(markerset, figure, static_pose(figure).transforms)[0]
    rot = Rotation.from_euler("zx", [137.0, 20.0], degrees=True).as_matrix()
    pts = truth @ rot.T + [1.0, -2.0, 0.3]
    order = np.random.default_rng(2).permutation(len(pts))
    labels = Labeller(markerset, figure).step(np.arange(len(pts)), pts[order])
    assert list(labels) == list(order)  # pelvis and head too, not their mirror images


def test_markers_back_after_long_occlusions_get_their_labels(markerset, figure):
    stream = walking_stream(600, seed=9, hidden=0.08, run=(40, 80), ghost_frames=0.0)
    tracks, labels, take = _run(stream, markerset, figure)
    assert len(tracks) > 1.5 * len(stream.labels)  # many markers came back on new tracks
    right = label_score(stream, take.select_markers(stream.labels).xyz)
    assert right.mean() >= 0.995
    assert take.metadata["processing"]["labelling"]["unlabelled_samples"] < 0.002 * right.size


def test_a_missing_marker_and_a_stray_track(markerset, figure):
    stream = walking_stream(400, seed=10, missing=("RBAK", "LTHA"), ghost_frames=0.0)
    stray = np.tile([0.05, 0.0, 2.2], (400, 1))  # a reflection on a lamp
    frames = [np.vstack([pts, stray[f]]) for f, pts in enumerate(stream.xyz)]
    tracks = track(frames, rate=stream.rate)
    labels = label_tracks(tracks, markerset, figure)
    take = labelled_take(tracks, labels, markerset)
    assert take.labels[:len(markerset)] == list(markerset.names)
    extra = take.labels[len(markerset):]
    assert extra == ["*1"]  # the unlabelled trajectory, named as Vicon names them
    assert np.allclose(take.xyz[:, len(markerset)], stray)
    assert not take.valid()[:, markerset.index("RBAK")].any()
    right = label_score(stream, take.select_markers(stream.labels).xyz)
    assert right.mean() >= 0.995
    without = labelled_take(tracks, labels, markerset, keep_unlabelled=False)
    assert without.n_markers == len(markerset)


def test_online_labeller_checks_its_input(markerset):
    labeller = Labeller(markerset)
    with pytest.raises(InputError, match="ids"):
        labeller.step(np.arange(3), np.zeros((4, 3)))
    with pytest.raises(InputError, match="tolerance"):
        Labeller(markerset, tolerance=0.0)
    assert labeller.step(np.zeros(0, int), np.zeros((0, 3))).shape == (0,)


def test_heavy_occlusion_noise_and_ghosts(markerset, figure):
    """1 mm noise, 10 % hidden, ghosts in 5 % of frames: whole segments drop out and come
    back on new tracks at different times, and still no marker gets another's label."""
    stream = walking_stream(1000, seed=2, noise=0.001, hidden=0.10, ghost_frames=0.05)
    _, _, take = _run(stream, markerset, figure)
    xyz = take.select_markers(stream.labels).xyz
    assert label_score(stream, xyz).mean() >= 0.995
    for f, pts in enumerate(stream.xyz):
        for m in np.flatnonzero(np.isfinite(xyz[f, :, 0])):
            row = np.flatnonzero(np.all(pts == xyz[f, m], axis=1))[0]
            assert stream.source[f][row] in (m, -1)


def test_camera_masks_travel_to_the_take_and_a_c3d_file(markerset, figure, tmp_path):
    from core.formats.markers3d import read_markers, write_markers

    stream = walking_stream(120, seed=12, hidden=0.02, ghost_frames=0.0)
    rng = np.random.default_rng(0)
    used = [rng.random((len(p), 8)) < 0.6 for p in stream.xyz]  # (N, C) as Points3D has
    tracks = track(stream.xyz, stream.residual, used, rate=stream.rate)
    f, k = np.argwhere(tracks.valid())[5]
    seen = used[f][tracks.point[f, k]]
    assert tracks.cameras[f, k] == seen.sum()
    assert tracks.camera_mask[f, k] == sum(1 << i for i in range(7) if seen[i])
    take = labelled_take(tracks, label_tracks(tracks, markerset, figure), markerset)
    assert take.camera_mask is not None
    write_markers(tmp_path / "walk.c3d", take)
    back = read_markers(tmp_path / "walk.c3d")
    assert back.labels[:len(markerset)] == list(markerset.names)
    valid = take.valid()
    assert np.array_equal(back.valid(), valid)
    assert np.allclose(back.xyz[valid], take.xyz[valid], atol=1e-5)
    assert np.array_equal(back.camera_mask[valid], take.camera_mask[valid])


@pytest.mark.parametrize("pair", [("LTHI", "LKNE"), ("LASI", "RASI"), ("LTHA", "RTHA")])
def test_swapped_tracks_are_caught_and_relabelled(markerset, figure, pair):
    """The tracker swaps two markers (within a segment, or across the body): the broken
    segment distances drop the labels and the search gives them back right."""
    truth = markers_world(markerset, figure, static_pose(figure, frames=3).transforms)
    labeller = Labeller(markerset, figure)
    ids = np.arange(len(markerset))
    assert list(labeller.step(ids, truth[0])) == list(ids)
    a, b = (markerset.index(name) for name in pair)
    swapped = truth[1].copy()
    swapped[[a, b]] = swapped[[b, a]]  # track a now holds marker b's point and vice versa
    labels = labeller.step(ids, swapped)
    assert labels[a] == b and labels[b] == a
    others = np.setdiff1d(ids, [a, b])
    assert np.array_equal(labels[others], others)


def test_points_to_filled_filtered_take(markerset, figure):
    from core.track.gaps import fill_gaps
    from core.track.smoothing import lowpass
    from core.track.takes import take_from_points

    stream = walking_stream(300, seed=13, hidden=0.03, run=(3, 8), ghost_frames=0.0)
    take = take_from_points(stream.xyz, stream.residual, stream.cameras, rate=stream.rate,
                            markerset=markerset, figure=figure, tracking={"max_gap": 4})
    processing = take.metadata["processing"]
    assert processing["tracking"]["options"] == {"max_gap": 4}
    assert processing["labelling"]["figure"] == figure.name
    done = lowpass(fill_gaps(take, markerset), 10.0)
    assert set(done.metadata["processing"]) == {"tracking", "labelling", "gap_fill", "filter"}
    xyz = done.select_markers(stream.labels).xyz
    inner = slice(10, -10)
    err = np.linalg.norm(xyz[inner] - stream.truth[inner], axis=2)
    assert np.all(np.isfinite(err)) and np.sqrt(np.mean(err ** 2)) < 0.001
    bare = take_from_points(stream.xyz, rate=stream.rate)
    assert all(label.startswith("*") for label in bare.labels)
    assert bare.metadata["processing"]["labelling"]["markerset"] is None
