"""The rig path in headless Blender: the built-in figure armature and its walk, markers solved
and baked back onto it, bad mappings refused, the live preview, and the exports."""

import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.formats.markers3d import read_markers
from core.rig import BoneMapping, Mapping, load_mapping, save_mapping
from core.rig.figure import load_figure
from core.rig.markerset import load_markerset, markers_world
from core.synth.gait import walk
from core.take import Take

pytestmark = pytest.mark.blender

FRAMES, RATE, SEED = 240, 100.0, 2
NAME = "PRIMAS figure"
MARKERS = f"{NAME} markers"


@pytest.fixture(scope="module")
def truth():
    figure = load_figure()
    return figure, walk(figure, frames=FRAMES, rate=RATE, seed=SEED)


@pytest.fixture
def built(addon, bpy_module, empty_scene):
    bpy = bpy_module
    result = bpy.ops.primas.build_figure(name=NAME, frames=FRAMES, rate=RATE, seed=SEED,
                                         with_markers=True)
    assert result == {"FINISHED"}
    return bpy.data.objects[NAME]


def _poses(bpy, obj, names, frames):
    out = []
    for frame in frames:
        bpy.context.scene.frame_set(int(frame))
        out.append([np.array(obj.pose.bones[n].matrix) for n in names])
    return np.array(out)


def _angle_deg(a, b):
    rel = np.swapaxes(a[..., :3, :3], -1, -2) @ b[..., :3, :3]
    return np.degrees(Rotation.from_matrix(rel.reshape(-1, 3, 3)).magnitude()).reshape(
        rel.shape[:-2])


def test_the_figure_armature_and_its_walk(bpy_module, built, truth, addon):
    bpy = bpy_module
    figure, motion = truth
    rest = np.array([np.array(built.data.bones[n].matrix_local) for n in figure.names])
    np.testing.assert_allclose(rest, figure.rest, atol=1e-6)  # float32 bone matrices
    frames = [1, 37, 120, FRAMES]
    poses = _poses(bpy, built, figure.names, frames)
    np.testing.assert_allclose(poses, motion.transforms[np.array(frames) - 1], atol=1e-5)
    bake = sys.modules[f"{addon}.primas_addon.bake"]
    bag = bake.channelbag_of(built)
    assert len(bag.fcurves) == 4 * len(figure) + 3
    assert {len(fc.keyframe_points) for fc in bag.fcurves} == {FRAMES}
    assert [g.name for g in bag.groups] == list(figure.names)
    scene = bpy.context.scene
    assert scene.render.fps / scene.render.fps_base == RATE
    assert len(bpy.data.collections[MARKERS].objects) == len(load_markerset())


@pytest.mark.parametrize("mapping", ["primas_body", "plugin_gait"])
def test_solved_bones_follow_the_walk(bpy_module, built, truth, mapping):
    bpy = bpy_module
    figure, motion = truth
    old_action = built.animation_data.action
    result = bpy.ops.primas.solve_markers(armature=NAME, markers=MARKERS, mapping=mapping,
                                          static_frame=50)
    assert result == {"FINISHED"}
    assert built.animation_data.action != old_action  # the solve is a new action
    frames = np.arange(1, FRAMES + 1, 7)
    poses = _poses(bpy, built, figure.names, frames)
    expected = motion.transforms[frames - 1]
    angle = _angle_deg(expected, poses).max(axis=0)
    dist = np.linalg.norm(poses[..., :3, 3] - expected[..., :3, 3], axis=-1).max(axis=0)
    skip = {"toe_L", "toe_R"} if mapping == "plugin_gait" else set()  # PiG has no toe marker
    keep = [i for i, n in enumerate(figure.names) if n not in skip]
    assert angle[keep].max() < 0.5 and dist[keep].max() < 1e-3
    # in practice the only error left is float32 keyframes
    assert angle[keep].max() < 0.01 and dist[keep].max() < 2e-5


