"""The live preview: an armature driven by its markers through constraints.

What drives which bone is the core's :func:`core.rig.drive.preview_plan`; this module builds
it: helper empties (in the collection ``"PRIMAS preview <armature>"``) carried by the markers
with Copy Location, Damped Track and Locked Track, and on each driven bone a Copy Transforms
of its helper (or, in an interpolated chain, a Copy Rotation of the chain's far end).
"""

import bpy
import numpy as np

from .armature import pose_matrices

PREVIEW = "PRIMAS preview"
"""Name of every constraint (and prefix of every helper empty) the preview adds."""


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


def _frame(helpers, armature, skeleton, item, empties):
    """An empty whose frame the markers carry: Copy Location + Damped Track + Locked Track on
    three markers, or for a one-marker bone the bone's unrotated place under its parent,
    aimed (aim) or hinged (hinge)."""
    markers = [empties[m] for m in item.markers]
    if item.kind == "markers":
        frame = _helper(helpers, f"{item.bone} markers")
        _constrain(frame, "COPY_LOCATION", markers[0])
        _constrain(frame, "DAMPED_TRACK", markers[1], track_axis="TRACK_Y")
        _constrain(frame, "LOCKED_TRACK", markers[2], lock_axis="LOCK_Y", track_axis="TRACK_X")
        return frame
    base = _helper(helpers, f"{item.bone} parent")
    _constrain(base, "COPY_TRANSFORMS", armature, subtarget=item.parent)
    frame = _helper(helpers, f"{item.bone} joint", parent=base)
    frame.matrix_basis = _matrix(skeleton.offsets()[skeleton.names.index(item.bone)])
    if item.kind == "aim":
        _constrain(frame, "DAMPED_TRACK", markers[0], track_axis="TRACK_Y")
        _constrain(frame, "LOCKED_TRACK", markers[1], lock_axis="LOCK_Y", track_axis="TRACK_X")
    else:  # hinge: turn about the axis so that a perpendicular axis faces the marker
        track = "Y" if item.axis != "Y" else "Z"
        _constrain(frame, "LOCKED_TRACK", markers[0], lock_axis=f"LOCK_{item.axis}",
                   track_axis=f"TRACK_{track}")
    return frame


def build_preview(context, armature, skeleton, plan, empties) -> int:
    """Drive ``armature`` by the constraints of ``plan`` (calibrated on the current frame,
    where its pose must match the markers); a previous preview is removed first.

    Parameters
    ----------
    armature : bpy.types.Object
    skeleton : core.rig.Skeleton
        The armature's (:func:`primas_addon.armature.armature_skeleton`).
    plan : list of core.rig.drive.PreviewBone
    empties : dict
        Marker label → its empty.

    Returns
    -------
    int
        The number of bones driven.
    """
    clear_preview(armature)
    context.view_layer.update()
    pose = np.array(armature.matrix_world) @ pose_matrices(armature, skeleton.names)
    helpers = bpy.data.collections.new(f"{PREVIEW} {armature.name}")
    context.scene.collection.children.link(helpers)
    targets = {}
    for item in plan:
        constraints = armature.pose.bones[item.bone].constraints
        if item.kind == "follow":
            con = constraints.new("COPY_ROTATION")
            con.name, con.target, con.influence = PREVIEW, targets[item.target], item.influence
            continue
        frame = _frame(helpers, armature, skeleton, item, empties)
        context.view_layer.update()
        offset = _helper(helpers, f"{item.bone} bone", parent=frame)
        s = skeleton.names.index(item.bone)
        offset.matrix_basis = _matrix(np.linalg.inv(np.array(frame.matrix_world)) @ pose[s])
        con = constraints.new("COPY_TRANSFORMS")
        con.name, con.target = PREVIEW, offset
        targets[item.bone] = offset
    context.view_layer.update()
    return len(plan)


def clear_preview(armature) -> None:
    """Remove the preview's constraints from ``armature`` and its helper empties."""
    for pose_bone in armature.pose.bones:
        for con in [c for c in pose_bone.constraints if c.name.startswith(PREVIEW)]:
            pose_bone.constraints.remove(con)
    helpers = bpy.data.collections.get(f"{PREVIEW} {armature.name}")
    if helpers is not None:
        for obj in list(helpers.objects):
            bpy.data.objects.remove(obj)
        bpy.data.collections.remove(helpers)
