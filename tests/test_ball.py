"""Single-marker (ball) calibration on the simulated 8-camera volume: accuracy against the
truth, the rod's scale, a given initial estimate, and the errors for bad recordings."""

import cv2
import numpy as np
import pytest

from core.calibration.ball import calibrate_ball, single_blob
from core.calibration.stick import static_reflections
from core.errors import CalibrationError, InputError
from core.synth.rigs import observe
from core.synth.volume import accuracy, ball_wave, volume_rig, wand_wave

SIGMA = 0.02
ROD = 0.5


@pytest.fixture(scope="module")
def rig():
    return volume_rig(seed=1)


def _recordings(rig, n, n_rod=200, seed=2):
    ball = observe(rig, ball_wave(n, seed=seed), sigma_px=SIGMA, seed=seed + 1)
    rod = observe(rig, wand_wave(n_rod, positions=(0.0, ROD), seed=seed + 2), sigma_px=SIGMA,
                  seed=seed + 3)
    return ball, (rod.frame, rod.camera, rod.xy)


def _check_targets(cs, res, rig, *, point_ratio):
    inl = res.bundle.inlier
    for ci in range(len(rig)):
        r = res.bundle.residuals[inl & (res.bundle.camera == ci)]
        assert np.sqrt(np.mean(r ** 2)) < 1.1 * SIGMA
    acc = accuracy(cs, rig)
    assert acc["one_in"] > 20_000
    assert acc["point_ratio"] < point_ratio
    return acc


@pytest.fixture(scope="module")
def calibrated(rig):
    ball, rod = _recordings(rig, 2000, n_rod=1000, seed=5)
    return calibrate_ball(list(rig), ball.frame, ball.camera, ball.xy, rod=rod, rod_length=ROD)


def test_ball_with_rod_reaches_the_targets(rig, calibrated):
    """The issue's targets: 2000 frames, 0.02 px noise, true internal parameters."""
    cs, res = calibrated
    acc = _check_targets(cs, res, rig, point_ratio=1.2)
    print("ball, 2000 frames:", acc)
    md = cs.metadata
    assert md["method"] == "ball" and md["units"] == "m"
    assert md["scale"].startswith("rod of 0.5 m")
    assert md["one_in"] > 20_000 and abs(md["length_bias_mm"]) < 0.05
    assert "camera cam0" in md["reference"] and "floor" in md["reference"]
    assert set(md["observations"]) == set(rig.names)
    assert md["warnings"] == []
    R0, t0 = rig[0].R, rig[0].t
    for c, t in zip(cs, rig, strict=True):
        assert np.linalg.norm(c.center - (R0 @ t.center + t0)) < 0.5e-3


def test_given_initial_estimate(rig):
    ball, rod = _recordings(rig, 300, seed=7)
    rng = np.random.default_rng(0)
    start = [c.replace(t=c.t + rng.normal(0, 0.05, 3)) if i else c for i, c in enumerate(rig)]
    cs, res = calibrate_ball(start, ball.frame, ball.camera, ball.xy, initial=True, rod=rod,
                             rod_length=ROD)
    assert res.initial is None
    for c, t in zip(cs, rig, strict=True):  # the world is the initial first camera's = truth
        assert np.linalg.norm(c.center - t.center) < 1e-3


def test_without_rod_the_scale_is_reported_arbitrary(rig):
    ball, _ = _recordings(rig, 200, seed=9)
    cs, _ = calibrate_ball(list(rig), ball.frame, ball.camera, ball.xy)
    assert cs.metadata["scale"] == "arbitrary"
    assert any("no rod recording" in w for w in cs.metadata["warnings"])
    assert "one_in" not in cs.metadata


def test_images_with_several_blobs_are_dropped(rig):
    ball, rod = _recordings(rig, 300, seed=11)
    extra = ball.subset((ball.camera == 2) & (ball.frame < 40))
    frame = np.concatenate([ball.frame, extra.frame])
    camera = np.concatenate([ball.camera, extra.camera])
    xy = np.vstack([ball.xy, extra.xy + 60.0])
    assert np.sum(~single_blob(frame, camera)) == 80
    cs, res = calibrate_ball(list(rig), frame, camera, xy, rod=rod, rod_length=ROD)
    assert res.multi_blob_images == 40
    assert any("more than one blob" in w for w in cs.metadata["warnings"])
    assert accuracy(cs, rig)["one_in"] > 20_000