def test_a_mapping_with_absent_markers_or_bones_changes_nothing(bpy_module, built, tmp_path):
    bpy = bpy_module
    base = load_mapping("primas_body")
    bad = Mapping("bad", base.bones + (BoneMapping("tail", "hinge", ("TAIL1",), axis="X"),))
    path = tmp_path / "bad.toml"
    save_mapping(path, bad)
    action = built.animation_data.action
    curves = len(action.layers[0].strips[0].channelbag(built.animation_data.action_slot).fcurves)
    count = len(bpy.data.actions)
    with pytest.raises(RuntimeError, match="no bones \\['tail'\\].*no markers \\['TAIL1'\\]"):
        bpy.ops.primas.solve_markers(armature=NAME, markers=MARKERS, mapping=str(path))
    with pytest.raises(RuntimeError, match="no imported marker collection 'nope'"):
        bpy.ops.primas.solve_markers(armature=NAME, markers="nope")
    with pytest.raises(RuntimeError, match="static frame 9999 is outside .PRIMAS figure markers."):
        bpy.ops.primas.solve_markers(armature=NAME, markers=MARKERS, static_frame=9999)
    broken = tmp_path / "broken.toml"
    broken.write_text("[bones.pelvis]\nsolve = 'rigid'\nmarkers = ['LASI']\n")
    with pytest.raises(RuntimeError, match="takes at least 3 marker"):
        bpy.ops.primas.solve_markers(armature=NAME, markers=MARKERS, mapping=str(broken))
    assert built.animation_data.action == action and len(bpy.data.actions) == count
    assert len(action.layers[0].strips[0].channelbag(built.animation_data.action_slot)
               .fcurves) == curves


def test_gaps_leave_unkeyed_frames(bpy_module, built, addon, truth):
    bpy = bpy_module
    figure, _ = truth
    bake = sys.modules[f"{addon}.primas_addon.bake"]
    collection = bpy.data.collections[MARKERS]
    for label in ("LASI", "RPSI"):  # two of four pelvis markers gone on frames 101–110
        obj = next(o for o in collection.objects if o["primas_label"] == label)
        for fc in bake.channelbag_of(obj).fcurves:
            if fc.data_path == "location":
                for point in [p for p in fc.keyframe_points if 101 <= p.co[0] <= 110][::-1]:
                    fc.keyframe_points.remove(point)
    assert bpy.ops.primas.solve_markers(armature=NAME, markers=MARKERS, static_frame=1) == {
        "FINISHED"}
    bag = bake.channelbag_of(built)
    pelvis = bag.fcurves.find('pose.bones["pelvis"].rotation_quaternion', index=0)
    frames, _ = bake.read_fcurve(pelvis)
    assert len(frames) == FRAMES - 10 and not np.isin(np.arange(101, 111), frames).any()
    thigh = bag.fcurves.find('pose.bones["thigh_L"].rotation_quaternion', index=0)
    assert len(thigh.keyframe_points) == FRAMES - 10  # relative to the lost pelvis
    shin = bag.fcurves.find('pose.bones["shin_L"].rotation_quaternion', index=0)
    assert len(shin.keyframe_points) == FRAMES


def test_live_preview_follows_the_markers(bpy_module, built, truth):
    bpy = bpy_module
    figure, motion = truth
    scene = bpy.context.scene
    scene.frame_set(30)  # calibrated where the armature's pose matches the markers
    assert bpy.ops.primas.preview_markers(armature=NAME, markers=MARKERS) == {"FINISHED"}
    built.animation_data.action = None  # from now on only the constraints move it
    thigh = built.pose.bones["thigh_L"]
    assert [c.type for c in thigh.constraints] == ["COPY_TRANSFORMS"]
    frames = np.arange(1, FRAMES + 1, 11)
    poses = _poses(bpy, built, figure.names, frames)
    expected = motion.transforms[frames - 1]
    angle = dict(zip(figure.names, _angle_deg(expected, poses).max(axis=0), strict=True))
    dist = dict(zip(figure.names, np.linalg.norm(poses[..., :3, 3] - expected[..., :3, 3],
                                                 axis=-1).max(axis=0), strict=True))
    # bones with markers (rigid, hinge) follow exactly; the interpolated spine and neck
    # only approximately (Copy Rotation slerps; the chain's rest frames differ), and the
    # bones connected above them inherit that position error
    interpolated = {"spine1", "spine2", "neck"}
    above = {"spine3", "head", "clavicle_L", "clavicle_R"}
    for bone in figure.names:
        if bone in interpolated:
            assert angle[bone] < 6.0 and dist[bone] < 0.02, bone
        elif bone in above:
            assert angle[bone] < 0.01 and dist[bone] < 0.02, bone
        else:
            assert angle[bone] < 0.01 and dist[bone] < 1e-4, bone
    assert bpy.ops.primas.clear_preview(armature=NAME) == {"FINISHED"}
    assert not thigh.constraints and not [o for o in bpy.data.objects if "preview" in o.name]


