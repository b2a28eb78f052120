"""DLT and Hatze's modified DLT from 3-D control points."""

import numpy as np
import pytest

from core.calibration.dlt import calibrate_dlt, decompose_projection, dlt, modified_dlt
from core.errors import CalibrationError
from core.synth.rigs import control_object, control_recording, ring_rig

SIGMA = 0.05


@pytest.fixture(scope="module")
def rig():
    return ring_rig(6, seed=3)


@pytest.fixture(scope="module")
def control():
    # a volume-filling 3-D control frame: 8 × 8 × 6 markers over 3.6 × 3.6 × 2.4 m
    return control_object((3.6, 3.6, 2.4), (8, 8, 6))


@pytest.fixture(scope="module")
def calibrated(rig, control):
    obs = control_recording(rig, control, sigma_px=SIGMA, seed=4)
    cs, res = calibrate_dlt(rig.names, (obs.camera, obs.marker, obs.xy), control,
                            size=(1280, 1024))
    return cs, res


def test_linear_dlt_is_exact_without_noise_and_distortion(control):
    rig = ring_rig(3, seed=8, distortion=False)
    obs = control_recording(rig, control, sigma_px=0.0)
    for ci, cam in enumerate(rig):
        m = obs.camera == ci
        for solve in (dlt, modified_dlt):
            K, R, t = decompose_projection(solve(control[obs.marker[m]], obs.xy[m]))
            np.testing.assert_allclose(K, cam.K, atol=1e-7 * cam.K[0, 0])
            np.testing.assert_allclose(R, cam.R, atol=1e-9)
            np.testing.assert_allclose(t, cam.t, atol=1e-8)


def test_modified_dlt_has_zero_skew_where_the_classical_one_does_not(control):
    rig = ring_rig(1, seed=9, distortion=False)
    obs = control_recording(rig, control, sigma_px=0.5, seed=1)
    X, uv = control[obs.marker], obs.xy
    K11, _, _ = decompose_projection(dlt(X, uv))
    Km, _, _ = decompose_projection(modified_dlt(X, uv))
    assert abs(K11[0, 1]) > 1e-3
    assert abs(Km[0, 1]) < 1e-6 * Km[0, 0]
    assert abs(Km[0, 0] / rig[0].K[0, 0] - 1) < 2e-3


def test_decomposition_is_proper_with_positive_focal_lengths(control):
    cam = ring_rig(1, seed=2, distortion=False)[0]
    P = cam.P * -3.7  # any scale, also negative
    K, R, t = decompose_projection(P)
    assert K[0, 0] > 0 and K[1, 1] > 0 and K[2, 2] == 1.0
    assert np.isclose(np.linalg.det(R), 1.0)
    np.testing.assert_allclose(R, cam.R, atol=1e-12)
    np.testing.assert_allclose(t, cam.t, atol=1e-12)


def test_dlt_with_refinement_reaches_the_targets(rig, calibrated):
    cs, res = calibrated
    for cam, true in zip(cs, rig, strict=True):
        assert abs(cam.K[0, 0] / true.K[0, 0] - 1) < 1e-3
        assert abs(cam.K[1, 1] / true.K[1, 1] - 1) < 1e-3
        assert abs(cam.K[0, 2] / true.K[0, 2] - 1) < 1e-3
        assert abs(cam.K[1, 2] / true.K[1, 2] - 1) < 1e-3
        assert np.linalg.norm(cam.center - true.center) < 1e-3  # cameras ~5 m away
    for rx, ry in cs.metadata["reprojection_rms_px"].values():
        assert rx < 1.1 * SIGMA and ry < 1.1 * SIGMA
    assert cs.metadata["method"] == "modified dlt"
    assert cs.metadata["length_rms_mm"] < 0.5
    assert cs.metadata["one_in"] > 5000


def test_coplanar_control_points_are_refused(rig):
    flat = control_object((2.0, 2.0, 0.0), (6, 6, 1))
    obs = control_recording(rig, flat, sigma_px=SIGMA)
    with pytest.raises(CalibrationError, match="coplanar.*plate"):
        calibrate_dlt(rig.names, (obs.camera, obs.marker, obs.xy), flat, size=(1280, 1024))


def test_too_few_points_and_unseen_cameras_are_refused(rig, control):
    obs = control_recording(rig, control, sigma_px=SIGMA)
    few = obs.subset(obs.marker < 5)
    few_ctrl = control  # markers 0..4 of the lattice
    with pytest.raises(CalibrationError, match="at least 6"):
        calibrate_dlt(rig.names, (few.camera, few.marker, few.xy), few_ctrl)
    some = obs.subset(obs.camera != 2)
    with pytest.raises(CalibrationError, match="camera cam2 saw none of the control points"):
        calibrate_dlt(rig.names, (some.camera, some.marker, some.xy), control)
