"""Forward intersection and reconstruct_frame: exactness, refinement, covariance, inputs."""

from __future__ import annotations

import numpy as np
import pytest

import core
from core.camera.model import CameraSet
from core.errors import InputError
from core.reconstruct.frame import (
    Points3D,
    forward_intersection,
    projection_jacobian,
    reconstruct_frame,
)
from core.reconstruct.geometry import prepare_cameras
from core.reconstruct.triangulation import intersect_rays
from core.synth.point_scenes import capture_rig, marker_scene


@pytest.fixture(scope="module")
def rig():
    return capture_rig(6, seed=1)


def _observations(rig, X, sigma=0.0, seed=0):
    rng = np.random.default_rng(seed)
    uv = np.stack([c.project(X) for c in rig], axis=1)
    return uv + rng.normal(0.0, sigma, uv.shape) if sigma else uv


def test_projection_and_jacobian_match_camera(rig):
    prepared = prepare_cameras(rig)
    X = np.random.default_rng(1).uniform([-2, -2, 0], [2, 2, 2], (20, 3))
    uv, J, front = projection_jacobian(prepared, X)
    assert front.all()
    np.testing.assert_allclose(uv, _observations(rig, X), atol=1e-9)
    np.testing.assert_allclose(prepared.project(X), uv, atol=1e-9)
    h = 1e-6
    for k in range(3):
        dX = np.zeros(3)
        dX[k] = h
        num = (_observations(rig, X + dX) - _observations(rig, X - dX)) / (2 * h)
        np.testing.assert_allclose(J[..., k], num, rtol=1e-5, atol=1e-3)


def test_intersect_rays_exact_and_parallel():
    centers = np.array([[0.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0]])
    X = np.array([[0.3, 0.4, 2.0], [-1.0, 2.0, 5.0]])
    d = X[:, None, :] - centers[None]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    mask = np.ones((2, 3), bool)
    np.testing.assert_allclose(intersect_rays(centers, d, mask), X, atol=1e-12)
    mask[1, 2] = False  # two rays: still exact
    np.testing.assert_allclose(intersect_rays(centers, d, mask), X, atol=1e-12)
    par = np.tile([[0.0, 0.0, 1.0]], (1, 3, 1))
    assert np.isnan(intersect_rays(centers, par, np.ones((1, 3), bool))).all()


def test_forward_intersection_noise_free_is_exact(rig):
    X = np.random.default_rng(2).uniform([-2, -2, 0], [2, 2, 2], (50, 3))
    uv = _observations(rig, X)
    mask = np.ones((50, 6), bool)
    mask[::3, :3] = False
    Xr, res, used, cov = forward_intersection(rig, uv, mask)
    np.testing.assert_allclose(Xr, X, atol=1e-9)
    assert np.all(res < 1e-6) and np.array_equal(used, mask)
    assert cov.shape == (50, 3, 3)