def test_exports(bpy_module, built, truth, tmp_path):
    bpy = bpy_module
    figure, motion = truth
    markerset = load_markerset()
    for ext in ("c3d", "trc"):
        path = tmp_path / f"walk.{ext}"
        assert bpy.ops.primas.export_markers(markers=MARKERS, filepath=str(path)) == {
            "FINISHED"}
        take = read_markers(path).select_markers(markerset.names)
        expected = markers_world(markerset, figure, motion.transforms)
        if ext == "trc":
            expected = expected @ np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]]).T  # Z-up → Y-up
        np.testing.assert_allclose(take.xyz, expected, atol=2e-6)
    bvh = tmp_path / "walk.bvh"
    assert bpy.ops.primas.export_animation(armature=NAME, filepath=str(bvh)) == {"FINISHED"}
    text = bvh.read_text()
    assert text.count("JOINT") + text.count("ROOT") == len(figure)
    assert f"Frames: {FRAMES}" in text
    # Blender's BVH importer reads it back to the same bone positions (the exporter writes
    # Blender's Z-up axes as they are; the importer assumes Y-up unless told)
    bpy.ops.import_anim.bvh(filepath=str(bvh), rotate_mode="NATIVE", axis_forward="Y",
                            axis_up="Z")
    back = bpy.context.active_object
    assert back.type == "ARMATURE" and back != built
    heads = []
    for frame in (1, 100, FRAMES):
        bpy.context.scene.frame_set(frame)
        heads.append([np.array((back.matrix_world @ back.pose.bones[n].matrix).translation)
                      for n in figure.names])
    expected = motion.transforms[np.array([0, 99, FRAMES - 1])][..., :3, 3]
    assert np.abs(np.array(heads) - expected).max() < 1e-3
    fbx = tmp_path / "walk.fbx"
    assert bpy.ops.primas.export_animation(armature=NAME, filepath=str(fbx)) == {"FINISHED"}
    bpy.ops.import_scene.fbx(filepath=str(fbx))
    imported = [o for o in bpy.context.selected_objects if o.type == "ARMATURE"]
    assert len(imported) == 1 and len(imported[0].data.bones) == len(figure)
    assert imported[0].animation_data.action.frame_range[1] >= FRAMES
    with pytest.raises(RuntimeError, match="use .bvh or .fbx"):
        bpy.ops.primas.export_animation(armature=NAME, filepath=str(tmp_path / "x.obj"))


def _rows(mapping, *, drop_fixed=False):
    # field tuples: the add-on's core is another module object than the tests' core
    return [(b.bone, b.solve, b.markers, b.roll, b.axis, b.between) for b in mapping.bones
            if not (drop_fixed and b.solve == "fixed")]


