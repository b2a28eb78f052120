"""The Cameras panel's operators in real headless Blender: calibration file → Blender
cameras → calibration file, Blender's own projection through them, and bad files."""

import sys

import numpy as np
import pytest

from core.camera.model import Camera
from core.formats.calibration_toml import load_calibration, save_calibration
from core.synth.rigs import ring_rig

pytestmark = pytest.mark.blender


@pytest.fixture
def panel(addon):
    return sys.modules[f"{addon}.primas_addon.cameras_panel"]


def _rig(seed=11, n=4):
    """A ring rig with distortion, one camera with non-square pixels (fy = 1.05 fx)."""
    rig = ring_rig(n, seed=seed)
    cams = list(rig)
    K = cams[1].K.copy()
    K[1, 1] *= 1.05
    cams[1] = cams[1].replace(K=K)
    return rig.replace(cameras=cams)


def _import(bpy, path):
    return bpy.ops.primas.import_calibration(filepath=str(path))


def _objects(bpy, panel):
    coll = bpy.data.collections[panel.COLLECTION]
    return panel.camera_objects_of(list(coll.objects))


def test_calibration_file_to_cameras_and_back(bpy_module, panel, empty_scene, tmp_path):
    bpy = bpy_module
    rig = _rig()
    save_calibration(tmp_path / "cal.toml", rig)
    assert _import(bpy, tmp_path / "cal.toml") == {"FINISHED"}
    objs = _objects(bpy, panel)
    assert [panel.calibrated_name(o) for o in objs] == rig.names
    assert all(o.type == "CAMERA" for o in objs)
    for obj, cam in zip(objs, rig, strict=True):
        np.testing.assert_array_equal(panel.distortion(obj), cam.dist)
        assert obj.data["primas_k1"] == cam.dist[0]
    r = empty_scene.render
    assert (r.resolution_x, r.resolution_y) == rig[0].size  # the first camera's
    assert empty_scene.primas_calibration.calibration_file == str(tmp_path / "cal.toml")

    assert bpy.ops.primas.export_calibration(filepath=str(tmp_path / "out.toml")) == {"FINISHED"}
    back = load_calibration(tmp_path / "out.toml")
    assert back.names == rig.names
    for got, want in zip(back, rig, strict=True):
        assert got.size == want.size
        np.testing.assert_allclose(got.K, want.K, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got.R, want.R, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got.t, want.t, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(got.dist, want.dist)
    assert back.metadata["method"] == "blender"


def test_blender_projection_through_imported_cameras(bpy_module, panel, empty_scene,
                                                     tmp_path):
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    bpy = bpy_module
    rig = _rig(seed=5)
    save_calibration(tmp_path / "cal.toml", rig)
    assert _import(bpy, tmp_path / "cal.toml") == {"FINISHED"}
    rng = np.random.default_rng(2)
    X = np.asarray(rig.metadata["target"]) + rng.uniform(-1.5, 1.5, (200, 3))
    worst = 0.0
    for obj, cam in zip(_objects(bpy, panel), rig, strict=True):
        # Blender has one resolution and pixel aspect per scene: the camera's own first
        assert bpy.ops.primas.use_camera_resolution(camera=obj.name) == {"FINISHED"}
        ideal = cam.replace(dist=np.zeros(5))
        want = ideal.project(X)
        W, H = cam.size
        got = np.array([(v.x * W - 0.5, (1 - v.y) * H - 0.5) for v in
                        (world_to_camera_view(empty_scene, obj, Vector(p)) for p in X)])
        inside = ideal.in_image(want)
        assert inside.sum() > 100
        worst = max(worst, np.abs(got[inside] - want[inside]).max())
    print(f"Blender vs Camera.project: max {worst:.2e} px")
    assert worst < 1e-3, worst


def test_moved_camera_exports_as_blender_has_it(bpy_module, panel, empty_scene, tmp_path):
    bpy = bpy_module
    rig = _rig(seed=7)
    save_calibration(tmp_path / "cal.toml", rig)
    assert _import(bpy, tmp_path / "cal.toml") == {"FINISHED"}
    objs = _objects(bpy, panel)
    objs[2].location.x += 0.01  # 1 cm
    objs[3].data.lens *= 1.001
    bpy.context.view_layer.update()
    assert bpy.ops.primas.export_calibration(filepath=str(tmp_path / "out.toml")) == {"FINISHED"}
    back = load_calibration(tmp_path / "out.toml")
    for i in (0, 1):
        np.testing.assert_allclose(back[i].t, rig[i].t, rtol=0, atol=1e-9)
    moved = back[2].center - rig[2].center
    np.testing.assert_allclose(moved, [0.01, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(back[2].K, rig[2].K, rtol=1e-6)  # float32 storage
    np.testing.assert_array_equal(back[2].dist, rig[2].dist)
    assert back[3].K[0, 0] == pytest.approx(rig[3].K[0, 0] * 1.001, rel=1e-6)
    np.testing.assert_allclose(back[3].K[:2, 2], rig[3].K[:2, 2], atol=1e-3)


def test_reimport_updates_the_same_cameras(bpy_module, panel, empty_scene, tmp_path):
    bpy = bpy_module
    rig = _rig(seed=3)
    save_calibration(tmp_path / "a.toml", rig)
    assert _import(bpy, tmp_path / "a.toml") == {"FINISHED"}
    before = [o.name for o in _objects(bpy, panel)]
    moved = rig.replace(cameras=[c.replace(t=c.t + 0.1) for c in rig])
    save_calibration(tmp_path / "b.toml", moved)
    assert _import(bpy, tmp_path / "b.toml") == {"FINISHED"}
    objs = _objects(bpy, panel)
    assert [o.name for o in objs] == before
    assert len(bpy.data.cameras) == len(rig)
    for obj, cam in zip(objs, moved, strict=True):
        np.testing.assert_allclose(panel.calibrated_camera(obj, empty_scene).t, cam.t,
                                   atol=1e-9)


def test_cameras_of_different_sizes_are_reported(bpy_module, panel, empty_scene):
    rig = ring_rig(3, seed=1)
    big = rig[2]
    K = big.K.copy()
    K[:2, 2] = (959.5, 539.5)
    cams = [rig[0], rig[1], big.replace(size=(1920, 1080), K=K)]
    objs, notes = panel.build_cameras(bpy_module.context, rig.replace(cameras=cams))
    assert len(objs) == 3
    assert any("cam2 (1920×1080" in n and "one resolution per scene" in n for n in notes)
    assert (empty_scene.render.resolution_x, empty_scene.render.resolution_y) == (1280, 1024)
    back = panel.export_camera_set(bpy_module.context, objs)  # each at its own size
    for got, want in zip(back, cams, strict=True):
        assert got.size == want.size
        np.testing.assert_allclose(got.K, want.K, rtol=0, atol=1e-9)
    panel.use_camera_render(empty_scene, objs[2])
    assert (empty_scene.render.resolution_x, empty_scene.render.resolution_y) == (1920, 1080)


def _scene_state(bpy, scene):
    r = scene.render
    return (sorted(o.name for o in bpy.data.objects), sorted(c.name for c in bpy.data.cameras),
            [tuple(map(tuple, o.matrix_world)) for o in bpy.data.objects],
            (r.resolution_x, r.resolution_y, r.pixel_aspect_x, r.pixel_aspect_y),
            scene.primas_calibration.calibration_file)


def test_bad_files_give_an_error_and_leave_the_scene(bpy_module, panel, empty_scene, tmp_path):
    bpy = bpy_module
    rig = _rig(seed=2)
    save_calibration(tmp_path / "good.toml", rig)
    assert _import(bpy, tmp_path / "good.toml") == {"FINISHED"}
    before = _scene_state(bpy, empty_scene)

    (tmp_path / "notoml.toml").write_text("[cam_0\nname = 'x'\n")
    (tmp_path / "nokey.toml").write_text("[cam_0]\nname = 'x'\nsize = [640, 480]\n")
    # a valid second camera would go first; the third needs a lens below Blender's 1 mm
    tiny = Camera("tiny", (1280, 1024), [[10.0, 0, 639.5], [0, 10.0, 511.5], [0, 0, 1]])
    moved = [c.replace(t=c.t + 1.0) for c in rig]
    save_calibration(tmp_path / "tiny.toml", rig.replace(cameras=[*moved[:2], tiny]))
    cases = {"notoml.toml": "not valid TOML", "nokey.toml": "has no 'matrix'",
             "tiny.toml": "1 mm minimum", "absent.toml": "absent.toml"}
    for name, message in cases.items():
        with pytest.raises(RuntimeError, match=message):
            _import(bpy, tmp_path / name)
        assert _scene_state(bpy, empty_scene) == before, name


def test_export_errors(bpy_module, panel, empty_scene, tmp_path):
    bpy = bpy_module
    with pytest.raises(RuntimeError, match="no cameras to export"):
        bpy.ops.primas.export_calibration(filepath=str(tmp_path / "x.toml"))
    a = bpy.data.objects.new("a", bpy.data.cameras.new("a"))
    b = bpy.data.objects.new("b", bpy.data.cameras.new("b"))
    for obj in (a, b):
        empty_scene.collection.objects.link(obj)
        obj["primas_camera"] = "cam0"
    with pytest.raises(RuntimeError, match="both stand for camera 'cam0'"):
        bpy.ops.primas.export_calibration(filepath=str(tmp_path / "x.toml"))
    assert not (tmp_path / "x.toml").exists()
    del b["primas_camera"]
    b.select_set(True)
    assert bpy.ops.primas.export_calibration(filepath=str(tmp_path / "x.toml"),
                                             use_selection=True) == {"FINISHED"}
    back = load_calibration(tmp_path / "x.toml")
    assert back.names == ["b"]  # a user's camera: Blender's values, the scene's resolution
    assert back[0].size == (empty_scene.render.resolution_x, empty_scene.render.resolution_y)
