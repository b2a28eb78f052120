"""Armatures as the rig's core sees them: their skeleton, their pose, the built-in figure."""

import bpy
import numpy as np

from ..core.rig import Skeleton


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


def pose_at(scene, armature, names, frame: int) -> np.ndarray:
    """:func:`pose_matrices` at ``frame`` (the scene returns to its current frame)."""
    current = scene.frame_current
    scene.frame_set(int(frame))
    try:
        return pose_matrices(armature, names)
    finally:
        scene.frame_set(current)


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
