"""Stick (wand) calibration: marker identity in the images, inherent scale, accuracy against
the truth with and without internal parameters, the 10 m rotor seen from 30–60 m, and the
errors for bad recordings."""

import numpy as np
import pytest

from core.calibration.stick import (
    axis_rvecs,
    calibrate_stick,
    identify_wand_images,
    pair_rod_markers,
)
from core.errors import CalibrationError, InputError
from core.synth.rigs import observe
from core.synth.volume import (
    DEFAULT_WAND,
    ROTOR_WAND,
    accuracy,
    rotor_recording,
    rotor_rig,
    volume_rig,
    wand_wave,
)

SIGMA = 0.02


@pytest.fixture(scope="module")
def rig():
    return volume_rig(seed=1)


def _wand(rig, n, positions=DEFAULT_WAND, seed=2):
    return observe(rig, wand_wave(n, positions=positions, seed=seed), sigma_px=SIGMA,
                   seed=seed + 1)


def _rms_ok(res, n_cameras, factor=1.1):
    b = res.bundle
    for ci in range(n_cameras):
        r = b.residuals[b.inlier & (b.camera == ci)]
        assert np.sqrt(np.mean(r ** 2)) < factor * SIGMA


def test_wand_markers_are_identified_from_the_images(rig):
    obs = _wand(rig, 300)
    marker = identify_wand_images(list(rig), obs.frame, obs.camera, obs.xy, DEFAULT_WAND)
    got = marker >= 0
    assert got.mean() > 0.95
    assert np.array_equal(marker[got], obs.marker[got])
    # shuffled blob order within each image changes nothing
    order = np.random.default_rng(0).permutation(len(obs))
    m2 = identify_wand_images(list(rig), obs.frame[order], obs.camera[order], obs.xy[order],
                              DEFAULT_WAND)
    assert np.array_equal(m2, marker[order])


def test_rod_ends_are_paired_across_cameras(rig):
    obs = _wand(rig, 200, positions=(0.0, 0.5))
    marker = pair_rod_markers(list(rig), obs.frame, obs.camera, obs.xy)
    got = marker >= 0
    assert got.mean() > 0.9
    # the same physical marker carries the same label in every camera of a frame
    for f in np.unique(obs.frame[got])[:50]:
        m = got & (obs.frame == f)
        same = marker[m] == obs.marker[m]
        assert same.all() or (~same).all()


def test_axis_rvecs_turn_x_into_the_direction():
    from core.calibration.bundle import rodrigues_batch

    d = np.vstack([np.random.default_rng(1).normal(size=(20, 3)), [[1, 0, 0], [-1, 0, 0]]])
    R = rodrigues_batch(axis_rvecs(d))
    np.testing.assert_allclose(R[:, :, 0], d / np.linalg.norm(d, axis=1, keepdims=True),
                               atol=1e-12)


@pytest.fixture(scope="module")
def wand_2000(rig):
    obs = _wand(rig, 2000, seed=5)
    return calibrate_stick(list(rig), obs.frame, obs.camera, obs.xy)


def test_stick_reaches_the_targets(rig, wand_2000):
    """The issue's targets: 2000 frames, 0.02 px noise, true internal parameters."""
    cs, res = wand_2000
    _rms_ok(res, len(rig))
    acc = accuracy(cs, rig)
    print("stick, 2000 frames:", acc)
    assert acc["one_in"] > 20_000
    assert acc["point_ratio"] < 1.2
    md = cs.metadata
    assert md["method"] == "stick" and md["rod_poses"] > 1900
    assert md["one_in"] > 20_000 and abs(md["length_bias_mm"]) < 0.05
    assert md["rod_positions_m"] == list(DEFAULT_WAND)


def test_two_marker_rod(rig):
    obs = _wand(rig, 600, positions=(0.0, 0.5), seed=7)
    cs, res = calibrate_stick(list(rig), obs.frame, obs.camera, obs.xy, positions=(0.0, 0.5))
    _rms_ok(res, len(rig))
    assert accuracy(cs, rig)["one_in"] > 20_000