def test_rig_panel_list_assigns_markers_and_saves_a_mapping(bpy_module, built, tmp_path):
    bpy = bpy_module
    scene = bpy.context.scene
    props = scene.primas_rig
    props.armature = built
    props.markers = bpy.data.collections[MARKERS]
    assert bpy.ops.primas.mapping_from_armature() == {"FINISHED"}
    assert [row.bone for row in props.bones] == list(load_figure().names)
    assert bpy.ops.primas.load_mapping() == {"FINISHED"}  # the built-in primas_body
    # (rows left fixed without markers are dropped: unnamed bones are fixed anyway)
    assert _rows(props.to_mapping()) == _rows(load_mapping("primas_body"), drop_fixed=True)
    # the list assigns the selected marker empties to the active bone
    pelvis = next(i for i, row in enumerate(props.bones) if row.bone == "pelvis")
    props.active = pelvis
    props.bones[pelvis].markers, props.bones[pelvis].solve = "", "fixed"
    for obj in props.markers.objects:
        obj.select_set(obj["primas_label"] in ("LASI", "RASI", "LPSI", "RPSI"))
    assert bpy.ops.primas.assign_markers() == {"FINISHED"}
    assert props.bones[pelvis].solve == "rigid"
    assert set(props.bones[pelvis].markers.split(", ")) == {"LASI", "RASI", "LPSI", "RPSI"}
    props.mapping_path = str(tmp_path / "mine.toml")
    props.mapping_name = "mine"
    assert bpy.ops.primas.save_mapping() == {"FINISHED"}
    saved = load_mapping(tmp_path / "mine.toml")
    assert saved.name == "mine" and saved.rig == NAME
    assert {b.bone: set(b.all_markers()) for b in saved.bones} == {
        b.bone: set(b.all_markers()) for b in load_mapping("primas_body").bones
        if b.solve != "fixed"}
    # the saved file drives the solve (the mapping path is the panel's)
    assert bpy.ops.primas.solve_markers(armature=NAME, markers=MARKERS, static_frame=1) == {
        "FINISHED"}
    # a row naming an absent marker is refused, and the file is left as it was
    props.bones[pelvis].markers = "LASI, RASI, XYZ1"
    before = (tmp_path / "mine.toml").read_text()
    with pytest.raises(RuntimeError, match="no markers \\['XYZ1'\\]"):
        bpy.ops.primas.save_mapping()
    assert (tmp_path / "mine.toml").read_text() == before


def test_solve_onto_a_user_rig(addon, bpy_module, empty_scene, shared_data, tmp_path):
    """Any rig: the CMU BVH's 31-bone armature (its own names and bone frames), three markers
    fixed on every bone, mapped with the panel's mapping type and solved back onto it."""
    bpy = bpy_module
    rig = sys.modules[f"{addon}.primas_addon.rig"]
    importer = sys.modules[f"{addon}.primas_addon.importer"]
    bpy.ops.import_anim.bvh(filepath=str(shared_data / "bvh" / "131_03.bvh"),
                            global_scale=0.0564, frame_start=1)
    obj = bpy.context.active_object
    skeleton = rig.armature_skeleton(obj)
    assert len(skeleton.names) == 31 and "LeftKnee" in skeleton.names
    frames = 48
    truth = []
    for frame in range(1, frames + 1):
        bpy.context.scene.frame_set(frame)
        truth.append(np.array(obj.matrix_world) @ rig.pose_matrices(obj, skeleton.names))
    truth = np.array(truth)
    labels, columns = [], []
    for s, name in enumerate(skeleton.names):
        length = max(obj.data.bones[name].length, 0.02)  # the BVH has zero-length end bones
        for k, offset in enumerate(([0.04, 0, 0], [0, 0.6 * length, 0],
                                    [0, 0.3 * length, 0.04])):
            labels.append(f"{name}_{k}")
            columns.append(truth[:, s, :3, :3] @ offset + truth[:, s, :3, 3])
    take = Take(xyz=np.stack(columns, axis=1), labels=labels, rate=120.0,
                metadata={"up_axis": "+Z"})
    importer.build_take(bpy.context, take, name="cmu markers")
    mapping = Mapping("cmu", tuple(BoneMapping(n, "rigid", tuple(f"{n}_{k}" for k in range(3)))
                                   for n in skeleton.names))
    save_mapping(tmp_path / "cmu.toml", mapping)
    assert bpy.ops.primas.solve_markers(armature=obj.name, markers="cmu markers",
                                        mapping=str(tmp_path / "cmu.toml"),
                                        static_frame=1) == {"FINISHED"}
    solved = []
    for frame in range(1, frames + 1):
        bpy.context.scene.frame_set(frame)
        solved.append(np.array(obj.matrix_world) @ rig.pose_matrices(obj, skeleton.names))
    solved = np.array(solved)
    assert _angle_deg(truth, solved).max() < 0.01
    assert np.abs(solved[..., :3, 3] - truth[..., :3, 3]).max() < 1e-5