def test_bad_recordings(rig):
    ball, rod = _recordings(rig, 200, seed=13)
    with pytest.raises(InputError, match="rod's length"):
        calibrate_ball(list(rig), ball.frame, ball.camera, ball.xy, rod=rod)
    few = ball.subset((ball.camera != 5) | (ball.frame < 12))
    with pytest.raises(CalibrationError, match="camera cam5 saw the marker in 12 frames"):
        calibrate_ball(list(rig), few.frame, few.camera, few.xy)
    line = observe(rig, ball_wave(200, shape="line", seed=3), sigma_px=SIGMA, seed=4)
    with pytest.raises(CalibrationError, match="straight line"):
        calibrate_ball(list(rig), line.frame, line.camera, line.xy)
    with pytest.raises(InputError, match=r"xy \(4,\)"):
        calibrate_ball(list(rig), [0, 1], [0, 0], [1.0, 2.0, 3.0, 4.0])
    far = observe(rig, wand_wave(50, positions=(0.0, ROD), seed=5) + (0, 0, 40.0), seed=6)
    with pytest.raises(CalibrationError, match="rod"):
        calibrate_ball(list(rig), ball.frame, ball.camera, ball.xy, rod=(far.frame, far.camera,
                       far.xy), rod_length=ROD)


def test_occlusion_false_blobs_and_a_noisy_camera(rig):
    """A wider wave (the ball leaves some views), 30 % occlusion, stray single blobs, and
    one camera 15 times noisier: still better than 1 : 20 000, and that camera is named."""
    ball = observe(rig, ball_wave(800, extent=(5, 5, 2.4), seed=2), sigma_px=SIGMA,
                   occlusion=0.3, seed=3)
    rng = np.random.default_rng(0)
    fr, cm = rng.integers(0, 800, 100), rng.integers(0, 8, 100)
    seen = set(zip(ball.frame.tolist(), ball.camera.tolist(), strict=True))
    stray = np.array([(f, c) not in seen for f, c in zip(fr, cm, strict=True)])
    frame = np.concatenate([ball.frame, fr[stray]])
    camera = np.concatenate([ball.camera, cm[stray]])
    xy = np.vstack([ball.xy, rng.uniform((0, 0), (1280, 1024), (stray.sum(), 2))])
    xy[camera == 2] += rng.normal(0, 0.3, (np.sum(camera == 2), 2))
    _, rod = _recordings(rig, 10, n_rod=400, seed=17)
    cs, res = calibrate_ball(list(rig), frame, camera, xy, rod=rod, rod_length=ROD)
    assert accuracy(cs, rig)["one_in"] > 20_000
    assert any(w.startswith("camera cam2:") and "rejected as outliers" in w
               for w in cs.metadata["warnings"])
    assert not any(w.startswith("camera cam5:") for w in cs.metadata["warnings"])


def test_a_camera_without_observations_is_named_also_with_an_initial_estimate(rig):
    ball, _ = _recordings(rig, 200, seed=19)
    ball = ball.subset(ball.camera != 6)
    with pytest.raises(CalibrationError, match="camera cam6 never saw the marker"):
        calibrate_ball(list(rig), ball.frame, ball.camera, ball.xy, initial=True)


def test_a_camera_moved_since_the_initial_calibration(rig):
    """The paper's use: recalibrate after repositioning some cameras, from the old file."""
    ball, rod = _recordings(rig, 400, seed=27)
    moved = [c.replace(R=cv2.Rodrigues(np.array([0.0, 0.05, 0.02]))[0] @ c.R,
                       t=c.t + (0.2, -0.1, 0.1)) if c.name == "cam5" else c for c in rig]
    cs, res = calibrate_ball(moved, ball.frame, ball.camera, ball.xy, initial=True, rod=rod,
                             rod_length=ROD)
    assert any(w.startswith("camera cam5 was") for w in cs.metadata["warnings"])
    assert np.linalg.norm(cs["cam5"].center - rig["cam5"].center) < 1e-3
    assert accuracy(cs, rig)["one_in"] > 20_000


