"""primas.import_markers in headless Blender: real C3D/TRC files against the ezc3d reference,
gaps, rates, axes, units, duplicate labels, non-marker channels and refused files."""

import json
import sys

import numpy as np
import pytest

from core.formats.markers3d import read_markers, write_markers
from core.take import Take, up_axis_rotation

pytestmark = pytest.mark.blender


@pytest.fixture
def importer(addon):
    return sys.modules[f"{addon}.primas_addon.importer"]


@pytest.fixture
def bake(addon):
    return sys.modules[f"{addon}.primas_addon.bake"]


def _import(bpy, path, **options):
    assert bpy.ops.primas.import_markers(filepath=str(path), **options) == {"FINISHED"}
    return bpy.data.collections[path.stem]


def test_every_c3d_file_agrees_with_the_ezc3d_reference(addon, bpy_module, importer,
                                                         shared_data):
    bpy = bpy_module
    reference = json.loads((shared_data / "c3d" / "reference-ezc3d.json").read_text())
    assert {r["file"] for r in reference} == {p.name for p in (shared_data / "c3d").glob("*.c3d")}
    for ref in reference:
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
        collection = _import(bpy, shared_data / "c3d" / ref["file"])
        assert len(collection.objects) == ref["points"], ref["file"]
        assert bpy.context.scene.render.fps / bpy.context.scene.render.fps_base == ref["rate"]
        take = importer.collection_take(collection)  # undoes the axes, units and frames
        valid = take.valid()
        assert valid.sum() == ref["valid_samples"], ref["file"]
        sums_mm = take.xyz[valid].sum(axis=0) * 1000.0
        # keys are float32: allow that rounding on top of the file's own quantisation
        float32 = 1000.0 * np.abs(take.xyz[valid]).sum(axis=0) * 2.0**-24
        np.testing.assert_allclose(sums_mm, ref["sum_valid_xyz"], rtol=0,
                                   atol=abs(ref["point_scale"]) + float32.max(),
                                   err_msg=ref["file"])
        labels = [o["primas_label"] for o in collection.objects]
        assert len(set(labels)) == len(labels)  # duplicates (e.g. RKNE twice) made unique


def test_trc_files_turn_y_up_to_z_up(addon, bpy_module, empty_scene, importer, shared_data):
    bpy = bpy_module
    for path in sorted((shared_data / "trc").glob("*.trc")):
        take = read_markers(path)
        collection = _import(bpy, path)
        assert take.metadata["up_axis"] == "+Y"
        rotation = np.asarray(collection["primas_rotation"]).reshape(3, 3)
        np.testing.assert_array_equal(rotation, up_axis_rotation("+Y"))
        obj = next(o for o in collection.objects if o["primas_label"] == take.labels[0])
        bpy.context.scene.frame_set(take.first_frame)
        expected = rotation @ take.xyz[0, 0]
        np.testing.assert_allclose(obj.matrix_world.translation, expected, atol=1e-6)
        back = importer.collection_take(collection)
        np.testing.assert_allclose(back.xyz, take.xyz, atol=1e-5, equal_nan=True)


def _synthetic(rate=100.0, frames=50):
    t = np.arange(frames) / rate
    xyz = np.stack([np.stack([np.cos(t + k), np.sin(t + k), 1.0 + 0.1 * k + 0 * t], axis=1)
                    for k in range(3)], axis=1)
    xyz[10:20, 1] = np.nan  # a gap in the middle
    xyz[:5, 2] = np.nan  # missing at the start
    return Take(xyz=xyz, labels=["A", "B", "C"], rate=rate, metadata={"up_axis": "+Z"})


def test_gaps_are_not_keyed_and_hide_the_marker(addon, bpy_module, empty_scene, bake,
                                                tmp_path):
    bpy = bpy_module
    path = tmp_path / "gappy.c3d"
    write_markers(path, _synthetic())
    collection = _import(bpy, path)
    obj = next(o for o in collection.objects if o["primas_label"] == "B")
    bag = bake.channelbag_of(obj)
    frames, _ = bake.read_fcurve(bag.fcurves.find("location", index=0))
    assert len(frames) == 40 and not np.isin(np.arange(11, 21), frames).any()
    hide_frames, hidden = bake.read_fcurve(bag.fcurves.find("hide_viewport"))
    np.testing.assert_array_equal(hide_frames, [1, 11, 21])
    np.testing.assert_array_equal(hidden, [0, 1, 0])
    interpolation = {k.interpolation for k in bag.fcurves.find("hide_render").keyframe_points}
    assert interpolation == {"CONSTANT"}
    for frame, expect in ((10, False), (11, True), (15.5, True), (20, True), (21, False)):
        bpy.context.scene.frame_set(int(frame), subframe=frame % 1)
        assert obj.hide_viewport is expect and obj.hide_render is expect, frame
    late = next(o for o in collection.objects if o["primas_label"] == "C")
    bpy.context.scene.frame_set(3)
    assert late.hide_viewport
    # one action for the take, one slot per marker
    assert obj.animation_data.action == late.animation_data.action
    assert len(obj.animation_data.action.slots) == 3


