"""Rig operators: the built-in figure as an armature, markers solved and baked onto any
armature, a constraint-driven preview, and exports (C3D/TRC of markers, BVH/FBX of a rig)."""

from pathlib import Path

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

from .. import core
from ..core.formats.markers3d import write_markers
from ..core.rig import Skeleton, calibrate, check_mapping, load_mapping, solve
from ..core.rig.figure import load_figure
from ..core.rig.markerset import load_markerset, markers_world
from ..core.synth.gait import walk
from ..core.take import Take
from . import bake
from .importer import build_take, collection_positions, collection_take, set_scene_rate

PREVIEW = "PRIMAS preview"
"""Name of every constraint (and prefix of every helper empty) the preview adds."""


def _wxyz(quat_xyzw):
    return np.concatenate([quat_xyzw[..., 3:], quat_xyzw[..., :3]], axis=-1)


def armature_skeleton(armature) -> Skeleton:
    """The armature's bones (parents first) with their rest frames ``bone.matrix_local``."""
    order = []

    def visit(bone):
        order.append(bone)
        for child in bone.children:
            visit(child)

    for bone in armature.data.bones:
        if bone.parent is None:
            visit(bone)
    names = [b.name for b in order]
    parents = [-1 if b.parent is None else names.index(b.parent.name) for b in order]
    return Skeleton(names, parents, np.array([np.array(b.matrix_local) for b in order]))


def pose_matrices(armature, names) -> np.ndarray:
    """(S, 4, 4) armature-space pose matrices (``pose_bone.matrix``) at the current frame."""
    return np.array([np.array(armature.pose.bones[n].matrix) for n in names])


def build_figure_armature(context, figure, name: str):
    """An armature object whose edit bones are the figure's segments (head, tail, roll)."""
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    context.scene.collection.objects.link(obj)
    context.view_layer.objects.active = obj
    with context.temp_override(active_object=obj, object=obj):
        bpy.ops.object.mode_set(mode="EDIT")
        try:
            for seg in figure.segments:
                edit = data.edit_bones.new(seg.name)
                edit.head, edit.tail, edit.roll = seg.head, seg.tail, seg.roll
                if seg.parent is not None:
                    parent = data.edit_bones[seg.parent]
                    edit.parent = parent
                    edit.use_connect = bool(np.allclose(parent.tail, seg.head, atol=1e-6))
        finally:
            bpy.ops.object.mode_set(mode="OBJECT")
    for pose_bone in obj.pose.bones:
        pose_bone.rotation_mode = "QUATERNION"
    return obj


class PRIMAS_OT_build_figure(bpy.types.Operator):
    """Build the built-in figure as an armature, with its procedural walk baked"""

    bl_idname = "primas.build_figure"
    bl_label = "Build Figure"
    bl_options = {"REGISTER", "UNDO"}

    name: StringProperty(name="Name", default="PRIMAS figure")
    frames: IntProperty(name="Frames", default=1000, min=1, description="0 = rest pose only")
    rate: FloatProperty(name="Rate", default=100.0, min=1.0, description="Frames per second")
    seed: IntProperty(name="Seed", default=0, min=0)
    animate: BoolProperty(name="Walk", default=True, description="Bake the procedural walk")
    with_markers: BoolProperty(
        name="Markers", default=False,
        description="Also build the marker set's trajectories as animated empties",
    )

    def execute(self, context):
        try:
            figure = load_figure()
            motion = walk(figure, frames=self.frames, rate=self.rate, seed=self.seed)
        except core.PrimasError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        obj = build_figure_armature(context, figure, self.name)
        obj["primas_figure"] = figure.name
        if not self.animate:
            self.report({"INFO"}, f"built {obj.name!r}: {len(figure)} bones in the rest pose")
            return {"FINISHED"}
        frames = 1 + np.arange(motion.frames)
        skeleton = Skeleton.from_figure(figure)
        root = skeleton.rest[0]
        location = (motion.root_translation - root[:3, 3]) @ root[:3, :3]
        valid = np.ones((motion.frames, len(figure)), dtype=bool)
        bake.bake_pose(obj, figure.names, frames, _wxyz(motion.rotations), valid, location,
                       action_name=f"{self.name} walk")
        scene = context.scene
        set_scene_rate(scene, self.rate)
        scene.frame_start, scene.frame_end = 1, motion.frames
        note = ""
        if self.with_markers:
            markerset = load_markerset()
            take = Take(xyz=markers_world(markerset, figure, motion.transforms),
                        labels=markerset.names, rate=self.rate,
                        metadata={"up_axis": "+Z", "source_file": "built-in figure"})
            collection = build_take(context, take, name=f"{self.name} markers")
            note = f" and {len(collection.objects)} markers in {collection.name!r}"
        self.report({"INFO"}, f"built {obj.name!r}: {len(figure)} bones walking for "
                              f"{motion.frames} frames{note}")
        return {"FINISHED"}


