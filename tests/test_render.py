"""Rendered capture scenes against their own ground truth (headless Blender, Cycles CPU)."""

import importlib
import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from conftest import ROOT
from core.detect.processor import detect_markers
from core.formats.calibration_toml import load_calibration
from core.synth.image_truth import read_image_truth, rendered_centre_errors
from core.synth.scene import load_scene, read_markers_csv, scene_cameras, scene_markers

pytestmark = pytest.mark.blender

SMALL = """
[scene]
name = "small"
samples = 16
seed = 2
marker_radius = 0.08
[cameras]
resolution = [200, 150]
[[cameras.list]]
name = "plain"
position = [0.0, -4.0, 1.5]
[[cameras.list]]
name = "bent"
position = [4.0, 0.5, 2.0]
distortion = [-0.2, 0.05, 0.0005, -0.0003]
[[cameras.list]]
name = "close"
position = [0.6, -2.5, 1.3]
target = [0.0, 0.0, 1.1]
lens = 12.0
[[objects]]
type = "scatter"
count = 8
frames = 2
extent = [1.6, 1.6, 0.8]
[[objects]]
type = "ball"
frames = 1
extent = [0.5, 0.5, 0.5]
[[objects]]
type = "figure"
frames = 1
motion = "static"
radius = 0.015
"""


def _render_module(addon):
    return importlib.import_module(f"{addon}.primas_addon.scene.render")


@pytest.fixture(scope="module")
def small_render(addon, tmp_path_factory):
    out = tmp_path_factory.mktemp("render")
    (out / "small.toml").write_text(SMALL)
    summary = _render_module(addon).render_scene(out / "small.toml", out / "r")
    return out / "small.toml", out / "r", summary


def test_render_writes_images_and_truth(small_render):
    _, out, summary = small_render
    assert json.loads((out / "render.json").read_text())["frames"] == [0, 1, 2, 3]
    assert summary["cameras"] == ["plain", "bent", "close"] and summary["oversample"] == 2
    for cam in ("plain", "bent", "close"):
        files = sorted(p.name for p in (out / cam).iterdir())
        assert files == [f"00000{i}.png" for i in range(4)]  # no temporary files left
        img = cv2.imread(str(out / cam / "000000.png"), cv2.IMREAD_UNCHANGED)
        assert img.dtype == np.uint16 and img.shape == (150, 200)
        assert 0.5 * 65535 < img.max() <= 0.8 * 65535 + 1  # emission below clipping
    assert (out / "scene.toml").exists()


def test_cropped_renders_equal_full_ones(addon, small_render, tmp_path):
    path, out, summary = small_render
    assert summary["crop"]
    _render_module(addon).render_scene(path, tmp_path, frames=[0, 3], crop=False)
    for cam in ("plain", "bent", "close"):
        for frame in (0, 3):
            name = f"{frame:06d}.png"
            full = cv2.imread(str(tmp_path / cam / name), cv2.IMREAD_UNCHANGED)
            cropped = cv2.imread(str(out / cam / name), cv2.IMREAD_UNCHANGED)
            assert np.array_equal(full, cropped), (cam, frame)


def test_shots_render_each_camera_its_own_frames_in_one_build(addon, small_render, tmp_path):
    """``shots`` renders only the listed camera-frames, the same pixels as a full render,
    with the 2-D truth of exactly those images."""
    path, out, _ = small_render
    shots = {"bent": [0, 2], "close": [3]}
    summary = _render_module(addon).render_scene(path, tmp_path, shots=shots)
    assert summary["shots"] == shots and summary["frames"] == [0, 2, 3]
    assert not (tmp_path / "plain").exists()
    for cam, frames in shots.items():
        assert sorted(p.name for p in (tmp_path / cam).iterdir()) == [f"{f:06d}.png"
                                                                       for f in frames]
        for f in frames:
            mine = cv2.imread(str(tmp_path / cam / f"{f:06d}.png"), cv2.IMREAD_UNCHANGED)
            full = cv2.imread(str(out / cam / f"{f:06d}.png"), cv2.IMREAD_UNCHANGED)
            assert np.array_equal(mine, full), (cam, f)
    truth = read_image_truth(tmp_path / "image_truth.csv")
    assert set(zip(truth["camera"], truth["frame"].tolist(), strict=True)) == {
        ("bent", 0), ("bent", 2), ("close", 3)}
    with pytest.raises(Exception, match="not both"):
        _render_module(addon).render_scene(path, tmp_path, shots=shots, frames=[0])


