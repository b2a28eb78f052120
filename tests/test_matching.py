"""Stereometric matching (issue 5, paper section 5): every matcher, the common stage, and
the accuracy / ghost targets on simulated ring scenes with ghost bait."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from core.camera.model import Camera, CameraSet
from core.errors import InputError
from core.reconstruct.frame import reconstruct_frame
from core.reconstruct.geometry import observe_frame, prepare_cameras
from core.reconstruct.matching import get_matcher, matcher_names
from core.reconstruct.plane import plane_angles
from core.synth.point_scenes import capture_rig, marker_scene
from core.synth.rigs import look_at

MATCHERS = ["rays", "epipolar", "slope", "plane"]


def evaluate(scene, matcher, **kw):
    """(reconstructed within 5 mm, markers seen by >= 3 cameras, ghosts, output points)."""
    prepared = prepare_cameras(scene.rig)
    ok = want = ghosts = out = 0
    for f in range(len(scene)):
        res = reconstruct_frame(prepared, scene.points[f], matcher=matcher, **kw)
        truth = scene.markers[f]
        if len(res):
            d, i = cKDTree(truth).query(res.xyz)
        else:
            d, i = np.zeros(0), np.zeros(0, int)
        ghosts += int(np.sum(d > 0.005))
        out += len(res)
        good = np.zeros(len(truth), bool)
        good[i[d <= 0.005]] = True
        seen3 = scene.seen[f] >= 3
        want += int(seen3.sum())
        ok += int((good & seen3).sum())
        for c in range(len(scene.rig)):  # each 2-D point at most once
            used = res.indices[:, c][res.indices[:, c] >= 0]
            assert len(np.unique(used)) == len(used)
    return ok, want, ghosts, out


def test_registry():
    assert matcher_names() == MATCHERS
    for name in MATCHERS:
        assert callable(get_matcher(name))
    with pytest.raises(InputError, match="choose one of: rays, epipolar, slope, plane"):
        get_matcher("nearest")


def test_observe_frame_rays_match_camera_rays():
    scene = marker_scene(1, 60, seed=8)
    prepared = prepare_cameras(scene.rig)
    frame = observe_frame(prepared, scene.points[0])
    for c, cam in enumerate(scene.rig):
        sel = frame.camera == c
        np.testing.assert_array_equal(frame.uv[sel], scene.points[0][c][frame.local[sel]])
        np.testing.assert_allclose(frame.rays[sel], cam.rays(frame.uv[sel]), atol=1e-9)
        np.testing.assert_allclose(frame.xy[sel], cam.normalize(frame.uv[sel]), atol=1e-9)


def test_bait_pairs_lie_in_epipolar_planes():
    scene = marker_scene(1, 40, bait=0.5, sigma_px=0.0, occlusion=0.0, seed=3)
    centers = np.array([c.center for c in scene.rig])
    X = scene.markers[0][:20].reshape(10, 2, 3)
    coplanar = 0
    for a, b in X:
        best = min(abs(np.linalg.det(np.array([a - ci, b - ci, cj - ci])))
                   / (np.linalg.norm(a - ci) * np.linalg.norm(b - ci) * np.linalg.norm(cj - ci))
                   for k, ci in enumerate(centers) for cj in centers[k + 1:])
        coplanar += best < 1e-9
    assert coplanar == 10


def test_plane_angle_same_for_both_images_and_tolerance():
    scene = marker_scene(1, 30, sigma_px=0.0, occlusion=0.0, merge_px=0.0, seed=4)
    prepared = prepare_cameras(scene.rig)
    frame = observe_frame(prepared, scene.points[0])
    theta, tol = plane_angles(prepared, frame, 1.0)
    for p, (i, j) in enumerate(prepared.pairs):
        a = np.flatnonzero(frame.camera == i)
        b = np.flatnonzero(frame.camera == j)
        la = scene.labels[0][i][frame.local[a]]
        lb = scene.labels[0][j][frame.local[b]]
        common, ia, ib = np.intersect1d(la, lb, return_indices=True)
        assert len(common) > 20
        np.testing.assert_allclose(theta[p, a[ia]], theta[p, b[ib]], atol=1e-9)
    assert np.all(tol > 0) and np.all(tol <= 0.05)


@pytest.mark.parametrize("name", MATCHERS)
def test_candidates_contain_every_true_pair_and_the_ghosts(name):
    """Noise-free: every true pair is a candidate; the bait also yields its ghost pairs
    (so the later no-ghost results are earned by the common stage, not avoided)."""
    scene = marker_scene(1, 40, bait=0.5, sigma_px=0.0, occlusion=0.0, merge_px=0.0, seed=5)
    prepared = prepare_cameras(scene.rig)
    frame = observe_frame(prepared, scene.points[0])
    rows = get_matcher(name)(prepared, frame, gate_px=1.0)
    lab = np.concatenate([scene.labels[0][c][frame.local[frame.camera == c]]
                          for c in range(len(scene.rig))])
    C = len(scene.rig)
    true_pairs = wrong = 0
    for r in rows:
        cams = np.flatnonzero(r >= 0)
        true_pairs += len(set(lab[r[cams]])) == 1
        wrong += len(set(lab[r[cams]])) > 1
    n_markers = 40
    if name == "epipolar":  # third cameras extend the pairs: count per marker and pair
        found = set()
        for r in rows:
            cams = np.flatnonzero(r >= 0)
            for a in range(len(cams)):
                for b in range(a + 1, len(cams)):
                    if lab[r[cams[a]]] == lab[r[cams[b]]]:
                        found.add((cams[a], cams[b], lab[r[cams[a]]]))
        assert len(found) >= n_markers * C * (C - 1) // 2
    else:
        assert true_pairs == n_markers * C * (C - 1) // 2
    assert wrong >= 10  # 20 bait pairs give ghost candidates


def test_parallel_optical_axes_plane_matches():
    """Two-by-two cameras with parallel optical axes (the case where slopes fail)."""
    K = np.array([[1000.0, 0, 639.5], [0, 1000.0, 511.5], [0, 0, 1]])
    cams = []
    for k, (x, z) in enumerate([(-1.0, 2.0), (1.0, 2.0), (-1.0, 0.5), (1.0, 0.5)]):
        R, t = look_at((x, -6.0, z), (x, 0.0, z))
        cams.append(Camera(f"c{k}", (1280, 1024), K, [-0.1, 0.02, 0, 0, 0], R, t))
    rig = CameraSet(tuple(cams))
    rng = np.random.default_rng(0)
    X = rng.uniform([-0.8, -1, 0.6], [0.8, 1, 1.9], (30, 3))
    pts = [c.project(X) + rng.normal(0, 0.05, (30, 2)) for c in rig]
    res = reconstruct_frame(rig, pts, matcher="plane")
    d, _ = cKDTree(X).query(res.xyz)
    assert len(res) >= 29 and np.all(d < 0.005)
    # the slope matcher must not crash: pairs with epipoles at infinity are skipped, noted
    slope = reconstruct_frame(rig, pts, matcher="slope")
    assert any("parallel image planes" in n for n in slope.notes)


def test_two_cameras_bait_is_ambiguous_and_dropped():
    """With two cameras a bait pair has two real and two ghost intersections; neither
    image may be used (min_rays 2: only unambiguous two-ray points)."""
    rig = capture_rig(6, seed=2)
    two = CameraSet(rig.cameras[:2])
    c0, c1 = two[0].center, two[1].center
    b = (c1 - c0) / np.linalg.norm(c1 - c0)
    A = np.array([0.3, -0.2, 1.0])
    w = A - c0 - ((A - c0) @ b) * b
    w /= np.linalg.norm(w)
    B = A + 0.6 * (0.6 * b + 0.8 * w)
    lone = np.array([[-0.9, 0.8, 0.4], [0.5, 0.9, 1.7]])
    X = np.vstack([A, B, lone])
    pts = [c.project(X) for c in two]
    res = reconstruct_frame(two, pts)
    d, i = cKDTree(X).query(res.xyz)
    assert np.all(d < 1e-3)
    assert sorted(i.tolist()) == [2, 3]
    res3 = reconstruct_frame(two, pts, min_rays=3)
    assert len(res3) == 0 and res3.notes


def test_disagreeing_camera_dropped():
    scene = marker_scene(1, 20, sigma_px=0.05, occlusion=0.0, seed=6)
    pts = [p.copy() for p in scene.points[0]]
    marker = 7
    row = int(np.flatnonzero(scene.labels[0][2] == marker)[0])
    pts[2][row] += (0.0, 2.5)  # beyond the 1 px gate
    res = reconstruct_frame(scene.rig, pts)
    d, i = cKDTree(scene.markers[0]).query(res.xyz)
    k = int(np.flatnonzero(i == marker)[0])
    assert d[k] < 0.005
    assert not res.cameras[k, 2] and res.cameras[k].sum() == 5


@pytest.mark.parametrize("name", MATCHERS)
@pytest.mark.parametrize("two_pass", [True, False])
def test_target_50_markers_no_ghosts(name, two_pass):
    """Target (a): >= 99.9 % of the markers seen by >= 3 cameras within 5 mm, no ghost."""
    scene = marker_scene(40 if two_pass else 15, 50, seed=11)
    ok, want, ghosts, out = evaluate(scene, name, two_pass=two_pass)
    assert ok >= 0.999 * want, (ok, want)
    assert ghosts == 0, (ghosts, out)


@pytest.mark.parametrize("name", MATCHERS)
def test_target_300_markers_few_ghosts(name):
    """Target (b): ghosts at most 0.1 % of the output points at 300 markers per frame."""
    scene = marker_scene(8, 300, seed=12)
    ok, want, ghosts, out = evaluate(scene, name)
    assert ghosts <= 0.001 * out, (ghosts, out)
    assert ok >= 0.99 * want


@pytest.mark.slow
@pytest.mark.parametrize("name", MATCHERS)
def test_target_full_statistics(name):
    """The targets with enough frames for the percentages: 400 × 50 and 60 × 300."""
    ok, want, ghosts, out = evaluate(marker_scene(400, 50, seed=21), name)
    assert ok >= 0.999 * want and ghosts == 0, (ok, want, ghosts, out)
    ok, want, ghosts, out = evaluate(marker_scene(60, 300, seed=22), name)
    assert ghosts <= 0.001 * out, (ghosts, out)