def _armature(context, name):
    obj = bpy.data.objects.get(name) if name else context.active_object
    if obj is None or obj.type != "ARMATURE":
        raise core.InputError(f"no armature {name!r}; pick an armature object" if name else
                              "the active object is not an armature; select one")
    return obj


def _markers(name):
    collection = bpy.data.collections.get(name)
    if collection is None or "primas_frames" not in collection:
        raise core.InputError(f"no imported marker collection {name!r}; import markers first "
                              "(PRIMAS > Import Markers)")
    return collection


def _mapping_path(context, value):
    if value:
        return bpy.path.abspath(value)
    props = getattr(context.scene, "primas_rig", None)
    return bpy.path.abspath(props.mapping_path) if props and props.mapping_path else "primas_body"


class PRIMAS_OT_solve_markers(bpy.types.Operator):
    """Solve the bones from the markers (calibrated on a static frame) and bake the keys"""

    bl_idname = "primas.solve_markers"
    bl_label = "Solve and Bake"
    bl_options = {"REGISTER", "UNDO"}

    armature: StringProperty(name="Armature", description="Armature object (default: active)")
    markers: StringProperty(name="Markers", description="Collection of imported markers")
    mapping: StringProperty(
        name="Mapping", description="Mapping file, or a ready one: primas_body, plugin_gait",
        default="",
    )
    static_frame: IntProperty(
        name="Static Frame", default=-1,
        description="Frame on which the armature's pose matches the markers (-1: current)",
    )
    static_markers: StringProperty(
        name="Static Trial",
        description="Collection of a separate static trial to calibrate on (empty: the take)",
    )

    def execute(self, context):
        scene = context.scene
        try:
            obj = _armature(context, self.armature)
            collection = _markers(self.markers)
            mapping = load_mapping(_mapping_path(context, self.mapping))
            skeleton = armature_skeleton(obj)
            frames, labels, xyz = collection_positions(collection)
            check_mapping(mapping, bones=skeleton.names, parents=skeleton.parent_names,
                          labels=labels)
            static = scene.frame_current if self.static_frame < 0 else self.static_frame
            trial = _markers(self.static_markers) if self.static_markers else collection
            static_frames, static_labels, static_xyz = collection_positions(trial)
            row = int(np.argmin(np.abs(static_frames - static)))
            if abs(static_frames[row] - static) > 0.5:
                raise core.InputError(
                    f"the static frame {static} is outside {trial.name!r} (frames "
                    f"{static_frames[0]:g}–{static_frames[-1]:g})")
            column = {label: k for k, label in enumerate(static_labels)}
            static_row = np.array([static_xyz[row, column[label]] if label in column
                                   else np.full(3, np.nan) for label in labels])
            inverse = np.linalg.inv(np.array(obj.matrix_world))
            local = xyz @ inverse[:3, :3].T + inverse[:3, 3]  # armature space
            current = scene.frame_current
            scene.frame_set(int(round(static_frames[row])))
            static_pose = pose_matrices(obj, skeleton.names)
            scene.frame_set(current)
            cal = calibrate(mapping, skeleton, labels, static_row @ inverse[:3, :3].T
                            + inverse[:3, 3], static_transforms=static_pose)
            solution = solve(cal, local)
        except core.PrimasError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        valid = np.isfinite(solution.rotations).all(axis=2)
        bake.bake_pose(obj, skeleton.names, frames, _wxyz(solution.rotations), valid,
                       solution.root_location, action_name=f"{obj.name} {mapping.name}")
        missing = int((~valid).sum())
        self.report({"INFO"}, f"solved {len(skeleton.names)} bones of {obj.name!r} over "
                              f"{len(frames)} frames with {mapping.name!r}"
                              + (f"; {missing} bone-frames unsolved (gaps)" if missing else ""))
        return {"FINISHED"}


