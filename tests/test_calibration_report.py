"""Quality figures of a calibration: reprojection RMS, coverage, lengths, 1 : N, warnings."""

import numpy as np

from core.calibration.report import (
    image_coverage,
    length_errors,
    one_in,
    quality_warnings,
    reprojection_rms,
    summary,
)
from core.camera.model import CameraSet
from core.reconstruct.triangulation import triangulate
from core.synth.rigs import observe, ring_rig


def test_reprojection_rms_is_per_camera_and_axis():
    res = np.array([[3.0, 0.0], [-3.0, 4.0], [1.0, 1.0], [0.0, 0.0]])
    cam = np.array([0, 0, 2, 2])
    rms, n = reprojection_rms(res, cam, 3)
    np.testing.assert_allclose(rms[0], [3.0, np.sqrt(8.0)])
    np.testing.assert_allclose(rms[2], [np.sqrt(0.5), np.sqrt(0.5)])
    assert np.all(np.isnan(rms[1]))
    np.testing.assert_array_equal(n, [2, 0, 2])


def test_coverage_counts_occupied_cells_of_a_10_by_10_grid():
    # camera 0: points in the 4 corner cells and twice in one middle cell; camera 1: none
    xy = np.array([[0, 0], [1279, 0], [0, 1023], [1279, 1023], [640, 512], [641, 513]], float)
    cov = image_coverage(xy, np.zeros(6, int), [(1280, 1024), (1280, 1024)])
    np.testing.assert_allclose(cov, [0.05, 0.0])
    full = np.stack(np.meshgrid(np.arange(64, 1280, 128), np.arange(51, 1024, 102.4)),
                    -1).reshape(-1, 2)
    assert image_coverage(full, np.zeros(len(full), int), [(1280, 1024)])[0] == 1.0


def test_triangulation_and_lengths_are_exact_without_noise():
    rig = ring_rig(4, seed=1)
    X = np.random.default_rng(2).uniform(-1, 1, (30, 1, 3)) + (0, 0, 1)
    obs = observe(rig, X)
    Xt, n = triangulate(list(rig), obs.camera, obs.frame, obs.xy, 30)
    np.testing.assert_allclose(Xt, X[:, 0], atol=1e-9)
    assert np.all(n >= 2)
    pairs = np.array([[0, 1], [2, 3]])
    true = np.linalg.norm(X[pairs[:, 0], 0] - X[pairs[:, 1], 0], axis=1)
    np.testing.assert_allclose(length_errors(Xt, pairs, true + 0.001), -0.001, atol=1e-9)
    # a point seen once is NaN and its pairs are dropped
    one = obs.subset(~((obs.frame == 5) & (obs.camera > 0)))
    Xo, n = triangulate(list(rig), one.camera, one.frame, one.xy, 30)
    assert np.all(np.isnan(Xo[5])) and n[5] == 1
    assert len(length_errors(Xo, [[5, 6], [7, 8]], [1.0, 1.0])) == 1


def test_one_in_is_the_vertical_field_of_view_over_the_length_rms():
    rig = ring_rig(3, seed=4)
    c = np.array([0.0, 0.0, 1.0])
    fov = np.mean([cam.size[1] * np.linalg.norm(cam.center - c) / cam.K[1, 1] for cam in rig])
    assert np.isclose(one_in(rig, c, 1e-4), fov / 1e-4)
    assert 3.0 < fov < 6.0  # 1024 px at f ≈ 1000–1400 px from about 5 m


def test_warnings_and_summary():
    rig = ring_rig(2, seed=1)
    md = {"method": "plate", "reprojection_rms_px": {"cam0": [0.05, 0.06], "cam1": [0.9, 0.2]},
          "observations": {"cam0": 100, "cam1": 80}, "coverage": {"cam0": 0.6, "cam1": 0.1},
          "length_rms_mm": 0.2, "length_bias_mm": -0.01, "one_in": 20000.0, "rejected": 1}
    w = quality_warnings(md)
    assert len(w) == 2 and all("cam1" in s for s in w)
    assert any("0.900 px" in s for s in w) and any("10%" in s for s in w)
    md["warnings"] = w
    text = summary(CameraSet(tuple(rig), md),
                   [dict(camera="cam1", frame=3, marker=7, residual_px=2.5)])
    for part in ("cam0", "cam1", "1 : 20,000", "camera cam1 frame 3 marker 7: 2.50 px",
                 "warning: camera cam1"):
        assert part in text
