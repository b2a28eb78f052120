"""The shared bundle adjustment: Jacobian, convergence, gauge, robust loss, rejection."""

import cv2
import numpy as np
import pytest

from core.calibration import solver as solver_mod
from core.calibration.bundle import (
    Bundle,
    _Layout,
    camera_from_params,
    camera_params,
    rodrigues_batch,
)
from core.errors import CalibrationError, InputError
from core.synth.rigs import observe, ring_rig

ALL = ("focal", "aspect", "principal_point", "k1", "k2", "tangential", "k3", "extrinsics")


def _perturbed(rig, rng, *, keep_first=True, dt=0.01, df=0.003):
    cams = []
    for i, c in enumerate(rig):
        if keep_first and i == 0:
            cams.append(c)
            continue
        K = c.K.copy()
        K[0, 0] *= 1 + df
        K[1, 1] *= 1 + df
        R = cv2.Rodrigues(rng.normal(0, 2e-3, 3))[0] @ c.R
        cams.append(c.replace(K=K, R=R, t=c.t + rng.normal(0, dt, 3)))
    return cams


def test_rodrigues_batch_matches_opencv():
    rng = np.random.default_rng(1)
    r = np.vstack([rng.normal(0, 1, (20, 3)), rng.normal(0, 1e-6, (3, 3)), np.zeros((1, 3))])
    R = rodrigues_batch(r)
    for ri, Ri in zip(r, R, strict=True):
        np.testing.assert_allclose(Ri, cv2.Rodrigues(ri)[0], atol=1e-12)


def test_camera_params_roundtrip():
    cam = ring_rig(1, seed=2)[0]
    back = camera_from_params(cam, camera_params(cam))
    for a in ("K", "dist", "R", "t"):
        np.testing.assert_allclose(getattr(back, a), getattr(cam, a), atol=1e-12)


def test_analytic_jacobian_matches_finite_differences():
    rig = ring_rig(3, seed=1)
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (4, 3, 3)) + (0, 0, 1)
    obs = observe(rig, X, sigma_px=0.1, seed=2)
    cams = [c.replace(K=c.K + [[0, 0.5, 0], [0, 0, 0], [0, 0, 0]]) for c in rig]
    b = Bundle(cams, free=ALL, shared=("k3",))
    pts = b.add_points(X.reshape(-1, 3)[:6])
    m = obs.frame * 3 + obs.marker < 6
    b.observe_points(pts, obs.camera[m], (obs.frame * 3 + obs.marker)[m], obs.xy[m])
    plate = b.add_rigid([[0, 0, 0], [0.3, 0, 0], [0, 0.2, 0.01]], rng.normal(0, 1, (4, 3)),
                        X[:, 0], fixed=[True, False, False, False])
    b.observe_rigid(plate, obs.camera, obs.frame, obs.marker, obs.xy)
    rod = b.add_rigid([[0, 0, 0], [0.2, 0, 0], [0.5, 0, 0]], rng.normal(0, 1, (4, 3)), X[:, 1])
    b.observe_rigid(rod, obs.camera, obs.frame, obs.marker, obs.xy)
    lay = _Layout(b)
    x = lay.x0 + rng.normal(0, 1e-3, lay.n_free)
    J = lay.jacobian(x, None).toarray()
    Jn = np.zeros_like(J)
    eps = 1e-6
    for k in range(lay.n_free):
        d = np.zeros(lay.n_free)
        d[k] = eps
        Jn[:, k] = (lay.residuals(x + d, None) - lay.residuals(x - d, None)) / (2 * eps)
    scale = np.abs(Jn).max(axis=0) + 1e-9
    assert np.max(np.abs(J - Jn).max(axis=0) / scale) < 1e-5


def _align_x(v):
    """A rotation matrix taking the x axis to the direction of ``v``."""
    x = v / np.linalg.norm(v)
    y = np.cross([0.0, 0.0, 1.0], x)
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