def test_without_intrinsics_from_a_nominal_focal_length(rig):
    obs = _wand(rig, 500, seed=9)
    nominal = [c.replace(K=[[950.0, 0, 639.5], [0, 950.0, 511.5], [0, 0, 1]], dist=np.zeros(5))
               for c in rig]
    cs, res = calibrate_stick(nominal, obs.frame, obs.camera, obs.xy, intrinsics=False)
    for c, t in zip(cs, rig, strict=True):
        assert abs(c.K[0, 0] / t.K[0, 0] - 1) < 1e-3
        assert np.max(np.abs(c.K[:2, 2] - t.K[:2, 2])) < 2.0
    acc = accuracy(cs, rig)
    assert acc["one_in"] > 10_000
    _rms_ok(res, len(rig))


@pytest.mark.slow
def test_without_intrinsics_2000_frames(rig):
    obs = _wand(rig, 2000, seed=11)
    nominal = [c.replace(K=[[950.0, 0, 639.5], [0, 950.0, 511.5], [0, 0, 1]], dist=np.zeros(5))
               for c in rig]
    cs, res = calibrate_stick(nominal, obs.frame, obs.camera, obs.xy, intrinsics=False)
    df = [abs(c.K[0, 0] / t.K[0, 0] - 1) for c, t in zip(cs, rig, strict=True)]
    acc = accuracy(cs, rig)
    print("stick without intrinsics, 2000 frames: max focal error", max(df), acc)
    assert max(df) < 1e-3 and acc["one_in"] > 10_000
    _rms_ok(res, len(rig))


def test_rotor_seen_from_30_to_60_m():
    rig = rotor_rig(seed=1)
    rec = rotor_recording(600, seed=2)
    obs = observe(rig, rec, sigma_px=SIGMA, seed=3)
    cs, res = calibrate_stick(list(rig), obs.frame, obs.camera, obs.xy, positions=ROTOR_WAND)
    _rms_ok(res, len(rig))
    test = rotor_recording(300, positions=(-5.0, 5.0), seed=4)
    acc = accuracy(cs, rig, recording=test, length=10.0)
    print("rotor:", acc)
    assert acc["one_in"] > 20_000
    assert acc["point_ratio"] < 1.5


def test_bad_input(rig):
    obs = _wand(rig, 200, seed=13)
    with pytest.raises(InputError, match="must differ by more than 10 %"):
        calibrate_stick(list(rig), obs.frame, obs.camera, obs.xy, positions=(0.0, 0.25, 0.5))
    with pytest.raises(InputError, match="increasing order"):
        calibrate_stick(list(rig), obs.frame, obs.camera, obs.xy, positions=(0.5, 0.0))
    few = obs.subset((obs.camera != 4) | (obs.frame < 12))
    with pytest.raises(CalibrationError, match="camera cam4 saw the wand in 12 frames.*"
                                               "wave it in front of cam4"):
        calibrate_stick(list(rig), few.frame, few.camera, few.xy)
    # the wrong wand: its blobs never fit the given spacing
    wrong = _wand(rig, 200, positions=(0.0, 0.3, 0.4), seed=15)
    with pytest.raises(CalibrationError, match="saw the wand in 0 frames.*given spacing"):
        calibrate_stick(list(rig), wrong.frame, wrong.camera, wrong.xy)


