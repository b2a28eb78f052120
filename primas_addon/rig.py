"""Rig operators: the built-in figure as an armature, markers solved and baked onto any
armature, a constraint-driven preview, and exports (C3D/TRC of markers, BVH/FBX of a rig).

The operators gather their settings, call the core (:mod:`core.rig`) and the helpers below
(which build the Blender data) and report; the preview's constraints are
:mod:`primas_addon.rig_preview`'s, the armatures' skeletons and poses
:mod:`primas_addon.armature`'s.
"""

from pathlib import Path

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

from .. import core
from ..core.formats.markers3d import write_markers
from ..core.rig import load_mapping
from ..core.rig.drive import performance_take, preview_plan, solve_take, static_sample
from ..core.rig.figure import blender_pose, load_figure
from ..core.rig.markerset import load_markerset
from ..core.synth.gait import walk
from . import bake
from .armature import armature_skeleton, build_figure_armature, pose_at, pose_matrices
from .importer import build_take, collection_positions, collection_take, set_scene_rate
from .rig_preview import PREVIEW, build_preview, clear_preview

__all__ = [
    "PREVIEW",
    "armature_skeleton",
    "pose_matrices",
    "build_figure_armature",
    "build_figure",
    "marker_empties",
    "solve_and_bake",
    "export_kind",
    "export_animation",
    "CLASSES",
]


# --- the helpers: Blender data in, Blender data out --------------------------------------------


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


def marker_empties(collection) -> dict:
    """Label → empty of every marker of an imported collection."""
    return {o["primas_label"]: o for o in collection.objects if "primas_label" in o}


def _mapping_path(context, value):
    if value:
        return bpy.path.abspath(value)
    props = getattr(context.scene, "primas_rig", None)
    return bpy.path.abspath(props.mapping_path) if props and props.mapping_path else "primas_body"


def build_figure(context, figure, name: str, *, motion=None, markers=None):
    """The figure as an armature, with ``motion`` baked (the scene's rate and frame range set
    to it) and the take ``markers`` as animated empties.

    Returns
    -------
    obj : bpy.types.Object
    collection : bpy.types.Collection or None
        The markers' collection (None without ``markers``).
    """
    obj = build_figure_armature(context, figure, name)
    obj["primas_figure"] = figure.name
    if motion is None:
        return obj, None
    location, quaternions = blender_pose(figure, motion)
    bake.bake_pose(obj, figure.names, 1 + np.arange(motion.frames), quaternions,
                   np.ones((motion.frames, len(figure)), dtype=bool), location,
                   action_name=f"{name} walk")
    scene = context.scene
    set_scene_rate(scene, motion.rate)
    scene.frame_start, scene.frame_end = 1, motion.frames
    if markers is None:
        return obj, None
    return obj, build_take(context, markers, name=f"{name} markers")


def solve_and_bake(context, armature, collection, mapping, *, static_frame: int = -1,
                   static_markers: str = ""):
    """Solve the armature's bones from an imported marker collection and bake the keys.

    Calibrated on ``static_frame`` (-1: the current frame) of the collection
    ``static_markers`` (empty: ``collection``), where the armature's pose must match the
    markers (:func:`core.rig.drive.solve_take`). Nothing changes when it raises.

    Returns
    -------
    core.rig.Solution
    """
    skeleton = armature_skeleton(armature)
    frames, labels, xyz = collection_positions(collection)
    skeleton.check(mapping, labels=labels)
    static = context.scene.frame_current if static_frame < 0 else static_frame
    trial = _markers(static_markers) if static_markers else collection
    found, static_xyz = static_sample(*collection_positions(trial), static, want=labels,
                                      name=trial.name)
    solution = solve_take(mapping, skeleton, labels, xyz, static_xyz,
                          static_transforms=pose_at(context.scene, armature, skeleton.names, found),
                          matrix_world=np.array(armature.matrix_world))
    bake.bake_solution(armature, skeleton.names, frames, solution,
                       action_name=f"{armature.name} {mapping.name}")
    return solution


def export_kind(kind: str, filepath) -> str:
    """``"BVH"`` or ``"FBX"``: ``kind``, or for ``"AUTO"`` the file's extension."""
    kind = kind if kind != "AUTO" else Path(filepath).suffix[1:].upper()
    if kind not in ("BVH", "FBX"):
        raise core.InputError(f"cannot export {Path(filepath).name}: use .bvh or .fbx")
    return kind


def export_animation(context, armature, filepath, kind: str) -> tuple[int, int]:
    """Export ``armature`` with Blender's BVH or FBX exporter; returns the frames written
    (its action's frame range, else the scene's)."""
    scene = context.scene
    action = armature.animation_data.action if armature.animation_data else None
    start, end = (map(int, action.frame_range) if action else
                  (scene.frame_start, scene.frame_end))
    for other in context.view_layer.objects:
        other.select_set(other == armature)
    context.view_layer.objects.active = armature
    with context.temp_override(active_object=armature, object=armature,
                               selected_objects=[armature]):
        if kind == "BVH":
            result = bpy.ops.export_anim.bvh(filepath=str(filepath), frame_start=start,
                                             frame_end=end, rotate_mode="NATIVE")
        else:
            result = bpy.ops.export_scene.fbx(filepath=str(filepath), use_selection=True,
                                              object_types={"ARMATURE"}, bake_anim=True,
                                              add_leaf_bones=False)
    if result != {"FINISHED"}:
        raise core.PrimasError(f"Blender's {kind} exporter returned {result}")
    return start, end


# --- the operators -----------------------------------------------------------------------------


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
            motion = (walk(figure, frames=self.frames, rate=self.rate, seed=self.seed)
                      if self.animate else None)
            take = (performance_take(figure, motion, load_markerset())
                    if motion is not None and self.with_markers else None)
        except core.PrimasError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        obj, markers = build_figure(context, figure, self.name, motion=motion, markers=take)
        what = f"walking for {motion.frames} frames" if motion is not None else "in the rest pose"
        note = "" if markers is None else f" and {len(markers.objects)} markers in {markers.name!r}"
        self.report({"INFO"}, f"built {obj.name!r}: {len(figure)} bones {what}{note}")
        return {"FINISHED"}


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
        try:
            obj, collection = _armature(context, self.armature), _markers(self.markers)
            mapping = load_mapping(_mapping_path(context, self.mapping))
            solution = solve_and_bake(context, obj, collection, mapping,
                                      static_frame=self.static_frame,
                                      static_markers=self.static_markers)
        except (core.PrimasError, OSError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        frames, bones = solution.posed.shape
        missing = int((~solution.posed).sum())
        self.report({"INFO"}, f"solved {bones} bones of {obj.name!r} over {frames} frames with "
                              f"{mapping.name!r}"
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
            obj, empties = _armature(context, self.armature), marker_empties(_markers(self.markers))
            mapping = load_mapping(_mapping_path(context, self.mapping))
            skeleton = armature_skeleton(obj)
            positions = {k: np.array(o.matrix_world.translation) for k, o in empties.items()}
            plan = preview_plan(mapping, skeleton, positions)
        except (core.PrimasError, OSError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        driven = build_preview(context, obj, skeleton, plan, empties)
        self.report({"INFO"}, f"previewing {obj.name!r}: {driven} bones follow the markers "
                              "(bones without markers follow their parents)")
        return {"FINISHED"}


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
        clear_preview(obj)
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
            start, end = export_animation(context, obj, self.filepath,
                                          export_kind(self.format, self.filepath))
        except core.PrimasError as exc:
            self.report({"ERROR"}, str(exc))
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