def _points_problem(seed=3, n_frames=150, sigma=0.05, outliers=0):
    rig = ring_rig(4, radius=4.0, seed=seed)
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1.2, 1.2, (n_frames, 1, 3)) * (1, 1, 0.6) + (0, 0, 1)
    obs = observe(rig, X, sigma_px=sigma, seed=seed + 1)
    bad = rng.choice(len(obs), outliers, replace=False) if outliers else np.zeros(0, int)
    obs.xy[bad] += rng.choice([-1, 1], (len(bad), 2)) * rng.uniform(5, 20, (len(bad), 2))
    # a rod with two markers 0.5 m apart fixes the scale
    Y = rng.uniform(-1, 1, (40, 3)) * (1, 1, 0.5) + (0, 0, 1)
    d = rng.normal(size=(40, 3))
    d[:3] = [[-1, 0.05, 0.02], [-1, 0, 0.08], [1, 0.03, 0]]  # near the x axis, both ways
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rod = np.stack([Y, Y + 0.5 * d], axis=1)
    robs = observe(rig, rod, sigma_px=sigma, seed=seed + 2)
    return rig, X, obs, bad, rod, robs


def _solve_points(rig, X, obs, rod, robs, **kw):
    rng = np.random.default_rng(7)
    b = Bundle(_perturbed(rig, rng, df=0.0), free={c.name: (("extrinsics",) if i else ()) for i, c in
                                           enumerate(rig)})
    pts = b.add_points(X.reshape(-1, 3) + rng.normal(0, 0.01, (len(X), 3)))
    b.observe_points(pts, obs.camera, obs.frame, obs.xy, frame=obs.frame, marker=obs.marker)
    # initial rod poses: the true direction within ~6°, the position within 1 cm
    d = rod[:, 1] - rod[:, 0] + rng.normal(0, 0.05, (len(rod), 3))
    d[:3] = [[-0.5, 0, 0], [-0.5, 0.01, 0], [0.5, 0, 0]]  # also along ∓x exactly
    rv0 = [cv2.Rodrigues(_align_x(v))[0].ravel() for v in d]
    r = b.add_rigid([[0, 0, 0], [0.5, 0, 0]], rv0, rod[:, 0] + rng.normal(0, 0.01, (len(rod), 3)))
    b.observe_rigid(r, robs.camera, robs.frame, robs.marker, robs.xy, frame=robs.frame)
    return b.solve(**kw)


def test_free_points_and_rod_recover_the_cameras():
    rig, X, obs, _, rod, robs = _points_problem()
    res = _solve_points(rig, X, obs, rod, robs)
    for c, t in zip(res.cameras, rig, strict=True):
        assert np.linalg.norm(c.center - t.center) < 2e-3
    assert np.max(np.linalg.norm(res.points[0] - X[:, 0], axis=1)) < 2e-3
    rms = np.sqrt(np.mean(res.residuals[res.inlier] ** 2))
    assert 0.03 < rms < 0.055  # below σ = 0.05: each point absorbs 3 of its ~8 residuals
    # the rod's direction is found although its roll is not a parameter
    rv, tv = res.poses[0]
    ends = np.einsum("nij,j->ni", rodrigues_batch(rv), [0.5, 0, 0]) + tv
    assert np.max(np.linalg.norm(ends - rod[:, 1], axis=1)) < 3e-3


def test_outliers_are_rejected_and_reported():
    rig, X, obs, bad, rod, robs = _points_problem(outliers=6)
    res = _solve_points(rig, X, obs, rod, robs)
    n_pts = len(obs)
    rejected_idx = np.flatnonzero(~res.inlier[:n_pts])
    # every outlier goes; a point seen by only two or three cameras may lose a good
    # observation with it (its residual is inflated by the outlier), nothing else does
    assert set(bad) <= set(rejected_idx)
    assert set(obs.frame[rejected_idx]) == set(obs.frame[bad])
    assert res.inlier[n_pts:].all()
    assert len(res.rejected) == len(rejected_idx)
    reported = {(r["frame"], r["camera"]) for r in res.rejected}
    assert {(int(obs.frame[i]), rig.names[obs.camera[i]]) for i in bad} <= reported
    for r in res.rejected:
        assert r["camera"] in rig.names
        assert r["residual_px"] > 3 * 0.05
    for c, t in zip(res.cameras, rig, strict=True):
        assert np.linalg.norm(c.center - t.center) < 2e-3


