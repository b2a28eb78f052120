"""Scene descriptions: TOML validation and round trips, cameras, object motions, lens remap."""

import numpy as np
import pytest

from conftest import ROOT
from core.calibration.grid import plate_coordinates
from core.errors import FileFormatError, InputError
from core.rig.figure import load_figure
from core.rig.markerset import load_markerset, markers_world
from core.synth.disks import render_disks
from core.synth.gait import walk
from core.synth.lens import apply_distortion, distortion_maps, distortion_padding, padded_camera
from core.synth.scene import (
    OBJECT_TYPES,
    load_scene,
    object_motion,
    read_markers_csv,
    save_scene,
    scene_cameras,
    scene_from_dict,
    scene_markers,
    scene_to_dict,
    write_markers_csv,
)

SCENES = sorted((ROOT / "assets" / "scenes").glob("*.toml"))


def _doc(*objects, cameras=None):
    return {"scene": {"name": "t", "seed": 3}, "cameras": cameras or {},
            "objects": [dict(o) for o in objects]}


@pytest.mark.parametrize("path", SCENES, ids=[p.stem for p in SCENES])
def test_example_scenes_load_and_round_trip(path, tmp_path):
    scene = load_scene(path)
    assert scene.objects
    save_scene(tmp_path / "s.toml", scene)
    again = load_scene(tmp_path / "s.toml")
    assert again == scene
    assert scene_to_dict(again) == scene_to_dict(scene)


def test_example_scenes_cover_every_calibration_object():
    kinds = {o.type for p in SCENES for o in load_scene(p).objects}
    assert {"plate", "wand", "lframe", "figure", "ball"} <= kinds
    demo = load_scene(ROOT / "assets" / "scenes" / "demo6.toml")
    frames = {o.type: o.frames for o in demo.objects}
    assert frames == {"plate": 5, "wand": 200, "lframe": 1, "figure": 150}
    assert len(scene_cameras(demo)) == 6


def test_objects_follow_each_other_and_defaults_are_filled():
    scene = scene_from_dict(_doc({"type": "ball", "frames": 7}, {"type": "plate", "poses": 2,
                                 "frames_per_pose": 3}, {"type": "wand", "start": 40}))
    runs = [(o.name, o.start, o.frames) for o in scene.objects]
    assert runs == [("ball", 0, 7), ("plate", 7, 6), ("wand", 40, 100)]
    assert scene.frame_end == 139
    assert scene.objects[2].params["positions"] == [0.0, 0.2, 0.5]
    assert scene.objects[0].radius == scene.marker_radius
    assert [o.seed for o in scene.objects] == [3, 4, 5]


@pytest.mark.parametrize("doc, match", [
    ({"scene": {"samples": "many"}}, r"scene\.samples: must be an integer"),
    ({"scene": {"colour": 1}}, "unknown key.*colour"),
    ({"scene": {"brightness": 1.5}}, "brightness"),
    ({"lights": {}}, "unknown table"),
    ({"objects": [{"type": "cube"}]}, "type must be one of"),
    ({"objects": [{"type": "wand", "positions": [0.1]}]}, "at least 2 marker positions"),
    ({"objects": [{"type": "wand", "lenght": 1}]}, r"objects\[0\] \(wand\).*unknown key.*lenght"),
    ({"objects": [{"type": "ball"}, {"type": "ball"}]}, "names must be unique"),
    ({"objects": [{"type": "ball", "frames": 0}]}, "at least one frame"),
    ({"objects": [{"type": "figure", "motion": "dance"}]}, "'walk' or 'static'"),
    ({"cameras": {"distortion": [0.1] * 6}}, "1 to 5 Brown"),
    ({"cameras": {"resolution": [640.5, 480]}}, "whole pixels"),
    ({"cameras": {"ring": {}, "list": [{"name": "a", "position": [1, 0, 0]}]}}, "not both"),
    ({"cameras": {"list": [{"name": "a"}]}}, "needs position"),
    ({"cameras": {"list": [{"name": "a", "position": [5, 0, 1]},
                           {"name": "a", "position": [0, 5, 1]}]}}, "unique"),
])
def test_malformed_descriptions_are_refused_with_the_key(doc, match):
    with pytest.raises(FileFormatError, match=match):
        scene_from_dict(doc)