def test_calibration_is_the_described_cameras(small_render):
    path, out, _ = small_render
    want = scene_cameras(load_scene(path))
    got = load_calibration(out / "calibration.toml")
    assert got.names == want.names
    X = np.random.default_rng(0).uniform([-1, -1, 0.5], [1, 1, 1.5], (50, 3))
    for a, b in zip(got, want, strict=True):
        assert a.size == b.size and np.array_equal(a.dist, b.dist)
        assert np.abs(a.project(X) - b.project(X)).max() < 2e-3  # Blender stores float32


def test_markers_csv_is_the_scene_truth_and_objects_show_only_in_their_run(small_render):
    path, out, _ = small_render
    scene = load_scene(path)
    truth = read_markers_csv(out / "markers.csv")
    for obj, motion in scene_markers(scene):
        for i, frame in enumerate(obj.frame_range):
            assert truth[frame][0] == list(motion.names)
            assert np.allclose(truth[frame][1], motion.markers[i], atol=1e-8)
    img = cv2.imread(str(out / "plain" / "000002.png"), cv2.IMREAD_UNCHANGED)
    found = detect_markers(img, method="weighted")
    assert len(found) == 1  # the ball alone; the scatter is hidden after its run


def test_detected_centres_agree_with_the_sphere_images(small_render):
    _, out, _ = small_render
    err, missed = rendered_centre_errors(out, method="weighted", min_radius_px=1.5)
    assert missed == 0 and len(err) >= 10
    assert np.abs(err).max() < 0.08  # 16 samples, 3 px blobs: noise of a few hundredths


def test_image_truth_flags_the_markers_the_body_hides(small_render):
    _, out, _ = small_render
    truth = read_image_truth(out / "image_truth.csv")
    assert set(truth["frame"]) == {0, 1, 2, 3}
    whole = hidden = 0
    for name in load_calibration(out / "calibration.toml").names:
        rows = (truth["frame"] == 3) & (truth["camera"] == name)
        found = detect_markers(cv2.imread(str(out / name / "000003.png"), cv2.IMREAD_UNCHANGED),
                               method="weighted").xy
        for xy, h, crowded, size in zip(truth["xy"][rows], truth["hidden"][rows],
                                        truth["crowded"][rows], truth["minor_px"][rows],
                                        strict=True):
            near = np.linalg.norm(found - xy, axis=1).min() if len(found) else np.inf
            if crowded:
                continue
            if h == 1.0:  # wholly behind the body: nothing may be seen there
                hidden += 1
                assert near > 1.0
            elif h == 0.0 and size >= 1.5:  # seen whole (and big enough to detect)
                whole += 1
                assert near < 0.3
    assert whole >= 5 and hidden >= 3


def test_build_scene_operator_keys_the_markers(addon, bpy_module, empty_scene):
    bpy = bpy_module
    path = ROOT / "assets" / "scenes" / "test4.toml"
    assert bpy.ops.primas.build_scene(filepath=str(path)) == {"FINISHED"}
    scene = bpy.context.scene
    assert scene.name == "test4" and scene.render.engine == "CYCLES"
    assert scene.view_settings.view_transform == "Raw" and scene.cycles.filter_width == 1.0
    assert sum(o.type == "CAMERA" for o in scene.objects) == 4
    desc = load_scene(path)
    for obj, motion in scene_markers(desc):
        for i in (0, obj.frames - 1):
            scene.frame_set(obj.start + i)
            for m in (0, len(motion.names) - 1):
                ob = scene.objects[motion.names[m]]
                assert not ob.hide_render
                assert np.allclose(ob.matrix_world.translation, motion.markers[i, m], atol=1e-5)
        other = next(o for o in desc.objects if o.name != obj.name)
        scene.frame_set(other.start)
        assert scene.objects[motion.names[0]].hide_render