def test_static_reflections_are_ignored(rig):
    """cam4 sees a reflection at one place in every frame: without its removal cam4 would
    have no single-blob image at all."""
    ball, rod = _recordings(rig, 300, seed=29)
    frames = np.unique(ball.frame)
    rng = np.random.default_rng(1)
    frame = np.concatenate([ball.frame, frames])
    camera = np.concatenate([ball.camera, np.full(len(frames), 4)])
    xy = np.vstack([ball.xy, (200.0, 150.0) + rng.normal(0, 0.05, (len(frames), 2))])
    assert np.sum(static_reflections(frame, camera, xy)) == len(frames)
    cs, _ = calibrate_ball(list(rig), frame, camera, xy, rod=rod, rod_length=ROD)
    assert any(w.startswith("camera cam4: a static blob near (200, 150) px")
               for w in cs.metadata["warnings"])
    assert accuracy(cs, rig)["one_in"] > 20_000
    # a marker held still is no reflection
    still = np.repeat(ball.xy[:1], 100, axis=0)
    assert not static_reflections(np.arange(100), np.zeros(100, int), still).any()


# --- primas calibrate ball ----------------------------------------------------------------


@pytest.fixture(scope="module")
def ball_files(rig, tmp_path_factory):
    from core.formats.calibration_toml import save_calibration
    from core.formats.observations_csv import write_observations

    d = tmp_path_factory.mktemp("ball")
    save_calibration(d / "intr.toml", rig)
    ball, _ = _recordings(rig, 500, seed=23)
    rod = observe(rig, wand_wave(300, positions=(0.0, ROD), seed=24), sigma_px=SIGMA, seed=25)
    write_observations(d / "ball.csv", ball.to_observations(identified=False))
    write_observations(d / "rod.csv", rod.to_observations(identified=False))
    write_observations(d / "ball_no_cam3.csv",
                       ball.subset(ball.camera != 3).to_observations(identified=False))
    renamed = ball.to_observations(identified=False)
    write_observations(d / "ball_renamed.csv", type(renamed)(
        frame=renamed.frame, camera=renamed.camera, xy=renamed.xy,
        camera_names=[f"camera_{i}" for i in range(8)]))
    return d


def test_cli_ball(rig, ball_files, capsys):
    from core.cli import main
    from core.formats.calibration_toml import load_calibration

    d = ball_files
    out = d / "ball.toml"
    assert main(["calibrate", "ball", str(d / "ball.csv"), "--intrinsics", str(d / "intr.toml"),
                 "--rod", str(d / "rod.csv"), "--rod-length", "0.5", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "differential accuracy 1 :" in text and "world: camera cam0" in text
    cal = load_calibration(out)
    assert cal.names == rig.names and cal.metadata["method"] == "ball"
    assert accuracy(cal, rig)["one_in"] > 20_000
    # the result as the initial estimate of a new calibration
    out2 = d / "ball2.toml"
    assert main(["calibrate", "ball", str(d / "ball.csv"), "--intrinsics", str(d / "intr.toml"),
                 "--initial", str(out), "--rod", str(d / "rod.csv"), "--rod-length", "0.5",
                 "--out", str(out2)]) == 0
    assert accuracy(load_calibration(out2), rig)["one_in"] > 20_000


def test_cli_ball_bad_input(ball_files, capsys):
    from core.cli import main

    d = ball_files
    intr, out = str(d / "intr.toml"), str(d / "bad.toml")
    cases = [
        (["ball", str(d / "ball.csv"), "--out", out], "ball needs --intrinsics"),
        (["ball", str(d / "ball_no_cam3.csv"), "--intrinsics", intr, "--out", out],
         "camera cam3 never saw the marker"),
        (["ball", str(d / "ball_renamed.csv"), "--intrinsics", intr, "--out", out],
         "rename them"),
        (["ball", str(d / "ball.csv"), "--intrinsics", intr, "--rod", str(d / "rod.csv"),
          "--out", out], "--rod ROD.csv --rod-length L"),
    ]
    for argv, message in cases:
        assert main(["calibrate", *argv]) == 1
        assert message in capsys.readouterr().err