def test_bad_files_say_which_file(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        load_scene(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[scene\n")
    with pytest.raises(FileFormatError, match="bad.toml is not valid TOML"):
        load_scene(bad)


def test_ring_cameras_look_at_the_target_with_the_lens():
    scene = scene_from_dict(_doc(cameras={"resolution": [640, 480], "lens": 4.0,
                                          "sensor_width": 4.8, "distortion": [-0.1, 0.02],
                                          "ring": {"count": 5, "radius": 4.0, "height": 2.0}}))
    cams = scene_cameras(scene)
    assert cams.names == [f"cam{i}" for i in range(5)]
    for cam in cams:
        assert np.allclose(cam.K, [[533.3333333, 0, 319.5], [0, 533.3333333, 239.5], [0, 0, 1]])
        assert np.allclose(cam.dist, [-0.1, 0.02, 0, 0, 0])
        assert np.allclose(cam.project([0.0, 0.0, 1.0]), [319.5, 239.5])
        assert np.isclose(np.linalg.norm(cam.center[:2]), 4.0) and np.isclose(cam.center[2], 2.0)


def test_listed_cameras_keep_their_own_lens_and_distortion():
    scene = scene_from_dict(_doc(cameras={"list": [
        {"name": "a", "position": [0, -4, 1], "lens": 8.0},
        {"name": "b", "position": [4, 0, 2], "target": [0, 0, 0.5], "distortion": [-0.2]}]}))
    a, b = scene_cameras(scene)
    assert a.K[0, 0] == pytest.approx(8.0 * 640 / 4.8) and not np.any(a.dist)
    assert b.dist[0] == -0.2
    assert np.allclose(b.project([0, 0, 0.5]), b.K[:2, 2])


def _motion(kind, **params):
    scene = scene_from_dict(_doc({"type": kind, **params}))
    return scene, object_motion(scene, scene.objects[0])


def test_wand_markers_keep_their_spacing_and_move_through_the_volume():
    _, m = _motion("wand", frames=50, rod_radius=0.004)
    assert m.names == ("wand.m0", "wand.m1", "wand.m2")
    d = np.linalg.norm(np.diff(m.markers, axis=1), axis=2)
    assert np.allclose(d, [0.2, 0.3])
    span = np.ptp(m.markers.mean(axis=1), axis=0)
    assert np.all(span > [2.0, 2.0, 1.0])
    T = m.parts["rod"][1]
    assert np.allclose(T[:, :3, 3], m.markers[:, 0])
    assert np.allclose(T[:, :3, 1] * 0.5 + T[:, :3, 3], m.markers[:, 2])


def test_plate_is_the_grid_in_rigid_poses_in_front_of_its_board():
    scene, m = _motion("plate", poses=4, frames_per_pose=2)
    assert m.markers.shape == (8, 48, 3) and m.names[47] == "plate.m47"
    local = plate_coordinates()
    for pose in m.markers[::2]:
        d = np.linalg.norm(pose[:, None] - pose[None], axis=2)
        assert np.allclose(d, np.linalg.norm(local[:, None] - local[None], axis=2), atol=1e-12)
    assert np.array_equal(m.markers[0], m.markers[1])
    (shape, size), T = m.parts["board"]
    assert shape == "box" and size[0] > 0.7 and size[1] > 0.5
    normal = T[:, :3, 2]
    # the markers are on the board's front (+Z) side, a radius and half its thickness away
    height = np.einsum("fmi,fi->fm", m.markers - T[:, None, :3, 3], normal)
    assert np.allclose(height, scene.marker_radius + size[2] / 2)


def test_near_plate_poses_add_frames_per_camera():
    scene = scene_from_dict(_doc({"type": "plate", "poses": 2, "near": 1},
                                 cameras={"ring": {"count": 3}}))
    assert scene.objects[0].frames == 5
    assert object_motion(scene, scene.objects[0]).markers.shape == (5, 48, 3)


def test_lframe_marks_the_world_frame():
    _, m = _motion("lframe", frames=2, bar_radius=0.008)
    names = [n.split(".")[1] for n in m.names]
    X = dict(zip(names, m.markers[1], strict=True))
    assert np.allclose(X["origin"], 0) and np.allclose(X["x_end"], [0.4, 0, 0])
    assert np.allclose(X["y_end"], [0, 0.3, 0]) and np.allclose(X["x_mid"], [0.15, 0, 0])
    _, turned = _motion("lframe", position=[1.0, 2.0, 0.0], yaw=90.0)
    assert np.allclose(turned.markers[0, names.index("x_end")], [1.0, 2.4, 0.0])
    assert set(m.parts) == {"arm_x", "arm_y"} and not turned.parts


def test_figure_markers_are_the_marker_set_on_the_walk():
    scene, m = _motion("figure", frames=12)
    figure, markerset = load_figure(), load_markerset()
    motion = walk(figure, frames=12, rate=scene.rate, seed=scene.objects[0].seed)
    assert np.allclose(m.markers, markers_world(markerset, figure, motion.transforms))
    assert m.names == tuple(f"figure.{n}" for n in markerset.names)
    assert set(m.parts) == set(figure.names)
    (shape, dims), T = m.parts["thigh_L"]
    assert shape == "capsule" and np.allclose(T, motion.transforms[:, figure.index("thigh_L")])
    _, static = _motion("figure", frames=2, motion="static", body=False)
    assert np.array_equal(static.markers[0], static.markers[1]) and not static.parts


def test_ball_and_scatter_stay_in_their_boxes_and_repeat_with_the_seed():
    _, ball = _motion("ball", frames=300, extent=[2.0, 2.0, 1.0])
    assert np.all(np.abs(ball.markers[:, 0] - [0, 0, 1]) <= np.array([1.0, 1.0, 0.5]) + 1e-12)
    _, again = _motion("ball", frames=300, extent=[2.0, 2.0, 1.0])
    assert np.array_equal(ball.markers, again.markers)
    _, sc = _motion("scatter", frames=3, count=12)
    assert sc.markers.shape == (3, 12, 3) and sc.names[-1] == "scatter.m11"


def test_markers_csv_round_trip(tmp_path):
    scene = scene_from_dict(_doc({"type": "wand", "frames": 3}, {"type": "ball", "frames": 2}))
    motions = scene_markers(scene)
    write_markers_csv(tmp_path / "m.csv", motions)
    truth = read_markers_csv(tmp_path / "m.csv")
    assert sorted(truth) == [0, 1, 2, 3, 4]
    names, X = truth[1]
    assert names == ["wand.m0", "wand.m1", "wand.m2"]
    assert np.allclose(X, motions[0][1].markers[1], atol=1e-9)
    assert truth[4][0] == ["ball.m0"]
    (tmp_path / "bad.csv").write_text("frame,marker,x\n")
    with pytest.raises(FileFormatError, match="header"):
        read_markers_csv(tmp_path / "bad.csv")


def test_object_types_are_all_documented():
    assert set(OBJECT_TYPES) == {"ball", "wand", "plate", "lframe", "figure", "scatter",
                                 "rotor"}


# --- lens remap -------------------------------------------------------------------------------


def _distorted_camera():
    scene = scene_from_dict(_doc(cameras={"resolution": [320, 240], "ring": {"count": 1},
                                          "distortion": [-0.15, 0.05, 3e-4, -2e-4]}))
    return scene_cameras(scene)[0]


def test_padded_camera_images_like_the_camera_scaled_and_shifted():
    cam = _distorted_camera()
    pad = distortion_padding([cam])
    assert pad[0] > 0 and pad[1] > 0
    assert distortion_padding([cam.replace(dist=np.zeros(5))]) == (0, 0)
    X = np.random.default_rng(0).uniform([-1, -1, 0.5], [1, 1, 1.5], (20, 3))
    ideal = cam.replace(dist=np.zeros(5))
    for s in (1, 2, 3):
        big = padded_camera(cam, pad, s)
        assert big.size == ((320 + 2 * pad[0]) * s, (240 + 2 * pad[1]) * s)
        assert np.allclose(big.project(X), (ideal.project(X) + pad + 0.5) * s - 0.5)
        for mx, my in distortion_maps(cam, pad, s):  # every distorted pixel lies in the render
            assert mx.min() >= 0 and my.min() >= 0
            assert mx.max() <= big.size[0] - 1 and my.max() <= big.size[1] - 1


def test_remapped_disks_land_on_the_distorted_centres():
    cam = _distorted_camera()
    pad = distortion_padding([cam])
    s = 2
    big = padded_camera(cam, pad, s)
    rng = np.random.default_rng(1)
    grid = np.stack(np.meshgrid(np.linspace(25, 295, 9), np.linspace(25, 215, 7)), -1)
    target = grid.reshape(-1, 2) + rng.uniform(-2, 2, (63, 2))
    ideal_px = cam.undistort(target)  # where the ideal camera must show them
    centres = (ideal_px + pad + 0.5) * s - 0.5
    hi = render_disks((big.size[1], big.size[0]), centres, 3.0 * s, plateau=0.8, bits=None)
    out = apply_distortion(hi, distortion_maps(cam, pad, s))
    from core.demo.fig3 import match_centres
    from core.detect.processor import detect_markers

    det = detect_markers(out, method="weighted")
    idx = match_centres(det.xy, target)
    assert np.all(idx >= 0)
    err = np.linalg.norm(det.xy[idx] - target, axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.015 and err.max() < 0.04
