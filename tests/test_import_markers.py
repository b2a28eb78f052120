"""primas.import_markers in headless Blender: real C3D/TRC files against the ezc3d reference,
gaps, rates, axes, units, duplicate labels, non-marker channels and refused files."""

import sys

import numpy as np
import pytest
from c3d_reference import references

from core.formats.markers3d import read_markers, write_markers
from core.take import Analog, Event, ForcePlatform, Take, up_axis_rotation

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
    # c3d/ and c3d-extra/ (the EVaRT file, which ezc3d misreads: c3d_reference.EZC3D_MISREADS)
    bpy = bpy_module
    for path, ref in references(shared_data):
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
        collection = _import(bpy, path)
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
        assert labels == [o.name for o in collection.objects]  # named after their labels
        read = read_markers(path)
        analog = bpy.data.objects[f"{path.stem} analog"]
        assert analog["primas_analog_rate"] == read.analog.rate
        assert list(analog["primas_analog_labels"]) == read.analog.labels
        assert collection["primas_analog_channels"] == read.analog.n_channels
        assert collection["primas_platforms"] == len(read.force_platforms)
        markers = bpy.context.scene.timeline_markers
        assert sorted(m.frame for m in markers) == sorted(
            int(round(f)) for f in read.event_frames())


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


def test_analog_channels_become_animated_properties(addon, bpy_module, empty_scene, bake,
                                                    shared_data):
    bpy = bpy_module
    path = shared_data / "c3d" / "MotionAnalysis-Walk1.c3d"
    take = read_markers(path)
    collection = _import(bpy, path)
    child = bpy.data.collections[f"{path.stem} analog"]
    assert child.name in collection.children and len(collection.objects) == take.n_markers
    obj = bpy.data.objects[f"{path.stem} analog"]
    bag = bake.channelbag_of(obj)
    per_frame = take.analog.rate / take.rate  # 16 samples a frame
    for c, label in enumerate(take.analog.labels):
        frames, values = bake.read_fcurve(bag.fcurves.find(f'["{label}"]'))
        np.testing.assert_allclose(frames, 1 + np.arange(take.analog.n_samples) / per_frame,
                                   rtol=0, atol=1e-4)
        np.testing.assert_allclose(values, take.analog.samples[:, c], rtol=2e-7, atol=1e-6)
    assert obj.id_properties_ui("F1Z").as_dict()["description"] == "F1Z (N)"
    bpy.context.scene.frame_set(11)
    assert obj["F1Z"] == pytest.approx(take.analog.samples[160, 2], rel=1e-6)
    # the force platforms: quads at their corners (mm in the file -> m in Blender)
    for i, platform in enumerate(take.force_platforms):
        plate = bpy.data.objects[f"{path.stem} FP{i + 1}"]
        corners = np.array([v.co for v in plate.data.vertices])
        np.testing.assert_allclose(corners, platform.corners @ up_axis_rotation(take.metadata).T,
                                   atol=1e-6)
        assert list(plate["primas_channels"]) == [take.analog.labels[c]
                                                  for c in platform.channels]
    # the events: timeline markers at frame 1 + time * rate
    markers = sorted((m.frame, m.name) for m in bpy.context.scene.timeline_markers)
    assert markers[:3] == [(35, "LHS"), (45, "RTO"), (70, "RHS")]


def test_channels_and_events_follow_retiming(addon, bpy_module, empty_scene, bake, tmp_path):
    bpy = bpy_module
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 50, 1.0
    take = _synthetic(rate=100.0, frames=50)
    analog = Analog(samples=np.arange(200.0)[:, None] * [1.0, -2.0], labels=["EMG", "EMG 2"],
                    rate=400.0, units=["V", "mV"])
    corners = [[0.5, 0.3, 0], [0, 0.3, 0], [0, 0, 0], [0.5, 0, 0]]
    take = Take(xyz=take.xyz, labels=take.labels, rate=100.0, first_frame=11,
                metadata=take.metadata, analog=analog,
                force_platforms=[ForcePlatform(type=2, corners=corners, origin=[0, 0, 0],
                                               channels=[1, 0])],
                events=[Event(label="Foot Strike", context="Left", time=0.2)])
    path = tmp_path / "retimed.c3d"
    write_markers(path, take)
    _import(bpy, path, use_file_rate=False)  # keys at scene frame 1 + (i * 50 / 100)
    obj = bpy.data.objects["retimed analog"]
    frames, values = bake.read_fcurve(bake.channelbag_of(obj).fcurves.find('["EMG 2"]'))
    np.testing.assert_allclose(frames, 1 + np.arange(200) / 8, atol=1e-5)
    np.testing.assert_allclose(values, -2.0 * np.arange(200), atol=1e-4)
    (marker,) = scene.timeline_markers
    # frame number 1 + 0.2 s * 100 Hz = 21, i.e. index 10 after the first frame (11)
    assert marker.name == "Left Foot Strike" and marker.frame == 1 + 10 // 2
    assert list(bpy.data.objects["retimed FP1"]["primas_channels"]) == ["EMG 2", "EMG"]