def test_rates_units_and_retiming(addon, bpy_module, empty_scene, importer, tmp_path):
    bpy = bpy_module
    scene = bpy.context.scene
    path = tmp_path / "ntsc.trc"
    write_markers(path, _synthetic(rate=29.97))
    _import(bpy, path)
    assert (scene.render.fps, scene.render.fps_base) == (30, pytest.approx(30 / 29.97))
    assert (scene.frame_start, scene.frame_end) == (1, 50)
    # keep the scene's 30 fps: keys are retimed; Blender units of 1 mm
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 25, 1.0
    scene.unit_settings.scale_length = 0.001
    collection = _import(bpy, path, use_file_rate=False)
    assert scene.render.fps == 25
    assert collection["primas_frame_step"] == pytest.approx(25 / 29.97)
    obj = next(o for o in collection.objects if o["primas_label"] == "A")
    scene.frame_set(1)
    np.testing.assert_allclose(obj.location, np.array([1.0, 0.0, 1.0]) * 1000.0, rtol=1e-6)
    back = importer.collection_take(collection)
    np.testing.assert_allclose(back.xyz, read_markers(path).xyz, atol=1e-6, equal_nan=True)


def test_non_marker_channels_are_skipped(addon, bpy_module, empty_scene, tmp_path):
    bpy = bpy_module
    take = _synthetic()
    labels = ["A", "LKneeAngles", "C"]
    meta = {"up_axis": "+Z", "point_kinds": {"angles": ["LKneeAngles"]}}
    path = tmp_path / "model.c3d"
    write_markers(path, Take(xyz=take.xyz, labels=labels, rate=100.0, metadata=meta))
    assert read_markers(path).metadata["non_marker_labels"] == ["LKneeAngles"]
    collection = _import(bpy, path)
    assert sorted(o["primas_label"] for o in collection.objects) == ["A", "C"]
    only_angles = tmp_path / "angles.c3d"
    meta = {"up_axis": "+Z", "point_kinds": {"angles": ["LKneeAngles"]}}
    write_markers(only_angles, Take(xyz=take.xyz[:, :1], labels=["LKneeAngles"], rate=100.0,
                                    metadata=meta))
    before = (len(bpy.data.objects), len(bpy.data.collections), len(bpy.data.actions))
    with pytest.raises(RuntimeError, match="cannot import angles.c3d: .*holds no markers"):
        bpy.ops.primas.import_markers(filepath=str(only_angles))
    assert (len(bpy.data.objects), len(bpy.data.collections), len(bpy.data.actions)) == before


def test_malformed_files_are_refused_and_nothing_changes(addon, bpy_module, empty_scene,
                                                         tmp_path):
    bpy = bpy_module
    good = tmp_path / "good.c3d"
    write_markers(good, _synthetic())
    _import(bpy, good)
    before = (len(bpy.data.objects), len(bpy.data.collections), len(bpy.data.actions))
    broken = tmp_path / "broken.c3d"
    broken.write_bytes(good.read_bytes()[:700])
    garbage = tmp_path / "garbage.trc"
    garbage.write_text("this is not a TRC file\n")
    for path, message in ((broken, "cannot import broken.c3d"),
                          (garbage, "cannot import garbage.trc"),
                          (tmp_path / "absent.c3d", "no marker file"),
                          (tmp_path / "notes.txt", "unknown extension")):
        with pytest.raises(RuntimeError, match=message):
            bpy.ops.primas.import_markers(filepath=str(path))
    assert (len(bpy.data.objects), len(bpy.data.collections), len(bpy.data.actions)) == before


def test_the_operator_is_in_the_file_import_menu(addon, bpy_module, importer):
    menu = bpy_module.types.TOPBAR_MT_file_import
    assert importer._menu_import in menu._dyn_ui_initialize()


def test_points_csv_imports(addon, bpy_module, empty_scene, importer, tmp_path):
    bpy = bpy_module
    path = tmp_path / "points.csv"
    take = _synthetic(rate=120.0)
    write_markers(path, take)
    collection = _import(bpy, path)
    scene = bpy.context.scene
    assert scene.render.fps / scene.render.fps_base == pytest.approx(read_markers(path).rate)
    back = importer.collection_take(collection)
    np.testing.assert_allclose(back.xyz, take.xyz, atol=1e-6, equal_nan=True)