def test_hidden_markers_and_stray_blobs(rig):
    """10 % of the marker images hidden, 300 stray blobs: images with part of the wand, or a
    stray blob beside it, are identified by the adjusted rod poses; no blob is mistaken."""
    w = observe(rig, wand_wave(800, seed=2), sigma_px=SIGMA, occlusion=0.1, seed=3)
    rng = np.random.default_rng(0)
    fr, cm = rng.integers(0, 800, 300), rng.integers(0, 8, 300)
    frame = np.concatenate([w.frame, fr])
    camera = np.concatenate([w.camera, cm])
    xy = np.vstack([w.xy, rng.uniform((0, 0), (1280, 1024), (300, 2))])
    cs, res = calibrate_stick(list(rig), frame, camera, xy)
    truth = np.concatenate([w.marker, -np.ones(300, int)])
    used = res.marker >= 0
    assert np.array_equal(res.marker[used], truth[used])
    assert used.sum() > 0.99 * len(w)
    assert accuracy(cs, rig)["one_in"] > 20_000


@pytest.mark.slow
def test_rotor_without_intrinsics():
    rig = rotor_rig(seed=1)
    obs = observe(rig, rotor_recording(2000, seed=2), sigma_px=SIGMA, seed=3)
    nominal = [c.replace(K=[[1.03 * c.K[0, 0], 0, 639.5], [0, 1.03 * c.K[0, 0], 511.5],
                            [0, 0, 1]], dist=np.zeros(5)) for c in rig]
    cs, _ = calibrate_stick(nominal, obs.frame, obs.camera, obs.xy, positions=ROTOR_WAND,
                            intrinsics=False)
    df = [abs(c.K[0, 0] / t.K[0, 0] - 1) for c, t in zip(cs, rig, strict=True)]
    acc = accuracy(cs, rig, recording=rotor_recording(300, positions=(-5.0, 5.0), seed=4),
                   length=10.0)
    print("rotor without intrinsics: max focal error", max(df), acc)
    assert max(df) < 1e-3 and acc["one_in"] > 10_000


def test_a_wand_kept_in_one_plane(rig):
    W = wand_wave(300, seed=17)
    W[..., 2] = 1.0  # every marker at one height: the wand never tilts or rises
    obs = observe(rig, W, sigma_px=SIGMA, seed=18)
    with pytest.raises(CalibrationError, match="stayed in one plane"):
        calibrate_stick(list(rig), obs.frame, obs.camera, obs.xy)


# --- primas calibrate stick ---------------------------------------------------------------


def test_cli_stick(rig, tmp_path, capsys):
    from core.cli import main
    from core.formats.calibration_toml import load_calibration, save_calibration
    from core.formats.observations_csv import write_observations

    save_calibration(tmp_path / "intr.toml", rig)
    w = _wand(rig, 500, seed=21)
    write_observations(tmp_path / "wand.csv", w.to_observations(identified=False))
    out = tmp_path / "stick.toml"
    assert main(["calibrate", "stick", str(tmp_path / "wand.csv"), "--distances", "0.2,0.3",
                 "--intrinsics", str(tmp_path / "intr.toml"), "--out", str(out)]) == 0
    assert "differential accuracy 1 :" in capsys.readouterr().out
    cal = load_calibration(out)
    assert cal.metadata["method"] == "stick" and accuracy(cal, rig)["one_in"] > 20_000
    # nominal focal length instead of internal parameters
    out2 = tmp_path / "stick_f.toml"
    assert main(["calibrate", "stick", str(tmp_path / "wand.csv"), "--focal", "950",
                 "--size", "1280,1024", "--out", str(out2)]) == 0
    cal2 = load_calibration(out2)
    for c, t in zip(cal2, rig, strict=True):
        assert abs(c.K[0, 0] / t.K[0, 0] - 1) < 1e-3
    # bad input
    for argv, message in [
        ([], "stick needs the internal parameters"),
        (["--focal", "950"], "needs the image size"),
        (["--focal", "950", "--size", "1280,1024", "--distances", "0.2,x"],
         "--distances must be metres"),
        (["--intrinsics", str(tmp_path / "intr.toml"), "--distances", "0.25,0.25"],
         "must differ by more than 10 %"),
    ]:
        assert main(["calibrate", "stick", str(tmp_path / "wand.csv"), "--out",
                     str(tmp_path / "bad.toml"), *argv]) == 1
        assert message in capsys.readouterr().err
