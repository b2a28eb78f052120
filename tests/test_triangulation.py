"""The one linear triangulation: dense rays (intersect_rays) and sparse observations
(triangulate), exact rays, duplicate observations, parallel rays, bad indices."""

import numpy as np
import pytest

from core.errors import InputError
from core.reconstruct.triangulation import intersect_rays, triangulate
from core.synth.rigs import observe, ring_rig


@pytest.fixture(scope="module")
def rig():
    return ring_rig(4, seed=1)


def _normal_equations(cameras, camera, point, xy, n_points):
    """The textbook solution, point by point: Σ (I − v vᵀ) X = Σ (I − v vᵀ) C."""
    X = np.full((n_points, 3), np.nan)
    for p in range(n_points):
        m = point == p
        A, b = np.zeros((3, 3)), np.zeros(3)
        for c, uv in zip(camera[m], xy[m], strict=True):
            v = cameras[c].rays(uv)[0]
            P = np.eye(3) - np.outer(v, v)
            A += P
            b += P @ cameras[c].center
        if m.sum() >= 2:
            X[p] = np.linalg.solve(A, b)
    return X


def test_intersect_rays_of_exact_rays_is_the_point():
    centers = np.array([[0.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]])
    X = np.random.default_rng(0).uniform(-1, 1, (20, 3)) + (0, 0, 3)
    d = X[:, None, :] - centers[None]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    mask = np.random.default_rng(1).random((20, 4)) < 0.7
    mask[:, :2] = True
    np.testing.assert_allclose(intersect_rays(centers, d, mask), X, atol=1e-12)
    one = mask.copy()
    one[:, 1:] = False  # a single ray: no point
    assert np.isnan(intersect_rays(centers, d, one)).all()


def test_triangulate_of_exact_observations_is_the_point(rig):
    X = np.random.default_rng(2).uniform(-1, 1, (30, 1, 3)) + (0, 0, 1)
    obs = observe(rig, X)
    Xt, n = triangulate(list(rig), obs.camera, obs.frame, obs.xy, 30)
    np.testing.assert_allclose(Xt, X[:, 0], atol=1e-9)
    np.testing.assert_array_equal(n, np.bincount(obs.frame, minlength=30))


def test_triangulate_equals_the_normal_equations_with_noise(rig):
    X = np.random.default_rng(3).uniform(-1, 1, (25, 1, 3)) + (0, 0, 1)
    obs = observe(rig, X, sigma_px=0.5, seed=4)
    Xt, _ = triangulate(list(rig), obs.camera, obs.frame, obs.xy, 25)
    ref = _normal_equations(list(rig), obs.camera, obs.frame, obs.xy, 25)
    np.testing.assert_allclose(Xt, ref, rtol=0, atol=1e-12)


def test_duplicate_observations_by_one_camera_each_count(rig):
    """A point observed twice by a camera (two pixels) gets both rays, each from that
    camera's centre: the same as the normal equations summed over all four rays."""
    X = np.array([[[0.2, -0.1, 1.1]], [[-0.3, 0.4, 0.9]]])
    obs = observe(rig, X)
    keep = obs.camera <= 1
    camera, point, xy = obs.camera[keep], obs.frame[keep], obs.xy[keep]
    # camera 0 sees point 0 a second time, 3 px off; camera 1 sees point 1 three times
    extra_c = np.array([0, 1, 1])
    extra_p = np.array([0, 1, 1])
    extra_xy = np.array([xy[(camera == 0) & (point == 0)][0] + (3.0, 0.0),
                         xy[(camera == 1) & (point == 1)][0] + (0.0, 2.0),
                         xy[(camera == 1) & (point == 1)][0] - (1.0, 1.0)])
    camera = np.concatenate([camera, extra_c])
    point = np.concatenate([point, extra_p])
    xy = np.vstack([xy, extra_xy])
    order = np.random.default_rng(5).permutation(len(camera))
    camera, point, xy = camera[order], point[order], xy[order]
    Xt, n = triangulate(list(rig), camera, point, xy, 3)
    np.testing.assert_array_equal(n, [3, 4, 0])
    ref = _normal_equations(list(rig), camera, point, xy, 3)
    np.testing.assert_allclose(Xt[:2], ref[:2], rtol=0, atol=1e-12)
    assert np.isnan(Xt[2]).all()
    # the duplicates moved the points: they were used
    assert np.linalg.norm(Xt[0] - X[0, 0]) > 1e-4


def test_points_seen_once_or_along_parallel_rays_are_nan(rig):
    cam = rig[0]
    uv = cam.project(np.array([[0.1, 0.2, 1.0]]))
    # twice the same pixel of one camera: two identical rays, no intersection
    X, n = triangulate([cam], [0, 0], [0, 0], np.vstack([uv, uv]), 2)
    assert np.isnan(X).all() and list(n) == [2, 0]
    X, n = triangulate([cam], [0], [1], uv, 2)
    assert np.isnan(X).all() and list(n) == [0, 1]


def test_no_observations_give_nan_points(rig):
    X, n = triangulate(list(rig), [], [], np.zeros((0, 2)), 4)
    assert X.shape == (4, 3) and np.isnan(X).all() and list(n) == [0, 0, 0, 0]


def test_bad_indices_are_input_errors(rig):
    xy = np.zeros((2, 2)) + 500.0
    with pytest.raises(InputError, match="camera indices must be in 0..3"):
        triangulate(list(rig), [0, 4], [0, 1], xy, 2)
    with pytest.raises(InputError, match="point indices must be in 0..1"):
        triangulate(list(rig), [0, 1], [0, 2], xy, 2)
    with pytest.raises(InputError, match="one entry per observation"):
        triangulate(list(rig), [0], [0, 1], xy, 2)
