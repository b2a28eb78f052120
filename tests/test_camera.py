"""Camera model: agreement with OpenCV, exact round trips, rays, and input checks."""

import re

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.camera.model import Camera, CameraSet, distort_normalized, undistort_normalized
from core.errors import InputError

W, H = 1280, 1024


def random_camera(rng, name="cam") -> Camera:
    """A camera at 1280 x 1024 with realistic Brown–Conrady distortion, 3–6 m from the origin."""
    fx = rng.uniform(900.0, 1800.0)
    K = [
        [fx, 0.0, W / 2 + rng.uniform(-20, 20)],
        [0.0, fx * rng.uniform(0.99, 1.01), H / 2 + rng.uniform(-20, 20)],
        [0.0, 0.0, 1.0],
    ]
    dist = [
        -0.2 + rng.uniform(-0.03, 0.03),
        0.1 + rng.uniform(-0.02, 0.02),
        rng.uniform(-1e-3, 1e-3),
        rng.uniform(-1e-3, 1e-3),
        -0.02 + rng.uniform(-0.005, 0.005),
    ]
    R = Rotation.random(random_state=rng).as_matrix()
    centre = rng.normal(size=3)
    centre *= rng.uniform(3.0, 6.0) / np.linalg.norm(centre)
    return Camera(name, (W, H), K, dist, R, -R @ centre)


def points_in_view(cam: Camera, rng, n: int, depth=(0.5, 8.0)) -> np.ndarray:
    """World points ``(n, 3)`` whose images fall inside the image of ``cam``."""
    uv = rng.uniform([-0.5, -0.5], [W - 0.5, H - 0.5], size=(n, 2))
    xy = cam.normalize(uv)
    d = rng.uniform(*depth, size=n)
    Xc = np.column_stack([xy * d[:, None], d])
    return (Xc - cam.t) @ cam.R  # R^T (Xc - t)


def image_grid(step=16.0) -> np.ndarray:
    """Pixels over the whole image, borders and corners included."""
    u = np.append(np.arange(-0.5, W - 0.5, step), W - 0.5)
    v = np.append(np.arange(-0.5, H - 0.5, step), H - 0.5)
    uu, vv = np.meshgrid(u, v)
    return np.column_stack([uu.ravel(), vv.ravel()])


@pytest.fixture
def rng(rng_seed):
    return np.random.default_rng(rng_seed)


def test_project_agrees_with_cv2_projectPoints(rng):
    for i in range(20):
        cam = random_camera(rng)
        X = points_in_view(cam, rng, 500)
        ours = cam.project(X)
        ref = cv2.projectPoints(X, cam.rvec, cam.t, cam.K, cam.dist)[0].reshape(-1, 2)
        assert np.max(np.abs(ours - ref)) < 1e-9, f"camera {i}"
        # far outside the image (up to ~1e13 px) the polynomial agrees to rounding (relative)
        X = cam.center + rng.normal(size=(200, 3))
        X = X[(X - cam.center) @ cam.R[2] > 0.05]  # in front of the camera
        ref = cv2.projectPoints(X, cam.rvec, cam.t, cam.K, cam.dist)[0].reshape(-1, 2)
        np.testing.assert_allclose(cam.project(X), ref, rtol=1e-10, atol=1e-9)


def test_normalize_inverts_project_over_the_whole_image(rng):
    grid = image_grid()
    for _ in range(10):
        cam = random_camera(rng)
        xy = cam.normalize(grid)
        assert not np.any(np.isnan(xy)), "every pixel of the image must be undistortable"
        depth = rng.uniform(0.5, 10.0, size=len(xy))
        X = (np.column_stack([xy * depth[:, None], depth]) - cam.t) @ cam.R
        assert np.max(np.abs(cam.project(X) - grid)) < 1e-9
        # and the other way: project, then normalise gives the true normalised coordinates
        X = points_in_view(cam, rng, 2000)
        Xc = X @ cam.R.T + cam.t
        assert np.max(np.abs(cam.normalize(cam.project(X)) - Xc[:, :2] / Xc[:, 2:])) < 1e-12


def test_undistort_gives_the_ideal_pinhole_pixel(rng):
    for _ in range(5):
        cam = random_camera(rng)
        X = points_in_view(cam, rng, 2000)
        ideal = cam.replace(dist=np.zeros(5)).project(X)
        assert np.max(np.abs(cam.undistort(cam.project(X)) - ideal)) < 1e-9
    # with zero distortion undistort is the identity
    cam0 = cam.replace(dist=[0, 0, 0, 0, 0])
    grid = image_grid(64.0)
    np.testing.assert_allclose(cam0.undistort(grid), grid, atol=1e-9)


def test_undistort_normalized_inverts_distort_normalized(rng):
    dist = np.array([-0.2, 0.1, 1e-3, -1e-3, -0.02])
    xy = rng.uniform(-0.7, 0.7, size=(5000, 2))
    back = undistort_normalized(distort_normalized(xy, dist), dist)
    assert np.max(np.abs(back - xy)) < 1e-13


def test_undistort_normalized_marks_non_invertible_points_nan():
    dist = np.array([-0.5, 0.0, 0.0, 0.0, 0.0])
    # r (1 - 0.5 r^2) is at most 0.544 (at r = 0.816): a distorted radius of 0.7 has no preimage
    with np.errstate(all="raise"):  # no overflow warnings leak out either
        out = undistort_normalized(np.array([[0.7, 0.0], [0.3, 0.1], [1e6, -1e6]]), dist)
    assert np.all(np.isnan(out[[0, 2]]))
    np.testing.assert_allclose(distort_normalized(out[1:2], dist), [[0.3, 0.1]], atol=1e-14)


