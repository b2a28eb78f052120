"""Floor: world axes and origin from an L-frame recorded after calibration."""

import re

import numpy as np
import pytest

from core.calibration.floor import (
    DEFAULT_LFRAME,
    calibrate_floor,
    identify_by_distances,
    similarity,
    transform_cameras,
)
from core.camera.model import express_in
from core.errors import CalibrationError, InputError
from core.synth.rigs import observe
from core.synth.volume import lframe_local, lframe_recording, volume_rig, wand_wave

SIGMA = 0.02


@pytest.fixture(scope="module")
def rig():
    return volume_rig(seed=1)


def _pose(yaw_deg=30.0, origin=(0.4, -0.3, 0.0)):
    a = np.deg2rad(yaw_deg)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    T[:3, 3] = origin
    return T


def _frame_errors(ours, truth):
    """Axis angle (deg) and origin distance (m) between two calibrations' world frames."""
    a, b = ours[0], truth[0]
    A = b.R.T @ a.R  # X_truth = A X_ours + o
    o = b.R.T @ (a.t - b.t)
    ang = np.degrees(np.arccos(np.clip((np.trace(A) - 1) / 2, -1, 1)))
    return ang, np.linalg.norm(o)


def _in_some_frame(rig):
    """The rig expressed in an arbitrary world (as a calibration might deliver it)."""
    T = np.eye(4)
    c = np.cos(0.7)
    s = np.sin(0.7)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    T[:3, 3] = (1.0, 2.0, -0.5)
    return express_in(rig, T)


def test_floor_sets_axes_and_origin(rig):
    T = _pose()
    obs, _ = lframe_recording(rig, T, n_frames=20, sigma_px=SIGMA, seed=2)
    cal = _in_some_frame(rig).replace(method="stick", warnings=[])
    cs, res = calibrate_floor(cal, obs.frame, obs.camera, obs.xy)
    truth = express_in(rig, T)
    ang, org = _frame_errors(list(cs), list(truth))
    assert ang < 0.05 and org < 0.5e-3
    for c, t in zip(cs, truth, strict=True):
        np.testing.assert_allclose(c.center, t.center, atol=1e-3)
    assert res.frames == 20 and abs(res.scale - 1) < 1e-3 and res.fit_rms_mm < 0.1
    md = cs.metadata
    assert md["method"] == "stick" and md["reference"].startswith("L-frame")
    assert md["floor"]["markers"] == list(DEFAULT_LFRAME) and md["warnings"] == []


def test_floor_after_a_wand_calibration(rig):
    """The whole chain: stick calibration (world = cam0), then the floor."""
    from core.calibration.stick import calibrate_stick

    w = observe(rig, wand_wave(800, seed=3), sigma_px=SIGMA, seed=4)
    cal, _ = calibrate_stick(list(rig), w.frame, w.camera, w.xy)
    T = _pose(-50.0, (-0.6, 0.2, 0.0))
    obs, _ = lframe_recording(rig, T, n_frames=30, sigma_px=SIGMA, seed=5)
    cs, res = calibrate_floor(cal, obs.frame, obs.camera, obs.xy)
    ang, org = _frame_errors(list(cs), list(express_in(rig, T)))
    print(f"floor after stick: axes {ang:.4f} deg, origin {org * 1e3:.3f} mm")
    assert ang < 0.05 and org < 0.5e-3


def test_identified_markers_and_a_wrong_scale_is_reported(rig):
    T = _pose(10.0)
    obs, _ = lframe_recording(rig, T, n_frames=5, sigma_px=SIGMA, seed=6)
    big = transform_cameras(rig, np.eye(3), np.zeros(3), scale=1 / 1.01)  # lengths 1 % long
    cs, res = calibrate_floor(big, obs.frame, obs.camera, obs.xy, marker=obs.marker)
    assert abs(res.scale - 1.01) < 1e-4
    assert any(re.search(r"measures \+(0\.99|1\.00)\d %", w) for w in cs.metadata["warnings"])


def test_similarity_recovers_a_known_transform():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(6, 3))
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    s, Rf, t = similarity(A, 1.3 * A @ R.T + (1, 2, 3))
    assert abs(s - 1.3) < 1e-12
    np.testing.assert_allclose(Rf, R, atol=1e-12)
    np.testing.assert_allclose(t, (1, 2, 3), atol=1e-12)


def test_identify_by_distances():
    _, local = lframe_local()
    X = local[[2, 0, 3, 1]] + 0.0001
    rows, cost = identify_by_distances(np.vstack([X, [[5, 5, 5]]]), local, tol=0.005)
    np.testing.assert_array_equal(X[rows], local + 0.0001)
    square = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.0]])
    assert identify_by_distances(square, square, tol=0.01) is None  # symmetric: ambiguous


def test_bad_input(rig):
    obs, _ = lframe_recording(rig, _pose(), n_frames=3, sigma_px=SIGMA, seed=7)
    with pytest.raises(InputError, match="on one line"):
        calibrate_floor(rig, obs.frame, obs.camera, obs.xy,
                        local=[[0, 0, 0], [0.2, 0, 0], [0.5, 0, 0]])
    with pytest.raises(CalibrationError, match="not found in any of the 3 frames"):
        calibrate_floor(rig, obs.frame, obs.camera, obs.xy,
                        local=[[0, 0, 0], [0.5, 0, 0], [0, 0.2, 0]])


def test_cli_floor(rig, tmp_path, capsys):
    from core.cli import main
    from core.formats.calibration_toml import load_calibration, save_calibration
    from core.formats.observations_csv import write_observations

    cal = _in_some_frame(rig).replace(method="stick")
    save_calibration(tmp_path / "cal.toml", cal)
    T = _pose(25.0, (0.2, 0.5, 0.0))
    obs, _ = lframe_recording(rig, T, n_frames=10, sigma_px=SIGMA, seed=8)
    write_observations(tmp_path / "lframe.csv", obs.to_observations(identified=False))
    out = tmp_path / "floor.toml"
    assert main(["calibrate", "floor", str(tmp_path / "lframe.csv"), "--calibration",
                 str(tmp_path / "cal.toml"), "--out", str(out)]) == 0
    assert "L-frame found in 10 frames" in capsys.readouterr().out
    got = load_calibration(out)
    ang, org = _frame_errors(list(got), list(express_in(rig, T)))
    assert ang < 0.05 and org < 0.5e-3
    assert got.metadata["reference"].startswith("L-frame")
    # identified markers with a custom L-frame file
    names, local = lframe_local()
    (tmp_path / "lf.csv").write_text("marker,x,y,z\n" + "".join(
        f"{n},{x},{y},{z}\n" for n, (x, y, z) in zip(names, local, strict=True)))
    write_observations(tmp_path / "lframe_id.csv", obs.to_observations(marker_names=names))
    assert main(["calibrate", "floor", str(tmp_path / "lframe_id.csv"), "--calibration",
                 str(tmp_path / "cal.toml"), "--lframe", str(tmp_path / "lf.csv"), "--out",
                 str(out)]) == 0
    capsys.readouterr()
    # bad input: no calibration; cameras the calibration does not know
    assert main(["calibrate", "floor", str(tmp_path / "lframe.csv"), "--out", str(out)]) == 1
    assert "floor needs --calibration" in capsys.readouterr().err
    sub = rig.replace(cameras=list(rig)[:4])
    save_calibration(tmp_path / "sub.toml", sub)
    assert main(["calibrate", "floor", str(tmp_path / "lframe.csv"), "--calibration",
                 str(tmp_path / "sub.toml"), "--out", str(out)]) == 1
    assert "rename them" in capsys.readouterr().err
