"""The centre of a sphere's perspective image, checked against independent constructions."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.camera.model import Camera
from core.errors import InputError
from core.synth.sphere_image import sphere_image_axes, sphere_image_centers, sphere_image_offset


def _camera(dist=(0, 0, 0, 0, 0), seed=0):
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=rng).as_matrix()
    K = [[900.0, 0.0, 330.0], [0.0, 900.0, 235.0], [0.0, 0.0, 1.0]]
    return Camera("c", (640, 480), K, dist, R, rng.uniform(-1, 1, 3))


def _spheres_in_view(cam, n, rng, depth=(0.4, 5.0)):
    """World centres of spheres at random pixels and depths in front of ``cam``."""
    uv = rng.uniform((0, 0), cam.size, (n, 2))
    xy = (uv - cam.K[:2, 2]) / np.diag(cam.K)[:2]
    Xc = np.column_stack([xy, np.ones(n)]) * rng.uniform(*depth, n)[:, None]
    return (Xc - cam.t) @ cam.R  # R^T (Xc - t)


def _silhouette(cam, X, r, count=4000):
    """Points on the outline: tangent rays of the cone, intersected with z = 1 (camera)."""
    Xc = cam.R @ X + cam.t
    d = np.linalg.norm(Xc)
    axis = Xc / d
    u = np.cross(axis, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    alpha = np.arcsin(r / d)
    phi = np.linspace(0, 2 * np.pi, count, endpoint=False)
    rays = (np.cos(alpha) * axis[None]
            + np.sin(alpha) * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v))
    return rays[:, :2] / rays[:, 2:3]


def _fit_ellipse_centre(p):
    """Least-squares conic through outline points → its centre (normalised coordinates)."""
    x, y = p[:, 0], p[:, 1]
    D = np.column_stack([x * x, x * y, y * y, x, y, np.ones_like(x)])
    a, b, c, d, e, _ = np.linalg.svd(D, full_matrices=False)[2][-1]
    return np.linalg.solve([[2 * a, b], [b, 2 * c]], [-d, -e])


def test_centre_is_the_centre_of_the_outline_ellipse():
    rng = np.random.default_rng(1)
    cam = _camera()
    X = _spheres_in_view(cam, 30, rng)
    r = rng.uniform(0.01, 0.3, 30)
    got = sphere_image_centers(cam, X, r)
    for i in range(30):
        c = _fit_ellipse_centre(_silhouette(cam, X[i], r[i]))
        want = cam.K[:2, :2] @ c + cam.K[:2, 2]
        assert np.allclose(got[i], want, atol=1e-6 * (1 + np.abs(want).max()))


def test_radial_form_is_the_mean_of_the_tangent_angles():
    rng = np.random.default_rng(2)
    cam = _camera()
    X = _spheres_in_view(cam, 20, rng, depth=(0.5, 2.0))
    r = 0.1
    Xc = X @ cam.R.T + cam.t
    d = np.linalg.norm(Xc, axis=1)
    theta = np.arccos(Xc[:, 2] / d)
    alpha = np.arcsin(r / d)
    radial = 0.5 * (np.tan(theta + alpha) + np.tan(theta - alpha)) * cam.K[0, 0]
    uv = sphere_image_centers(cam, X, r)
    assert np.allclose(np.linalg.norm(uv - cam.K[:2, 2], axis=1), radial, rtol=1e-10)


def test_offset_points_outward_and_vanishes_on_axis_and_for_points():
    rng = np.random.default_rng(3)
    cam = _camera()
    X = _spheres_in_view(cam, 50, rng)
    off = sphere_image_offset(cam, X, 0.05)
    radial = cam.project(X) - cam.K[:2, 2]
    cos = np.sum(off * radial, axis=1) / (np.linalg.norm(off, axis=1) * np.linalg.norm(radial, axis=1))
    assert np.all(cos > 1 - 1e-9)
    assert np.allclose(sphere_image_offset(cam, X, 0.0), 0.0, atol=1e-9)
    on_axis = cam.R.T @ (np.array([0.0, 0.0, 3.0]) - cam.t)
    # principal point at (cx, cy) = the projection of the optical axis
    assert np.allclose(sphere_image_offset(cam, on_axis, 0.2), 0.0, atol=1e-9)


def test_distortion_is_applied_to_the_ideal_centre():
    rng = np.random.default_rng(4)
    dist = (-0.15, 0.05, 3e-4, -2e-4, 0.0)
    cam = _camera(dist)
    ideal = cam.replace(dist=np.zeros(5))
    X = _spheres_in_view(ideal, 40, rng)
    got = sphere_image_centers(cam, X, 0.03)
    back = cam.undistort(got)
    assert np.allclose(back, sphere_image_centers(ideal, X, 0.03), atol=1e-7)


def test_axes_match_the_outline_extent():
    rng = np.random.default_rng(5)
    cam = _camera()
    X = _spheres_in_view(cam, 10, rng, depth=(0.5, 3.0))
    r = 0.08
    axes = sphere_image_axes(cam, X, r)
    centres = sphere_image_centers(cam, X, r)
    for i in range(10):
        p = _silhouette(cam, X[i], r) * cam.K[0, 0] + cam.K[:2, 2]
        rel = p - centres[i]
        radial = centres[i] - cam.K[:2, 2]
        radial /= np.linalg.norm(radial)
        along = rel @ radial
        across = rel @ np.array([-radial[1], radial[0]])
        assert np.isclose(along.max(), axes[i, 0], rtol=1e-5)
        assert np.isclose(across.max(), axes[i, 1], rtol=1e-5)


def test_spheres_reaching_the_camera_plane_are_nan_and_bad_input_is_refused():
    cam = _camera()
    behind = cam.R.T @ (np.array([0.0, 0.0, 0.05]) - cam.t)
    assert np.isnan(sphere_image_centers(cam, behind, 0.1)).all()
    assert np.isnan(sphere_image_axes(cam, behind, 0.1)).all()
    with pytest.raises(InputError, match=r"shape \(N, 3\)"):
        sphere_image_centers(cam, np.zeros((4, 2)), 0.1)
    with pytest.raises(InputError, match="radii"):
        sphere_image_centers(cam, np.zeros((1, 3)), -1.0)


def test_images_box_holds_every_image_and_nothing_more():
    from core.synth.sphere_image import sphere_images_box

    cam = _camera()
    rng = np.random.default_rng(6)
    X = _spheres_in_view(cam, 5, rng, depth=(2.0, 4.0))
    box = sphere_images_box(cam, X, 0.05, margin=0.0)
    uv = sphere_image_centers(cam, X, 0.05)
    a = sphere_image_axes(cam, X, 0.05)[:, 0]
    w, h = cam.size
    assert box[0] == max(0, int(np.floor(np.min(uv[:, 0] - a) + 0.5)))
    assert box[3] == min(h, int(np.ceil(np.max(uv[:, 1] + a) + 0.5)))
    for i in range(5):
        x0, y0, x1, y1 = sphere_images_box(cam, X[i:i + 1], 0.05)
        assert x0 <= uv[i, 0] - a[i] + 0.5 and uv[i, 0] + a[i] + 0.5 <= x1 or x0 == 0 or x1 == w
    behind = cam.R.T @ (np.array([0.0, 0.0, -2.0]) - cam.t)
    assert sphere_images_box(cam, behind, 0.05) is None
    far_off = cam.R.T @ (np.array([50.0, 0.0, 1.0]) - cam.t)
    assert sphere_images_box(cam, far_off, 0.05) is None
    straddling = cam.R.T @ (np.array([0.3, 0.0, 0.01]) - cam.t)
    assert sphere_images_box(cam, straddling, 0.05) == (0, 0, w, h)