def test_rays_from_centre_pass_through_the_world_point(rng):
    for _ in range(10):
        cam = random_camera(rng)
        X = points_in_view(cam, rng, 1000, depth=(0.5, 20.0))
        d = cam.rays(cam.project(X))
        np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-14)
        v = X - cam.center
        s = np.sum(v * d, axis=1)
        assert np.all(s > 0), "rays point away from the camera, into the scene"
        dist_to_ray = np.linalg.norm(v - s[:, None] * d, axis=1)
        assert np.max(dist_to_ray) < 1e-9


def test_points_at_or_behind_the_camera_give_nan(rng):
    cam = random_camera(rng)
    X = points_in_view(cam, rng, 10)
    behind = 2 * cam.center - X  # mirrored through the centre: Z_c < 0
    uv = cam.project(np.vstack([X, behind]))
    assert not np.any(np.isnan(uv[:10]))
    assert np.all(np.isnan(uv[10:]))
    at_origin = Camera("c", (W, H), cam.K, cam.dist)  # R = I, t = 0
    uv = at_origin.project([[1.0, 2.0, 0.0], [0.0, 0.0, 0.0], [1.0, 1.0, -1e-12], [0, 0, 1e-12]])
    assert np.all(np.isnan(uv[:3])) and not np.any(np.isnan(uv[3]))


def test_center_and_projection_matrix(rng):
    cam = random_camera(rng)
    np.testing.assert_allclose(cam.R @ cam.center + cam.t, 0.0, atol=1e-12)
    X = points_in_view(cam, rng, 50)
    h = np.column_stack([X, np.ones(len(X))]) @ cam.P.T
    ideal = cam.replace(dist=np.zeros(5)).project(X)
    np.testing.assert_allclose(h[:, :2] / h[:, 2:], ideal, atol=1e-9)


def test_single_points_and_empty_arrays(rng):
    cam = random_camera(rng)
    X = points_in_view(cam, rng, 1)
    assert cam.project(X[0]).shape == (1, 2)
    assert cam.project(np.zeros((0, 3))).shape == (0, 2)
    assert cam.normalize(np.zeros((0, 2))).shape == (0, 2)
    assert cam.rays(np.zeros((0, 2))).shape == (0, 3)


@pytest.mark.parametrize("shape", [(5, 2), (4, 3, 3), (4,), ()])
def test_project_rejects_bad_shapes(rng, shape):
    cam = random_camera(rng)
    message = re.escape(f"X must have shape (N, 3); got shape {shape}")
    with pytest.raises(InputError, match=message):
        cam.project(np.zeros(shape))


@pytest.mark.parametrize("method", ["normalize", "undistort", "rays", "in_image"])
def test_pixel_methods_reject_bad_shapes(rng, method):
    cam = random_camera(rng)
    with pytest.raises(InputError, match=r"uv must have shape \(N, 2\); got shape \(7, 3\)"):
        getattr(cam, method)(np.zeros((7, 3)))


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(K=np.eye(4)), r"K must be 3x3; got shape \(4, 4\)"),
        (dict(K=[[1000, 0, 640], [0, 1000, 512], [0, 0, 2]]), r"K must be \[\[fx, s, cx\]"),
        (dict(K=[[-1000, 0, 640], [0, 1000, 512], [0, 0, 1]]), "fx, fy > 0"),
        (dict(dist=np.zeros(8)), "at most 5 distortion terms"),
        (dict(R=np.eye(3) * 2), "not a rotation matrix"),
        (dict(R=np.zeros((2, 2))), r"R must be 3x3; got shape \(2, 2\)"),
        (dict(t=np.zeros(4)), r"t must have shape \(3,\); got shape \(4,\)"),
        (dict(t=[0, 0, np.nan]), "finite"),
        (dict(size=(0, 10)), "image size must be positive"),
        (dict(size=(10, 10, 3)), "size must be"),
    ],
)
def test_camera_rejects_bad_parameters(change, message):
    params = dict(name="c", size=(W, H), K=[[1000, 0, 640], [0, 1000, 512], [0, 0, 1]])
    params.update(change)
    with pytest.raises(InputError, match=message):
        Camera(**params)


def test_camera_accepts_rodrigues_and_short_distortion():
    rvec = np.array([0.1, -0.2, 0.3])
    cam = Camera("c", (W, H), np.diag([1000.0, 1000.0, 1.0]), dist=[0.1, 0.01, 0, 0], R=rvec)
    np.testing.assert_allclose(cam.rvec, rvec, atol=1e-15)
    np.testing.assert_array_equal(cam.dist, [0.1, 0.01, 0, 0, 0])
    with pytest.raises(ValueError):
        cam.K[0, 0] = 5.0  # parameters are read-only


def test_camera_set_order_lookup_and_errors(rng):
    cams = [random_camera(rng, n) for n in ("left", "right", "top")]
    cs = CameraSet(cams, {"method": "test"})
    assert cs.names == ["left", "right", "top"]
    assert cs.index("top") == 2 and cs["right"] is cams[1] and len(cs) == 3
    with pytest.raises(InputError, match="its cameras are: left, right, top"):
        cs.index("front")
    with pytest.raises(InputError, match="repeated: left"):
        CameraSet([cams[0], cams[0]])
    with pytest.raises(InputError, match="at least one camera"):
        CameraSet([])
    assert cs.replace(units="m").metadata == {"method": "test", "units": "m"}
