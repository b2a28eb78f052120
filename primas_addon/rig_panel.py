"""The Rig panel: a list assigning markers to the bones of any armature, saved as a mapping
file (:mod:`core.rig.mapping`), and the buttons of the rig path (build, import, solve, preview,
export)."""

import re

import bpy
from bpy.props import (
    CollectionProperty,
    EnumProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from .. import core
from ..core.rig import BoneMapping, Mapping, load_mapping, save_mapping
from ..core.rig.modes import AXES, SOLVE_MODES, enum_items
from .armature import armature_skeleton
from .rig import marker_empties

_SOLVE_ITEMS = enum_items()


def _names(text: str) -> tuple[str, ...]:
    return tuple(n for n in re.split(r"[,\s]+", text.strip()) if n)


class PRIMAS_PG_bone_mapping(bpy.types.PropertyGroup):
    """One row of the mapping: a bone and the markers that drive it"""

    bone: StringProperty(name="Bone")
    solve: EnumProperty(name="Solve", items=_SOLVE_ITEMS, default="fixed")
    markers: StringProperty(name="Markers", description="Marker labels, comma separated")
    roll: StringProperty(name="Roll", description="Aim only: the neighbour marker")
    axis: EnumProperty(name="Axis", items=[(a, a, f"Local {a}") for a in AXES], default=AXES[0])
    between: StringProperty(name="Between", description="Interpolate only: ancestor, "
                                                         "descendant")

    def to_entry(self) -> BoneMapping:
        needs = SOLVE_MODES[self.solve].needs
        return BoneMapping(self.bone, self.solve, _names(self.markers),
                           self.roll.strip() or None if "roll" in needs else None,
                           self.axis if "axis" in needs else None,
                           _names(self.between) if "between" in needs else ())

    def from_entry(self, entry: BoneMapping) -> None:
        self.bone, self.solve = entry.bone, entry.solve
        self.markers = ", ".join(entry.markers)
        self.roll = entry.roll or ""
        self.axis = entry.axis or "X"
        self.between = ", ".join(entry.between)


def _is_armature(_self, obj):
    return obj.type == "ARMATURE"


class PRIMAS_PG_rig(bpy.types.PropertyGroup):
    """The Rig panel's settings (``scene.primas_rig``)"""

    armature: PointerProperty(name="Armature", type=bpy.types.Object, poll=_is_armature)
    markers: PointerProperty(name="Markers", type=bpy.types.Collection,
                             description="Collection of imported markers")
    static_trial: PointerProperty(name="Static Trial", type=bpy.types.Collection,
                                  description="Separate static trial to calibrate on "
                                              "(empty: the markers' own take)")
    static_frame: IntProperty(name="Static Frame", default=-1,
                              description="Frame where the armature's pose matches the "
                                          "markers (-1: the current frame)")
    mapping_path: StringProperty(name="Mapping File", subtype="FILE_PATH",
                                 description="Empty: the built-in primas_body mapping")
    mapping_name: StringProperty(name="Name", default="my_rig")
    bones: CollectionProperty(type=PRIMAS_PG_bone_mapping)
    active: IntProperty(name="Active Bone", default=0)

    @classmethod
    def register(cls):
        bpy.types.Scene.primas_rig = PointerProperty(type=cls)

    @classmethod
    def unregister(cls):
        del bpy.types.Scene.primas_rig

    def to_mapping(self) -> Mapping:
        """The rows as a :class:`core.rig.Mapping` (rows left ``fixed`` without markers are
        omitted: unnamed bones are fixed anyway)."""
        entries = [row.to_entry() for row in self.bones
                   if row.solve != "fixed" or row.markers.strip()]
        rig = self.armature.name if self.armature else ""
        return Mapping(self.mapping_name or "mapping", tuple(entries), rig)


class PRIMAS_UL_bones(bpy.types.UIList):
    """Bones with their solve mode and markers"""

    def draw_item(self, _context, layout, _data, item, _icon, _active, _propname):
        row = layout.row(align=True)
        row.label(text=item.bone, icon="BONE_DATA")
        row.prop(item, "solve", text="")
        row.prop(item, "markers", text="")


def _settings(context):
    return context.scene.primas_rig


class PRIMAS_OT_mapping_from_armature(bpy.types.Operator):
    """List every bone of the armature (keeping the rows already filled in)"""

    bl_idname = "primas.mapping_from_armature"
    bl_label = "List Bones"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        props = _settings(context)
        if props.armature is None:
            self.report({"ERROR"}, "pick an armature first")
            return {"CANCELLED"}
        have = {row.bone for row in props.bones}
        added = 0
        for name in armature_skeleton(props.armature).names:
            if name not in have:
                props.bones.add().bone = name
                added += 1
        self.report({"INFO"}, f"listed {added} new bone(s) of {props.armature.name!r}")
        return {"FINISHED"}


class PRIMAS_OT_assign_markers(bpy.types.Operator):
    """Assign the selected marker empties to the active bone's row"""

    bl_idname = "primas.assign_markers"
    bl_label = "Assign Selected Markers"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        props = _settings(context)
        if not 0 <= props.active < len(props.bones):
            self.report({"ERROR"}, "pick a bone in the list first")
            return {"CANCELLED"}
        labels = [o["primas_label"] for o in context.selected_objects if "primas_label" in o]
        if not labels:
            self.report({"ERROR"}, "select marker empties (imported markers) first")
            return {"CANCELLED"}
        row = props.bones[props.active]
        row.markers = ", ".join(dict.fromkeys(_names(row.markers) + tuple(labels)))
        if row.solve == "fixed":
            count = len(_names(row.markers))
            row.solve = "rigid" if count >= 3 else "hinge" if count == 1 else "aim"
        self.report({"INFO"}, f"{row.bone}: {row.markers}")
        return {"FINISHED"}


class PRIMAS_OT_load_mapping(bpy.types.Operator):
    """Fill the list from the mapping file (or the built-in primas_body mapping)"""

    bl_idname = "primas.load_mapping"
    bl_label = "Load Mapping"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        props = _settings(context)
        path = bpy.path.abspath(props.mapping_path) if props.mapping_path else "primas_body"
        try:
            mapping = load_mapping(path)
        except (core.PrimasError, OSError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        props.bones.clear()
        for entry in mapping.bones:
            props.bones.add().from_entry(entry)
        props.mapping_name = mapping.name
        self.report({"INFO"}, f"loaded {len(mapping.bones)} bones of {mapping.name!r}")
        return {"FINISHED"}


def check_against_rig(mapping, armature, markers=None) -> None:
    """Check ``mapping`` against an armature's bones and an imported marker collection's
    labels (:meth:`core.rig.Skeleton.check`); nothing to check without an armature."""
    if armature is None:
        return
    labels = None if markers is None else list(marker_empties(markers))
    armature_skeleton(armature).check(mapping, labels=labels)


class PRIMAS_OT_save_mapping(bpy.types.Operator):
    """Check the list against the armature and the markers, then save it as a mapping file"""

    bl_idname = "primas.save_mapping"
    bl_label = "Save Mapping"

    @classmethod
    def poll(cls, context):
        if not _settings(context).mapping_path:
            cls.poll_message_set("set the mapping file to save to")
            return False
        return True

    def execute(self, context):
        props = _settings(context)
        try:
            mapping = props.to_mapping()
            check_against_rig(mapping, props.armature, props.markers)
            save_mapping(bpy.path.abspath(props.mapping_path), mapping)
        except (core.PrimasError, OSError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"saved {len(mapping.bones)} bones to {props.mapping_path}")
        return {"FINISHED"}


class PRIMAS_PT_rig(bpy.types.Panel):
    bl_label = "Rig"
    bl_idname = "PRIMAS_PT_rig"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "PRIMAS"

    def draw(self, context):
        layout = self.layout
        props = _settings(context)
        col = layout.column(align=True)
        col.operator("primas.build_figure", icon="ARMATURE_DATA")
        col.operator("primas.import_markers", icon="IMPORT")
        layout.prop(props, "armature")
        layout.prop(props, "markers")
        row = layout.row(align=True)
        row.prop(props, "static_trial", text="Static")
        row.prop(props, "static_frame", text="Frame")
        layout.prop(props, "mapping_path")
        row = layout.row(align=True)
        row.operator("primas.load_mapping")
        row.operator("primas.mapping_from_armature")
        layout.template_list("PRIMAS_UL_bones", "", props, "bones", props, "active", rows=6)
        if 0 <= props.active < len(props.bones):
            item = props.bones[props.active]
            box = layout.box()
            box.prop(item, "solve")
            box.prop(item, "markers")
            for key in SOLVE_MODES[item.solve].needs:  # roll, axis or between
                box.prop(item, key)
            box.operator("primas.assign_markers")
        row = layout.row(align=True)
        row.prop(props, "mapping_name")
        row.operator("primas.save_mapping", icon="FILE_TICK")
        names = {"armature": props.armature.name if props.armature else "",
                 "markers": props.markers.name if props.markers else ""}
        col = layout.column(align=True)
        for op_name, icon in (("primas.solve_markers", "REC"),
                              ("primas.preview_markers", "PLAY")):
            op = col.operator(op_name, icon=icon)
            op.armature, op.markers = names["armature"], names["markers"]
            if op_name == "primas.solve_markers":
                op.static_frame = props.static_frame
                op.static_markers = props.static_trial.name if props.static_trial else ""
        col.operator("primas.clear_preview").armature = names["armature"]
        row = layout.row(align=True)
        row.operator("primas.export_markers").markers = names["markers"]
        row.operator("primas.export_animation").armature = names["armature"]


CLASSES = (
    PRIMAS_PG_bone_mapping,
    PRIMAS_PG_rig,
    PRIMAS_UL_bones,
    PRIMAS_OT_mapping_from_armature,
    PRIMAS_OT_assign_markers,
    PRIMAS_OT_load_mapping,
    PRIMAS_OT_save_mapping,
    PRIMAS_PT_rig,
)