def test_render_scene_operator_needs_an_output_folder(addon, bpy_module, empty_scene):
    path = ROOT / "assets" / "scenes" / "test4.toml"
    with pytest.raises(RuntimeError, match="no output folder"):
        bpy_module.ops.primas.render_scene(filepath=str(path))


def test_render_scene_operator_reports_a_folder_it_cannot_make(addon, bpy_module, empty_scene,
                                                               tmp_path):
    """A file where the output folder goes is reported as an error, without a traceback, and
    no scene is built."""
    bpy = bpy_module
    path = ROOT / "assets" / "scenes" / "test4.toml"
    (tmp_path / "a_file").write_text("x")
    scenes = len(bpy.data.scenes)
    for out in (tmp_path / "a_file", tmp_path / "a_file" / "renders"):
        with pytest.raises(RuntimeError, match="a_file") as error:
            bpy.ops.primas.render_scene(filepath=str(path), directory=str(out))
        assert "Traceback" not in str(error.value)
    assert len(bpy.data.scenes) == scenes


def test_cli_renders_a_subset_and_reports_bad_scenes(tmp_path):
    (tmp_path / "small.toml").write_text(SMALL)
    cmd = [sys.executable, "-m", "core.cli", "render", str(tmp_path / "small.toml"),
           "--out", str(tmp_path / "r"), "--cameras", "plain", "--frames", "1:2", "--quiet"]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in (tmp_path / "r" / "plain").iterdir()) == ["000001.png"]
    assert not (tmp_path / "r" / "bent").exists()
    (tmp_path / "bad.toml").write_text("[scene]\nsamples = 0\n")
    bad = subprocess.run(cmd[:4] + [str(tmp_path / "bad.toml"), "--out", str(tmp_path / "x")],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert bad.returncode == 1 and "scene.samples" in bad.stderr
    cmd[cmd.index("plain")] = "nope"
    missing = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert missing.returncode == 1 and "no camera(s) nope" in missing.stderr


ACCURACY = """
[scene]
name = "accuracy"
samples = {samples}
seed = 11
marker_radius = 0.035
[cameras]
resolution = [640, 480]
distortion = {distortion}
ring = {{count = 1}}
[[objects]]
type = "scatter"
count = 60
frames = 3
extent = [3.0, 3.0, 1.6]
"""


@pytest.mark.slow
@pytest.mark.parametrize("samples, distortion, limit", [
    (64, [0.0], 0.01), (64, [-0.12, 0.04, 2e-4, -3e-4], 0.011), (16, [0.0], 0.03)])
def test_centre_accuracy_at_three_pixels(addon, tmp_path, samples, distortion, limit):
    (tmp_path / "a.toml").write_text(ACCURACY.format(samples=samples, distortion=distortion))
    _render_module(addon).render_scene(tmp_path / "a.toml", tmp_path / "r")
    for method in ("weighted", "interpolated"):
        err, missed = rendered_centre_errors(tmp_path / "r", method=method, min_radius_px=3.0)
        rms = float(np.sqrt(np.mean(np.sum(err**2, axis=1))))
        print(f"{samples} spp, distortion {distortion}, {method}: {len(err)} blobs, "
              f"rms {rms:.4f} px, max {np.abs(err).max():.4f}, bias {err.mean(axis=0)}")
        assert missed == 0 and len(err) >= 60
        assert rms < limit
