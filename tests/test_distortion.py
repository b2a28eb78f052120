"""The one Brown–Conrady implementation: against OpenCV, finite differences and its callers."""

import cv2
import numpy as np
import pytest

from core.camera.distortion import (
    distort,
    distort_normalized,
    distortion_coefficient_jacobian,
    undistort_normalized,
)
from core.reconstruct.geometry import prepare_cameras
from core.synth.rigs import ring_rig

DIST = np.array([-0.21, 0.07, 0.0013, -0.0021, -0.012])


@pytest.fixture
def xy():
    return np.random.default_rng(5).uniform(-0.6, 0.6, (400, 2))


def test_distort_matches_opencv_project_points(xy):
    """cv2.projectPoints with K = I, no rotation, of (x, y, 1) gives the distorted (x', y')."""
    pts = np.column_stack([xy, np.ones(len(xy))])
    ref = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), np.eye(3), DIST)[0].reshape(-1, 2)
    xd, yd = distort(xy[:, 0], xy[:, 1], *DIST)
    np.testing.assert_allclose(np.column_stack([xd, yd]), ref, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(distort_normalized(xy, DIST), np.column_stack([xd, yd]))


def test_jacobian_wrt_xy_matches_finite_differences_and_opencv(xy):
    _, _, jxx, jxy, jyy = distort(xy[:, 0], xy[:, 1], *DIST, jacobian=True)
    h = 1e-7
    dx = (np.column_stack(distort(xy[:, 0] + h, xy[:, 1], *DIST))
          - np.column_stack(distort(xy[:, 0] - h, xy[:, 1], *DIST))) / (2 * h)
    dy = (np.column_stack(distort(xy[:, 0], xy[:, 1] + h, *DIST))
          - np.column_stack(distort(xy[:, 0], xy[:, 1] - h, *DIST))) / (2 * h)
    np.testing.assert_allclose(jxx, dx[:, 0], atol=1e-7)
    np.testing.assert_allclose(jxy, dx[:, 1], atol=1e-7)  # ∂y'/∂x
    np.testing.assert_allclose(jxy, dy[:, 0], atol=1e-7)  # ∂x'/∂y: symmetric
    np.testing.assert_allclose(jyy, dy[:, 1], atol=1e-7)
    # OpenCV's Jacobian of the pixels with respect to the camera-frame point at z = 1:
    # ∂(u, v)/∂X_c = J_dist · ∂(x, y)/∂X_c, whose first two columns are J_dist itself
    pts = np.column_stack([xy, np.ones(len(xy))])
    J = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), np.eye(3), DIST)[1]
    dT = J[:, 3:6].reshape(len(xy), 2, 3)  # ∂(u, v)/∂t = ∂(u, v)/∂X_c
    np.testing.assert_allclose(dT[:, 0, 0], jxx, atol=1e-12)
    np.testing.assert_allclose(dT[:, 0, 1], jxy, atol=1e-12)
    np.testing.assert_allclose(dT[:, 1, 0], jxy, atol=1e-12)
    np.testing.assert_allclose(dT[:, 1, 1], jyy, atol=1e-12)


def test_jacobian_wrt_coefficients_matches_finite_differences_and_opencv(xy):
    J = distortion_coefficient_jacobian(xy[:, 0], xy[:, 1])
    assert J.shape == (len(xy), 2, 5)
    h = 1e-6
    for k in range(5):
        d = np.zeros(5)
        d[k] = h
        num = (distort_normalized(xy, DIST + d) - distort_normalized(xy, DIST - d)) / (2 * h)
        np.testing.assert_allclose(J[:, :, k], num, atol=1e-8)
    pts = np.column_stack([xy, np.ones(len(xy))])
    Jcv = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), np.eye(3), DIST)[1]
    np.testing.assert_allclose(Jcv[:, 10:15].reshape(len(xy), 2, 5), J, atol=1e-12)


def test_distort_broadcasts_per_camera_coefficients():
    """(M, C) points with (C,) coefficients equal one camera at a time, to the last bit."""
    rng = np.random.default_rng(2)
    x, y = rng.uniform(-0.5, 0.5, (2, 7, 3))
    dist = DIST * rng.uniform(0.5, 1.5, (3, 5))
    out = distort(x, y, *dist.T, jacobian=True)
    for c in range(3):
        one = distort(x[:, c], y[:, c], *dist[c], jacobian=True)
        for a, b in zip(out, one, strict=True):
            np.testing.assert_array_equal(a[:, c], b)
    J = distortion_coefficient_jacobian(x, y)
    assert J.shape == (7, 3, 2, 5)
    np.testing.assert_array_equal(J[:, 1], distortion_coefficient_jacobian(x[:, 1], y[:, 1]))


def test_undistort_inverts_distort(xy):
    back = undistort_normalized(distort_normalized(xy, DIST), DIST)
    np.testing.assert_allclose(back, xy, atol=1e-13)


def test_camera_and_prepared_projection_share_the_model():
    """Camera.project and PreparedCameras.project (one camera, or all stacked) agree."""
    rig = ring_rig(3, seed=3)
    cams = [c.replace(dist=DIST * (i + 1) / 3) for i, c in enumerate(rig)]
    X = np.random.default_rng(4).uniform(-1, 1, (50, 3)) + (0, 0, 1)
    uv = prepare_cameras(cams).project(X)
    for c, cam in enumerate(cams):
        np.testing.assert_allclose(uv[:, c], cam.project(X), rtol=0, atol=1e-10)