class PRIMAS_OT_preview_markers(bpy.types.Operator):
    """Drive the armature live from the markers with constraints (calibrated on the current
    frame, where the armature's pose must match the markers)"""

    bl_idname = "primas.preview_markers"
    bl_label = "Live Preview"
    bl_options = {"REGISTER", "UNDO"}

    armature: StringProperty(name="Armature")
    markers: StringProperty(name="Markers")
    mapping: StringProperty(name="Mapping", default="")

    def execute(self, context):
        try:
            obj = _armature(context, self.armature)
            collection = _markers(self.markers)
            mapping = load_mapping(_mapping_path(context, self.mapping))
            skeleton = armature_skeleton(obj)
            empties = {o["primas_label"]: o for o in collection.objects if "primas_label" in o}
            check_mapping(mapping, bones=skeleton.names, parents=skeleton.parent_names,
                          labels=list(empties))
        except core.PrimasError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        _clear_preview(obj)
        context.view_layer.update()
        pose = np.array(obj.matrix_world) @ pose_matrices(obj, skeleton.names)
        helpers = bpy.data.collections.new(f"{PREVIEW} {obj.name}")
        context.scene.collection.children.link(helpers)
        driven, targets = [], {}
        for s, name in enumerate(skeleton.names):
            entry = mapping.get(name)
            if not entry.markers:
                continue  # fixed bones follow their parents; interpolated ones below
            parent = skeleton.names[skeleton.parents[s]] if skeleton.parents[s] >= 0 else None
            markers = [empties[m] for m in entry.all_markers()]
            frame = _preview_frame(helpers, obj, skeleton, s, entry, markers, parent)
            if frame is None:
                continue
            context.view_layer.update()
            offset = _helper(helpers, f"{name} bone", parent=frame)
            offset.matrix_basis = _matrix(np.linalg.inv(np.array(frame.matrix_world)) @ pose[s])
            con = obj.pose.bones[name].constraints.new("COPY_TRANSFORMS")
            con.name, con.target = PREVIEW, offset
            driven.append(name)
            targets[name] = offset
        for entry in mapping.bones:
            if entry.solve == "interpolate" and entry.between[1] in targets:
                _interpolate_preview(obj, skeleton, entry, targets[entry.between[1]])
                driven.append(entry.bone)
        context.view_layer.update()
        self.report({"INFO"}, f"previewing {obj.name!r}: {len(driven)} bones follow the markers "
                              "(bones without markers follow their parents)")
        return {"FINISHED"}


def _matrix(array):
    from mathutils import Matrix

    return Matrix([list(row) for row in array])


def _helper(helpers, name, *, parent=None):
    obj = bpy.data.objects.new(f"{PREVIEW} {name}", None)
    obj.empty_display_size = 0.05
    helpers.objects.link(obj)
    if parent is not None:
        obj.parent = parent
    return obj


def _constrain(obj, kind, target, **settings):
    con = obj.constraints.new(kind)
    con.name, con.target = PREVIEW, target
    for key, value in settings.items():
        setattr(con, key, value)
    return con


def _preview_frame(helpers, armature, skeleton, s, entry, markers, parent):
    """An empty whose frame the markers carry: Copy Location + Damped Track + Locked Track on
    three points (rigid bones: the three spanning the largest triangle), or for a one-marker
    bone the bone's unrotated place under its parent, aimed (aim) or hinged (hinge)."""
    name = skeleton.names[s]
    if entry.solve == "rigid" or (entry.solve == "aim" and len(entry.markers) == 2):
        if entry.solve == "rigid":
            points = np.array([np.array(m.matrix_world.translation) for m in markers])
            triples = [(i, j, k) for i in range(len(points)) for j in range(i + 1, len(points))
                       for k in range(j + 1, len(points))]
            area = [np.linalg.norm(np.cross(points[j] - points[i], points[k] - points[i]))
                    for i, j, k in triples]
            markers = [markers[i] for i in triples[int(np.argmax(area))]]
        frame = _helper(helpers, f"{name} markers")
        _constrain(frame, "COPY_LOCATION", markers[0])
        _constrain(frame, "DAMPED_TRACK", markers[1], track_axis="TRACK_Y")
        _constrain(frame, "LOCKED_TRACK", markers[2], lock_axis="LOCK_Y", track_axis="TRACK_X")
        return frame
    if parent is None:
        return None
    base = _helper(helpers, f"{name} parent")
    _constrain(base, "COPY_TRANSFORMS", armature, subtarget=parent)
    frame = _helper(helpers, f"{name} joint", parent=base)
    frame.matrix_basis = _matrix(skeleton.offsets()[s])
    if entry.solve == "aim":
        _constrain(frame, "DAMPED_TRACK", markers[0], track_axis="TRACK_Y")
        _constrain(frame, "LOCKED_TRACK", markers[1], lock_axis="LOCK_Y", track_axis="TRACK_X")
    else:  # hinge: turn about the axis so that a perpendicular axis faces the marker
        track = "Y" if entry.axis != "Y" else "Z"
        _constrain(frame, "LOCKED_TRACK", markers[0], lock_axis=f"LOCK_{entry.axis}",
                   track_axis=f"TRACK_{track}")
    return frame


