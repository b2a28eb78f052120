"""Plate (SMAC) calibration and the ordering of unidentified plate blobs."""

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from core.calibration.grid import GridOrderError, fit_homography, order_grid, plate_coordinates
from core.calibration.plate import calibrate_plate, zhang_intrinsics
from core.camera.model import express_in
from core.errors import CalibrationError
from core.synth.rigs import plate_poses, plate_recording, ring_rig

SIGMA = 0.05
SIZES = [(1280, 1024)] * 6


@pytest.fixture(scope="module")
def rig():
    return ring_rig(6, seed=3)


@pytest.fixture(scope="module")
def plate():
    return plate_coordinates(6, 8, 0.2)


@pytest.fixture(scope="module")
def recording(rig, plate):
    # 12 poses in the middle of the volume facing pairs of cameras, then 4 poses close to
    # each camera where the plate fills much of its view
    poses = plate_poses(rig, 12, near=4, seed=5)
    obs, _, ref = plate_recording(rig, plate, poses, sigma_px=SIGMA, seed=6)
    return obs, express_in(rig, ref)


def _check_targets(cs, truth):
    for cam, true in zip(cs, truth, strict=True):
        assert abs(cam.K[0, 0] / true.K[0, 0] - 1) < 1e-3
        assert abs(cam.K[1, 1] / true.K[1, 1] - 1) < 1e-3
        assert abs(cam.K[0, 2] / true.K[0, 2] - 1) < 1e-3
        assert abs(cam.K[1, 2] / true.K[1, 2] - 1) < 1e-3
        assert np.linalg.norm(cam.center - true.center) < 1e-3  # about 5 m from the plate
    for rx, ry in cs.metadata["reprojection_rms_px"].values():
        assert rx < 1.1 * SIGMA and ry < 1.1 * SIGMA


def test_plate_coordinates_follow_the_documented_frame():
    p = plate_coordinates(6, 8, 0.1)
    assert p.shape == (48, 3)
    np.testing.assert_array_equal(p[0], [0, 0, 0])
    np.testing.assert_allclose(p[1], [0.1, 0, 0])  # X along the first row
    np.testing.assert_allclose(p[8], [0, 0.1, 0])  # next row along +Y
    np.testing.assert_allclose(p[7], [0.73, 0, 0])  # the orientation marker, offset 0.3 s
    assert np.all(p[:, 2] == 0)


def test_grid_ordering_recovers_every_full_view(rig, recording):
    obs, _ = recording
    rng = np.random.default_rng(0)
    n = 0
    for (f, c) in {(int(f), int(c)) for f, c in zip(obs.frame, obs.camera, strict=True)}:
        m = (obs.frame == f) & (obs.camera == c)
        if m.sum() != 48:
            continue
        perm = rng.permutation(48)
        xy, truth = obs.xy[m][perm], obs.marker[m][perm]
        np.testing.assert_array_equal(order_grid(xy), truth)
        np.testing.assert_array_equal(order_grid(xy * [-1, 1] + [2000, 0]), truth)  # mirrored
        n += 1
    assert n > 30


def test_grid_ordering_refuses_what_it_cannot_order():
    H = np.array([[900.0, 40, 200], [-30, 880, 150], [0.05, 0.02, 1]])
    good = cv2.perspectiveTransform(plate_coordinates(6, 8, 0.12)[None, :, :2], H)[0]
    assert np.array_equal(order_grid(good), np.arange(48))
    with pytest.raises(GridOrderError, match="found 47 blobs.*48 markers"):
        order_grid(good[:-1])
    with pytest.raises(GridOrderError, match="regular grid"):
        order_grid(np.random.default_rng(1).uniform(0, 1000, (48, 2)))
    symmetric = cv2.perspectiveTransform(
        plate_coordinates(6, 8, 0.12, offset=0.0)[None, :, :2], H)[0]
    with pytest.raises(GridOrderError, match="orientation"):
        order_grid(symmetric)


def test_zhang_initial_intrinsics_are_exact_for_ideal_views(rig, plate):
    cam = ring_rig(1, seed=4, distortion=False)[0]
    poses = plate_poses(rig.replace(cameras=[cam]), 0, near=4, near_distance=3.0, seed=2)
    Hs = []
    for T in poses:
        X = plate @ T[:3, :3].T + T[:3, 3]
        Hs.append(fit_homography(plate[:, :2], cam.project(X)))
    np.testing.assert_allclose(zhang_intrinsics(Hs, cam.size), cam.K, rtol=1e-8, atol=1e-6)


def test_plate_with_unidentified_blobs_reaches_the_targets(rig, plate, recording):
    obs, truth = recording
    cs, pr = calibrate_plate(rig.names, obs.frame, obs.camera, obs.xy, plate,
                             grid=(6, 8, 0.3), sizes=SIZES)
    _check_targets(cs, truth)
    np.testing.assert_allclose(pr.poses[0], np.eye(4))
    md = cs.metadata
    assert md["method"] == "plate" and md["reference"] == "plate pose 0"
    assert md["views_identified_by_prediction"] > 0
    assert md["length_rms_mm"] < 0.5 and abs(md["length_bias_mm"]) < 0.1
    assert md["one_in"] > 5000
    assert set(md["coverage"]) == set(rig.names)