def test_refinement_lowers_reprojection_error_and_covariance_is_calibrated(rig):
    """Gauss–Newton beats the linear point in image space; with the known σ the predicted
    covariance matches the scatter of 3000 noisy repeats of one point."""
    prepared = prepare_cameras(rig)
    X0 = np.array([0.7, -1.1, 0.5])
    n = 3000
    X = np.tile(X0, (n, 1))
    sigma = 0.3
    uv = _observations(rig, X, sigma=sigma, seed=3)
    mask = np.ones((n, 6), bool)
    mask[:, 4:] = False
    linear, res_lin, *_ = forward_intersection(prepared, uv, mask, iterations=0)
    rays = np.stack([c.rays(uv[:, k]) for k, c in enumerate(rig)], axis=1)
    np.testing.assert_allclose(linear, intersect_rays(prepared.centers, rays, mask), atol=1e-12)
    one, *_ = forward_intersection(prepared, uv, mask)
    Xr, res, _, cov = forward_intersection(prepared, uv, mask, iterations=3, sigma_px=sigma)

    def rms(P):
        r = prepared.project(P)[:, :4] - uv[:, :4]
        return np.sqrt(np.mean(np.sum(r * r, axis=-1), axis=1))

    assert np.all(rms(Xr) <= rms(linear) + 1e-9)
    assert np.mean(rms(Xr)) < np.mean(rms(linear))
    np.testing.assert_allclose(rms(Xr), res, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(rms(linear), res_lin, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(one, Xr, atol=1e-6)  # one step is converged already
    emp = np.cov((Xr - X0).T)
    pred = cov.mean(axis=0)
    assert 0.85 < np.trace(emp) / np.trace(pred) < 1.15
    np.testing.assert_allclose(np.linalg.eigvalsh(emp), np.linalg.eigvalsh(pred), rtol=0.2)
    # without σ the residual's estimate is unbiased on average
    _, _, _, cov_est = forward_intersection(prepared, uv, mask)
    assert 0.85 < np.trace(cov_est.mean(axis=0)) / np.trace(pred) < 1.15


def test_forward_intersection_gate_drops_outlier_ray(rig):
    X = np.array([[0.2, 0.3, 1.2]])
    uv = _observations(rig, X)
    uv[0, 3] += (4.0, -3.0)
    Xr, res, used, _ = forward_intersection(rig, uv, np.ones((1, 6), bool), gate_px=1.0)
    assert not used[0, 3] and used[0].sum() == 5
    assert np.linalg.norm(Xr[0] - X[0]) < 1e-5  # one step from the biased point: 1 µm


def test_reconstruct_frame_fields_and_indices(rig):
    scene = marker_scene(1, 30, rig=rig, seed=4)
    pts = scene.points[0]
    res = core.reconstruct_frame(rig, pts)
    M = len(res)
    assert isinstance(res, Points3D) and M >= 29
    assert res.xyz.shape == (M, 3) and res.xyz.dtype == np.float64
    assert res.residual.shape == (M,) and np.all(res.residual < 1.0)
    assert res.cameras.shape == (M, 6) and res.cameras.dtype == bool
    assert res.indices.shape == (M, 6) and np.array_equal(res.indices >= 0, res.cameras)
    assert res.covariance.shape == (M, 3, 3)
    assert np.all(np.linalg.eigvalsh(res.covariance) > 0)
    proj = prepare_cameras(rig).project(res.xyz)
    for c in range(6):  # each index points at the 2-D point it used
        m = res.cameras[:, c]
        err = np.linalg.norm(proj[m, c] - pts[c][res.indices[m, c]], axis=1)
        assert np.all(err < 1.0)
    same = reconstruct_frame(prepare_cameras(rig), pts)
    np.testing.assert_array_equal(same.xyz, res.xyz)


def test_degenerate_frames_give_reasons_not_crashes(rig):
    C = len(rig)
    empty = reconstruct_frame(rig, [np.zeros((0, 2))] * C)
    assert len(empty) == 0 and "no marker images" in empty.notes[0]
    assert empty.xyz.shape == (0, 3) and empty.cameras.shape == (0, C)
    none = reconstruct_frame(rig, [None] * C)
    assert len(none) == 0
    scene = marker_scene(1, 10, rig=rig, seed=5)
    single = [scene.points[0][0]] + [np.zeros((0, 2))] * (C - 1)
    res = reconstruct_frame(rig, single)
    assert len(res) == 0 and "cam0" in res.notes[0]
    bad = [p.copy() for p in scene.points[0]]
    bad[1][0] = np.nan
    bad[2][1] = (5000.0, 10.0)
    bad[3][2] = (-3.0, 2000.0)
    res = reconstruct_frame(rig, bad)
    assert len(res) >= 9
    assert any("NaN" in n for n in res.notes) and any("outside" in n for n in res.notes)
    all_nan = [np.full((4, 2), np.nan)] * C
    res = reconstruct_frame(rig, all_nan)
    assert len(res) == 0 and res.notes
    one_cam_rig = CameraSet(rig.cameras[:1])
    res = reconstruct_frame(one_cam_rig, scene.points[0][:1])
    assert len(res) == 0 and res.notes


def test_input_errors_name_the_problem(rig):
    C = len(rig)
    with pytest.raises(InputError, match="6 cameras"):
        reconstruct_frame(rig, [np.zeros((0, 2))] * 5)
    with pytest.raises(InputError, match=r"shape \(N, 2\)"):
        reconstruct_frame(rig, [np.zeros((3, 3))] + [np.zeros((0, 2))] * (C - 1))
    with pytest.raises(InputError, match="one \\(N_i, 2\\) array per camera"):
        reconstruct_frame(rig, np.zeros((10, 2)))
    with pytest.raises(InputError, match="unknown matcher"):
        reconstruct_frame(rig, [np.zeros((0, 2))] * C, matcher="dlt")
    with pytest.raises(InputError, match="min_rays"):
        reconstruct_frame(rig, [np.zeros((0, 2))] * C, min_rays=1)
    with pytest.raises(InputError, match="gate_px"):
        reconstruct_frame(rig, [np.zeros((0, 2))] * C, gate_px=0)
    with pytest.raises(InputError, match="CameraSet"):
        reconstruct_frame("cal.toml", [np.zeros((0, 2))] * C)


def test_min_rays_three_reconstructs_only_confirmed(rig):
    scene = marker_scene(3, 40, rig=rig, seed=6)
    for f in range(3):
        res = reconstruct_frame(rig, scene.points[f], min_rays=3)
        assert np.all(res.cameras.sum(axis=1) >= 3)