def test_schur_step_agrees_with_dense_step(monkeypatch):
    rig, X, obs, _, rod, robs = _points_problem(n_frames=60)
    dense = _solve_points(rig, X, obs, rod, robs, reject_k=None)
    monkeypatch.setattr(solver_mod, "DENSE_LIMIT", 0)
    schur = _solve_points(rig, X, obs, rod, robs, reject_k=None)
    for a, b in zip(dense.cameras, schur.cameras, strict=True):
        np.testing.assert_allclose(a.t, b.t, atol=1e-7)
    np.testing.assert_allclose(dense.points[0], schur.points[0], atol=1e-7)


def test_scipy_trf_solver_reaches_the_same_minimum():
    rig, X, obs, _, rod, robs = _points_problem(n_frames=60)
    lm = _solve_points(rig, X, obs, rod, robs, reject_k=None, loss="linear")
    trf = _solve_points(rig, X, obs, rod, robs, reject_k=None, loss="linear", solver="trf")
    for a, b in zip(lm.cameras, trf.cameras, strict=True):
        np.testing.assert_allclose(a.center, b.center, atol=2e-5)


def test_shared_intrinsics_are_one_parameter():
    rig = ring_rig(3, seed=5, distortion=False)
    f = rig[0].K[0, 0]
    rig = rig.replace(cameras=[c.replace(K=np.array([[f, 0, 639.5], [0, f, 511.5], [0, 0, 1]]))
                               for c in rig])
    rng = np.random.default_rng(2)
    grid = np.stack(np.meshgrid(*[np.linspace(-1, 1, 5)] * 3, indexing="ij"), -1).reshape(-1, 3)
    obs = observe(rig, grid[None] + (0, 0, 1), sigma_px=0.02, seed=3)
    start = [c.replace(K=c.K * np.diag([1, 1, 0]) * (1 + rng.uniform(-0.01, 0.01)) + c.K * [[0, 0, 1], [0, 0, 1], [0, 0, 1]])
             for c in rig]
    b = Bundle(start, free=("focal", "extrinsics"), shared=("focal",))
    blk = b.add_rigid(grid + (0, 0, 1), np.zeros((1, 3)), np.zeros((1, 3)), fixed=True)
    b.observe_rigid(blk, obs.camera, 0, obs.marker, obs.xy)
    res = b.solve()
    fs = [c.K[0, 0] for c in res.cameras]
    assert max(fs) - min(fs) < 1e-9
    assert abs(fs[0] / f - 1) < 1e-4


def test_bad_input_is_reported():
    cams = list(ring_rig(2, seed=1))
    with pytest.raises(InputError, match="unknown parameter group 'zoom'"):
        Bundle(cams, free=("zoom",))
    with pytest.raises(InputError, match="extrinsics cannot be shared"):
        Bundle(cams, free=("extrinsics",), shared=("extrinsics",))
    with pytest.raises(InputError, match="unknown cameras"):
        Bundle(cams, free={"camX": ("focal",)})
    with pytest.raises(CalibrationError, match="no observations"):
        Bundle(cams).solve()
    b = Bundle(cams)
    blk = b.add_points(np.zeros((2, 3)))
    with pytest.raises(InputError, match="camera index out of range"):
        b.observe_points(blk, [5], [0], [[1.0, 2.0]])
    with pytest.raises(InputError, match=r"shape \(N, 2\)"):
        b.observe_points(blk, [0], [0], [1.0, 2.0, 3.0])
    with pytest.raises(InputError, match="finite"):
        b.observe_points(blk, [0], [0], [[np.nan, 2.0]])
    with pytest.raises(InputError, match="unknown solver"):
        b.observe_points(blk, [0], [0], [[1.0, 2.0]])
        b.solve(solver="magic")