def test_plate_with_identified_points_reaches_the_targets(rig, plate, recording):
    obs, truth = recording
    cs, pr = calibrate_plate(rig.names, obs.frame, obs.camera, obs.xy, plate,
                             marker=obs.marker, sizes=SIZES)
    _check_targets(cs, truth)
    assert pr.skipped == []


def test_bad_recordings_say_what_to_record(rig, plate, recording):
    obs, _ = recording
    args = (rig.names,)

    def run(o, **kw):
        kw.setdefault("grid", (6, 8, 0.3))
        return calibrate_plate(*args, o.frame, o.camera, o.xy, plate, sizes=SIZES, **kw)

    with pytest.raises(CalibrationError, match="2 pose.*at least 3 poses"):
        run(obs.subset(obs.frame < 2))
    # pose 3 only half in view everywhere: it cannot be ordered, so no camera saw it
    cut = (obs.frame != 3) | (obs.marker < 24)
    with pytest.raises(CalibrationError, match="pose 3 was seen by no camera.*24 blobs"):
        run(obs.subset(cut))
    # cam2 never sees the whole plate
    partial = (obs.camera != 2) | (obs.marker != 5)
    with pytest.raises(CalibrationError, match="camera cam2 never saw the whole plate"):
        run(obs.subset(partial), marker=obs.marker[partial], grid=None)
    with pytest.raises(CalibrationError, match="not coplanar.*dlt"):
        calibrate_plate(*args, obs.frame, obs.camera, obs.xy, plate + [0, 0, 0.1] * (
            np.arange(48) % 2)[:, None], marker=obs.marker, sizes=SIZES)


def test_cameras_sharing_no_pose_are_reported(rig, plate):
    # poses close to each camera only: no pose links the cameras
    poses = plate_poses(rig, 0, near=3, seed=1)
    obs, _, _ = plate_recording(rig, plate, poses, sigma_px=SIGMA, seed=2)
    obs = obs.subset(obs.camera == obs.frame // 3)  # each seen by its own camera only
    with pytest.raises(CalibrationError, match="share no plate pose with the reference"):
        calibrate_plate(rig.names, obs.frame, obs.camera, obs.xy, plate, marker=obs.marker,
                        sizes=SIZES)


OPENCV_DATA = [Path(os.environ.get("PRIMAS_OPENCV_DATA", "/nonexistent")),
               Path("/usr/share/doc/opencv-doc/examples/data")]


def test_real_chessboard_reproduces_opencvs_published_calibration():
    """OpenCV's sample set (Debian package ``opencv-doc``): 13 images of a 9 × 6 chessboard
    (25 mm squares) and the calibration shipped beside them, ``left_intrinsics.yml``
    (fixed aspect ratio, 5 distortion terms). Corners are found with OpenCV; the plate
    calibration with identified points must give the same focal length within 0.1 % and
    principal point within 2 px."""
    data = next((d for d in OPENCV_DATA if (d / "left_intrinsics.yml").is_file()), None)
    if data is None:
        pytest.skip("OpenCV sample images absent (apt-get install opencv-doc, or set "
                    "PRIMAS_OPENCV_DATA to its examples/data folder)")
    fs = cv2.FileStorage(str(data / "left_intrinsics.yml"), cv2.FILE_STORAGE_READ)
    K_pub = fs.getNode("camera_matrix").mat()
    square = fs.getNode("square_size").real()
    images = cv2.FileStorage(str(data / "calibration.yml"), cv2.FILE_STORAGE_READ)
    node = images.getNode("images")
    obj = np.zeros((54, 3))
    obj[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * square
    frame, xy = [], []
    for i in range(node.size()):
        g = cv2.imread(str(data / node.at(i).string()), cv2.IMREAD_GRAYSCALE)
        ok, c = cv2.findChessboardCorners(g, (9, 6))
        assert ok
        c = cv2.cornerSubPix(g, c, (11, 11), (-1, -1),
                             (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01))
        frame.append(np.full(54, i))
        xy.append(c.reshape(-1, 2))
    frame, xy = np.concatenate(frame), np.vstack(xy).astype(float)
    cs, _ = calibrate_plate(["left"], frame, np.zeros(len(frame), int), xy, obj,
                            marker=np.tile(np.arange(54), len(xy) // 54), sizes=[(640, 480)],
                            free=("focal", "principal_point", "k1", "k2", "tangential", "k3",
                                  "extrinsics"), loss="linear", reject_k=None)
    K = cs[0].K
    assert abs(K[0, 0] / K_pub[0, 0] - 1) < 1e-3
    assert abs(K[0, 2] - K_pub[0, 2]) < 2.0 and abs(K[1, 2] - K_pub[1, 2]) < 2.0
