"""Initial external parameters from correspondences: essential matrices chained over the
camera graph, and the errors that say what to record instead."""

import numpy as np
import pytest

from core.calibration.initial import camera_graph, check_spread, initial_extrinsics, spanning_tree
from core.errors import CalibrationError
from core.synth.rigs import observe
from core.synth.volume import ball_wave, volume_rig

SIGMA = 0.02


@pytest.fixture(scope="module")
def rig():
    return volume_rig(seed=1)


def _ball(rig, n=300, shape="volume", seed=2):
    return observe(rig, ball_wave(n, shape=shape, seed=seed), sigma_px=SIGMA, seed=seed + 1)


def _in_first_camera(rig):
    """True camera centres in the first camera's frame."""
    R0, t0 = rig[0].R, rig[0].t
    return np.array([R0 @ c.center + t0 for c in rig])


def test_recovers_the_rig_up_to_scale(rig):
    obs = _ball(rig)
    res = initial_extrinsics(list(rig), obs.camera, obs.frame, obs.xy)
    truth = _in_first_camera(rig)
    est = np.array([c.center for c in res.cameras])
    first = res.tree[0][1]
    s = np.linalg.norm(truth[first]) / np.linalg.norm(est[first])
    assert np.allclose(res.cameras[0].R, np.eye(3)) and np.allclose(res.cameras[0].t, 0)
    # a fraction of a mm over ~7 m baselines (RANSAC with local optimisation)
    assert np.max(np.linalg.norm(s * est - truth, axis=1)) < 2e-3
    for c, t in zip(res.cameras, rig, strict=True):
        dR = c.R @ (t.R @ rig[0].R.T).T
        assert np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))) < 1.0
    assert len(res.tree) == len(rig) - 1
    assert all(v > 0.9 for v in res.inliers.values())
    assert np.sum(np.isfinite(res.points[:, 0])) == 300


def test_spanning_tree_prefers_the_pairs_with_most_shared_points():
    names = ["a", "b", "c", "d"]
    S = np.array([[99, 50, 10, 0], [50, 99, 40, 0], [10, 40, 99, 30], [0, 0, 30, 99]])
    assert spanning_tree(S, names, min_shared=5) == [(0, 1, 50), (1, 2, 40), (2, 3, 30)]
    with pytest.raises(CalibrationError, match=r"2 groups .*\{a, b, c\} \| \{d\}"):
        spanning_tree(S, names, min_shared=35)


def test_camera_graph_counts_shared_points():
    S = camera_graph([0, 1, 0, 1, 2], [0, 0, 1, 1, 1], 3, 2)
    assert S.tolist() == [[2, 2, 1], [2, 2, 1], [1, 1, 1]]


def test_a_camera_that_never_sees_the_marker(rig):
    obs = _ball(rig)
    obs = obs.subset(obs.camera != 3)
    with pytest.raises(CalibrationError, match="camera cam3 never saw the marker.*in front of cam3"):
        initial_extrinsics(list(rig), obs.camera, obs.frame, obs.xy)


def test_a_camera_that_saw_too_few_frames(rig):
    obs = _ball(rig)
    obs = obs.subset((obs.camera != 3) | (obs.frame < 12))
    with pytest.raises(CalibrationError, match="camera cam3 saw the wand in 12 frames.*"
                                               "wave it in front of cam3"):
        initial_extrinsics(list(rig), obs.camera, obs.frame, obs.xy, what="the wand")


def test_disconnected_camera_groups_are_named(rig):
    obs = _ball(rig, n=400)
    first = np.isin(obs.camera, [0, 1, 2, 3])
    obs = obs.subset(np.where(first, obs.frame < 200, obs.frame >= 200))
    with pytest.raises(CalibrationError, match=r"2 groups .*\{cam0, cam1, cam2, cam3\} \| "
                                               r"\{cam4, cam5, cam6, cam7\}"):
        initial_extrinsics(list(rig), obs.camera, obs.frame, obs.xy)


def test_degenerate_trajectories(rig):
    line = _ball(rig, shape="line")
    with pytest.raises(CalibrationError, match="straight line"):
        initial_extrinsics(list(rig), line.camera, line.frame, line.xy)
    plane = _ball(rig, shape="plane")
    with pytest.raises(CalibrationError, match="one plane"):
        initial_extrinsics(list(rig), plane.camera, plane.frame, plane.xy)


def test_check_spread_accepts_a_volume():
    rng = np.random.default_rng(0)
    check_spread(rng.uniform(-1, 1, (50, 3)))
    with pytest.raises(CalibrationError, match="fewer than 4"):
        check_spread(np.full((10, 3), np.nan))


def test_a_ring_of_cameras_that_see_only_their_neighbours(rig):
    """A one-sided marker turning slowly: each frame is seen from one side of the ring, so
    the tree is a chain and the scale is carried over several edges."""
    n = 1200
    a = np.linspace(0, 6 * np.pi, n)
    normals = np.column_stack([np.cos(a), np.sin(a), np.zeros(n)])
    obs = observe(rig, ball_wave(n, seed=2), sigma_px=SIGMA, normals=normals,
                  max_angle_deg=60, seed=3)
    res = initial_extrinsics(list(rig), obs.camera, obs.frame, obs.xy)
    parents = {p for p, _, _ in res.tree}
    assert len(parents) > 3  # not a star around cam0
    truth = _in_first_camera(rig)
    est = np.array([c.center for c in res.cameras])
    first = res.tree[0][1]
    s = np.linalg.norm(truth[first]) / np.linalg.norm(est[first])
    assert np.max(np.linalg.norm(s * est - truth, axis=1)) < 0.03