def _interpolate_preview(armature, skeleton, entry, target):
    """Bone ``i`` (1-based) of an interpolated chain of ``n`` bones below ``between[0]`` turns
    toward ``between[1]``'s target with influence ``1 / (n + 2 - i)``: for rest frames that
    agree along the chain that slerp is exactly ``G_parent @ A``."""
    first, node = skeleton.names.index(entry.between[0]), skeleton.names.index(entry.between[1])
    chain = []
    while skeleton.parents[node] != first:
        node = skeleton.parents[node]
        chain.append(skeleton.names[node])
    chain.reverse()
    i = chain.index(entry.bone) + 1
    con = armature.pose.bones[entry.bone].constraints.new("COPY_ROTATION")
    con.name, con.target, con.influence = PREVIEW, target, 1.0 / (len(chain) + 2 - i)


def _clear_preview(armature):
    for pose_bone in armature.pose.bones:
        for con in [c for c in pose_bone.constraints if c.name.startswith(PREVIEW)]:
            pose_bone.constraints.remove(con)
    helpers = bpy.data.collections.get(f"{PREVIEW} {armature.name}")
    if helpers is not None:
        for obj in list(helpers.objects):
            bpy.data.objects.remove(obj)
        bpy.data.collections.remove(helpers)


class PRIMAS_OT_clear_preview(bpy.types.Operator):
    """Remove the live preview's constraints and helper empties"""

    bl_idname = "primas.clear_preview"
    bl_label = "Clear Preview"
    bl_options = {"REGISTER", "UNDO"}

    armature: StringProperty(name="Armature")

    def execute(self, context):
        try:
            obj = _armature(context, self.armature)
        except core.PrimasError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        _clear_preview(obj)
        return {"FINISHED"}


class PRIMAS_OT_export_markers(bpy.types.Operator, ExportHelper):
    """Export an imported marker collection as C3D, TRC or points CSV"""

    bl_idname = "primas.export_markers"
    bl_label = "Export Markers"

    filename_ext = ".c3d"
    filter_glob: StringProperty(default="*.c3d;*.trc;*.csv", options={"HIDDEN"})
    markers: StringProperty(name="Markers", description="Collection of imported markers")

    def execute(self, context):
        try:
            take = collection_take(_markers(self.markers), axes="blender")
            write_markers(self.filepath, take)
        except (core.PrimasError, OSError) as exc:
            self.report({"ERROR"}, f"cannot export {Path(self.filepath).name}: {exc}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"wrote {take.n_markers} markers × {take.n_frames} frames to "
                              f"{Path(self.filepath).name}")
        return {"FINISHED"}


class PRIMAS_OT_export_animation(bpy.types.Operator, ExportHelper):
    """Export a baked armature with Blender's own BVH or FBX exporter"""

    bl_idname = "primas.export_animation"
    bl_label = "Export Animation"

    filename_ext = ".bvh"
    filter_glob: StringProperty(default="*.bvh;*.fbx", options={"HIDDEN"})
    armature: StringProperty(name="Armature")
    format: EnumProperty(name="Format", items=[("AUTO", "By Extension", ""),
                                               ("BVH", "BVH", ""), ("FBX", "FBX", "")])

    def execute(self, context):
        try:
            obj = _armature(context, self.armature)
        except core.PrimasError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        kind = self.format if self.format != "AUTO" else Path(self.filepath).suffix[1:].upper()
        if kind not in ("BVH", "FBX"):
            self.report({"ERROR"}, f"cannot export {Path(self.filepath).name}: use .bvh or .fbx")
            return {"CANCELLED"}
        scene = context.scene
        action = obj.animation_data.action if obj.animation_data else None
        start, end = (map(int, action.frame_range) if action else
                      (scene.frame_start, scene.frame_end))
        for other in context.view_layer.objects:
            other.select_set(other == obj)
        context.view_layer.objects.active = obj
        with context.temp_override(active_object=obj, object=obj, selected_objects=[obj]):
            if kind == "BVH":
                result = bpy.ops.export_anim.bvh(filepath=self.filepath, frame_start=start,
                                                 frame_end=end, rotate_mode="NATIVE")
            else:
                result = bpy.ops.export_scene.fbx(filepath=self.filepath, use_selection=True,
                                                  object_types={"ARMATURE"}, bake_anim=True,
                                                  add_leaf_bones=False)
        if result != {"FINISHED"}:
            self.report({"ERROR"}, f"Blender's {kind} exporter returned {result}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"wrote {obj.name!r} frames {start}–{end} to "
                              f"{Path(self.filepath).name}")
        return {"FINISHED"}


CLASSES = (
    PRIMAS_OT_build_figure,
    PRIMAS_OT_solve_markers,
    PRIMAS_OT_preview_markers,
    PRIMAS_OT_clear_preview,
    PRIMAS_OT_export_markers,
    PRIMAS_OT_export_animation,
)