def test_options_leave_channels_and_events_out(addon, bpy_module, empty_scene, shared_data):
    bpy = bpy_module
    path = shared_data / "c3d" / "pc_real.c3d"
    collection = _import(bpy, path, import_analog=False, import_events=False)
    assert not collection.children and not bpy.context.scene.timeline_markers
    assert f"{path.stem} analog" not in bpy.data.objects
    assert collection["primas_analog_channels"] == 0 and collection["primas_events"] == 0


def test_model_outputs_come_in_when_asked(addon, bpy_module, empty_scene, bake, importer,
                                          tmp_path):
    bpy = bpy_module
    take = _synthetic()
    degrees = take.xyz.copy()
    degrees[:, 1] = [10.0, -5.0, 30.0]  # knee angles, in the file's units
    labels = ["A", "LKneeAngles", "C"]
    meta = {"up_axis": "+Z", "point_kinds": {"angles": ["LKneeAngles"]}}
    path = tmp_path / "model.c3d"
    # the reader turns every POINT into metres (mm / 1000), angles too: store 1e-3 x degrees
    write_markers(path, Take(xyz=np.where([False, True, False], 1e-3, 1.0)[:, None] * degrees,
                             labels=labels, rate=100.0, metadata=meta))
    collection = _import(bpy, path, import_outputs=True)
    assert sorted(o["primas_label"] for o in collection.objects) == ["A", "C"]
    outputs = bpy.data.collections["model outputs"]
    (knee,) = outputs.objects
    assert knee.name == "LKneeAngles" and knee["primas_kind"] == "angles"
    frames, values = bake.read_fcurve(bake.channelbag_of(knee).fcurves.find("location", index=2))
    np.testing.assert_allclose(values, 30.0, rtol=1e-6)  # not scaled, not turned
    assert collection["primas_outputs"] == 1
    assert importer.collection_take(collection).labels == ["A", "C"]
    only = tmp_path / "angles.c3d"
    write_markers(only, Take(xyz=degrees[:, 1:2] * 1e-3, labels=["LKneeAngles"], rate=100.0,
                             metadata=meta))
    with pytest.raises(RuntimeError, match="tick Model Outputs"):
        bpy.ops.primas.import_markers(filepath=str(only))
    collection = _import(bpy, only, import_outputs=True)
    assert not collection.objects and len(bpy.data.collections["angles outputs"].objects) == 1


def test_duplicate_labels_get_distinct_predictable_names(addon, bpy_module, empty_scene,
                                                        tmp_path):
    bpy = bpy_module
    take = _synthetic()
    xyz = np.concatenate([take.xyz, take.xyz[:, :2]], axis=1)
    path = tmp_path / "dupes.c3d"
    write_markers(path, Take(xyz=xyz, labels=["RKNE", "M", "RKNE_2", "X", "Y"], rate=100.0))
    data = bytearray(path.read_bytes())  # rename X and Y to RKNE and "" in the file itself
    at = data.index(b"RKNE  M     RKNE_2X     Y     ")
    data[at : at + 30] = b"RKNE  M     RKNE_2RKNE        "
    path.write_bytes(bytes(data))
    read = read_markers(path)
    assert read.metadata["original_labels"] == ["RKNE", "M", "RKNE_2", "RKNE", ""]
    assert read.labels == ["RKNE", "M", "RKNE_2", "RKNE_3", "M005"]
    collection = _import(bpy, path)
    assert [o.name for o in collection.objects] == read.labels  # same names in Blender
    bpy.data.collections.remove(collection)
    again = _import(bpy, path)  # Blender's .001 only where an object of the name exists
    assert sorted(o["primas_label"] for o in again.objects) == sorted(read.labels)
    assert all(o.name.startswith(o["primas_label"] + ".") for o in again.objects)


def test_a_failed_import_leaves_nothing_behind(addon, bpy_module, empty_scene, importer,
                                               shared_data, monkeypatch):
    bpy = bpy_module
    channels = sys.modules[f"{addon}.primas_addon.import_channels"]
    path = shared_data / "c3d" / "MotionAnalysis-Walk1.c3d"

    def broken(scene, take, frames_of):
        scene.timeline_markers.new("half made", frame=1)
        raise RuntimeError("disk full")

    monkeypatch.setattr(channels, "build_events", broken)
    data = (bpy.data.objects, bpy.data.collections, bpy.data.actions, bpy.data.meshes)
    before = [len(d) for d in data]
    with pytest.raises(RuntimeError, match="disk full"):
        importer.build_take(bpy.context, read_markers(path), name="walk")
    assert [len(d) for d in data] == before
    # the marker the failing step made is its own; the ones build_take made are gone
    assert [m.name for m in bpy.context.scene.timeline_markers] == ["half made"]