def test_rest_pose_armature_calibrated_on_a_static_trial(addon, bpy_module, empty_scene, truth):
    """A second armature in the rest pose, moved and turned in the scene, calibrated on a
    separate static trial (the subject standing in that rest pose at that place)."""
    bpy = bpy_module
    figure, motion = truth
    importer = sys.modules[f"{addon}.primas_addon.importer"]
    assert bpy.ops.primas.build_figure(name=NAME, frames=FRAMES, rate=RATE, seed=SEED,
                                       with_markers=True) == {"FINISHED"}
    assert bpy.ops.primas.build_figure(name="rest", animate=False) == {"FINISHED"}
    rest = bpy.data.objects["rest"]
    placed = np.eye(4)
    placed[:3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    placed[:3, 3] = [0.4, -0.2, 0.0]
    from mathutils import Matrix

    rest.matrix_world = Matrix([list(r) for r in placed])  # (a bare sequence is column-major)
    markerset = load_markerset()
    standing = markers_world(markerset, figure, np.repeat(figure.rest[None], 3, axis=0))
    standing = standing @ placed[:3, :3].T + placed[:3, 3]
    importer.build_take(bpy.context, Take(xyz=standing, labels=markerset.names, rate=RATE,
                                          metadata={"up_axis": "+Z"}), name="static trial")
    assert bpy.ops.primas.solve_markers(armature="rest", markers=MARKERS,
                                        static_markers="static trial", static_frame=2) == {
        "FINISHED"}
    frames = np.arange(1, FRAMES + 1, 9)
    poses = _poses(bpy, rest, figure.names, frames)  # armature space
    expected = np.linalg.inv(placed) @ motion.transforms[frames - 1]  # the walk, seen from it
    assert _angle_deg(expected, poses).max() < 0.01
    assert np.abs(poses[..., :3, 3] - expected[..., :3, 3]).max() < 2e-5
    with pytest.raises(RuntimeError, match="static frame 7 is outside 'static trial'"):
        bpy.ops.primas.solve_markers(armature="rest", markers=MARKERS,
                                     static_markers="static trial", static_frame=7)


class _Layout:
    """Stands in for a UI layout: checks every property and operator the panel names."""

    def __init__(self, bpy):
        self.bpy, self.ops = bpy, []

    def _self(self, *_args, **_kwargs):
        return self

    row = column = box = _self

    def label(self, **_kwargs):
        pass

    def prop(self, data, name, **_kwargs):
        assert name in data.bl_rna.properties, name

    def template_list(self, list_type, _id, data, name, active_data, active, **_kwargs):
        assert hasattr(self.bpy.types, list_type)
        assert name in data.bl_rna.properties and active in active_data.bl_rna.properties

    def operator(self, idname, **_kwargs):
        module, name = idname.split(".")
        known = getattr(self.bpy.ops, module).__getattr__(name).get_rna_type().properties.keys()
        self.ops.append(idname)

        class Props:
            def __setattr__(self, key, value):
                assert key in known, (idname, key)

        return Props()


def test_rig_panel_draws_real_properties_and_operators(bpy_module, built):
    bpy = bpy_module
    props = bpy.context.scene.primas_rig
    props.armature = built
    props.markers = bpy.data.collections[MARKERS]
    bpy.ops.primas.load_mapping()
    panel = bpy.types.PRIMAS_PT_rig
    layout = _Layout(bpy)
    panel.draw(type("P", (), {"layout": layout})(), bpy.context)
    assert {"primas.solve_markers", "primas.preview_markers", "primas.export_animation",
            "primas.import_markers", "primas.build_figure", "primas.save_mapping"} <= set(
        layout.ops)


def test_save_mapping_is_greyed_out_without_a_file(addon, bpy_module, empty_scene, tmp_path):
    bpy = bpy_module
    props = bpy.context.scene.primas_rig
    props.mapping_path = ""
    assert not bpy.ops.primas.save_mapping.poll()
    with pytest.raises(RuntimeError, match="set the mapping file to save to"):
        bpy.ops.primas.save_mapping()
    props.mapping_path = str(tmp_path / "mine.toml")
    assert bpy.ops.primas.save_mapping.poll()


def test_the_panels_solve_modes_are_the_cores(addon, bpy_module):
    from core.rig.modes import SOLVE_MODES

    bpy = bpy_module
    row = bpy.context.scene.primas_rig.bl_rna.properties["bones"].fixed_type
    items = row.properties["solve"].enum_items
    assert [(i.identifier, i.name, i.description) for i in items] == [
        (m.name, m.label, m.description) for m in SOLVE_MODES.values()]
