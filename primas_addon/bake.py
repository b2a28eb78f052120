"""Bulk keyframing through Blender's layered (slotted) actions, shared by Blender 4.5 and 5.x.

Keys are written per F-curve with ``keyframe_points.add(n)`` and ``foreach_set`` ("co" and
"interpolation"), never one ``keyframe_insert`` per frame. Only API present in both 4.5 and
5.0 is used: ``action.layers.new`` / ``strips.new(type="KEYFRAME")`` /
``strip.channelbag(slot, ensure=True)``, ``channelbag.fcurves.new(data_path, index=i)`` and
``channelbag.groups.new(name)`` (4.5 has no ``group_name=``), ``animation_data.action_slot``.
"""

import bpy
import numpy as np

_INTERPOLATION = {
    item.identifier: item.value
    for item in bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items
}


def new_action(name: str):
    """A new action with one layer holding one keyframe strip."""
    action = bpy.data.actions.new(name)
    action.layers.new("Layer").strips.new(type="KEYFRAME")
    return action


def assign_action(id_data, action, slot_name: str | None = None):
    """Give ``id_data`` (an object) its own slot of ``action``; return that slot's channelbag."""
    slot = action.slots.new(id_type=id_data.id_type, name=slot_name or id_data.name)
    anim = id_data.animation_data or id_data.animation_data_create()
    anim.action = action
    anim.action_slot = slot
    return action.layers[0].strips[0].channelbag(slot, ensure=True)


def channelbag_of(id_data):
    """The channelbag animating ``id_data`` (None when it has no layered action)."""
    anim = id_data.animation_data
    if anim is None or anim.action is None or anim.action_slot is None:
        return None
    action = anim.action
    if not action.layers or not action.layers[0].strips:
        return None
    return action.layers[0].strips[0].channelbag(anim.action_slot)


def add_fcurve(channelbag, data_path: str, index: int, frames, values, *,
               interpolation: str = "LINEAR", group=None):
    """One F-curve with a key at every ``(frame, value)``, written in bulk.

    Parameters
    ----------
    channelbag : bpy.types.ActionChannelbag
    data_path : str
    index : int
        Array index (e.g. 0, 1, 2 for x, y, z).
    frames, values : (N,) array_like
        Frames in increasing order and the values there.
    interpolation : str
        Blender's keyframe interpolation for every key ("LINEAR", "CONSTANT", "BEZIER", ...).
    group : bpy.types.ActionGroup, optional
    """
    fcurve = channelbag.fcurves.new(data_path, index=index)
    if group is not None:
        fcurve.group = group
    frames = np.asarray(frames, dtype=np.float32)
    count = len(frames)
    if count:
        co = np.empty((count, 2), dtype=np.float32)
        co[:, 0], co[:, 1] = frames, values
        points = fcurve.keyframe_points
        points.add(count)
        points.foreach_set("co", co.ravel())
        points.foreach_set("interpolation",
                           np.full(count, _INTERPOLATION[interpolation], dtype=np.int32))
        fcurve.update()
    return fcurve


def read_fcurve(fcurve):
    """``(frames, values)`` of an F-curve's keys, as (N,) float64 arrays."""
    co = np.empty(2 * len(fcurve.keyframe_points), dtype=np.float32)
    fcurve.keyframe_points.foreach_get("co", co)
    co = co.reshape(-1, 2).astype(np.float64)
    return co[:, 0], co[:, 1]


def add_vector(channelbag, data_path: str, frames, values, *, group=None,
               interpolation: str = "LINEAR"):
    """F-curves ``data_path[0..C-1]`` from ``values`` (N, C)."""
    values = np.asarray(values)
    return [add_fcurve(channelbag, data_path, i, frames, values[:, i], group=group,
                       interpolation=interpolation) for i in range(values.shape[1])]


def animated_empty(name: str, collection, action, frames, locations, valid, *,
                   display: str, size: float, created: list):
    """An empty named ``name`` in ``collection``, its location keyed from ``action``'s
    slot ``name`` at the ``valid`` samples of ``locations`` (N, 3) (placed at the first
    one), appended to ``created`` as soon as it exists. Returns the object and its
    channelbag."""
    obj = bpy.data.objects.new(name, None)
    created.append(obj)
    obj.empty_display_type = display
    obj.empty_display_size = size
    collection.objects.link(obj)
    bag = assign_action(obj, action, name)
    valid = np.asarray(valid, dtype=bool)
    if valid.any():
        obj.location = locations[np.argmax(valid)]
        add_vector(bag, "location", np.asarray(frames)[valid], locations[valid])
    return obj, bag


def add_visibility(channelbag, frames, valid, *, group=None):
    """Hide-while-missing: ``hide_viewport`` and ``hide_render`` keyed (CONSTANT) where the
    validity changes, so a gap between two samples is never shown as an interpolated path.

    Parameters
    ----------
    frames : (N,) array_like
        The frame of every sample.
    valid : (N,) bool
    """
    valid = np.asarray(valid, dtype=bool)
    if not len(valid):
        return
    change = np.flatnonzero(np.concatenate([[True], valid[1:] != valid[:-1]]))
    hidden = (~valid[change]).astype(np.float32)
    for path in ("hide_viewport", "hide_render"):
        add_fcurve(channelbag, path, 0, np.asarray(frames)[change], hidden,
                   interpolation="CONSTANT", group=group)


def bake_pose(armature, names, frames, rotations_wxyz, valid, root_location=None, *,
              action_name: str | None = None):
    """Pose-bone ``rotation_quaternion`` keys for every bone (and the root's ``location``).

    Parameters
    ----------
    armature : bpy.types.Object
        An armature object; its pose bones are switched to quaternion rotation.
    names : sequence of str, length S
        Bones to key.
    frames : (F,) array_like
    rotations_wxyz : (F, S, 4) array_like
        Blender-order quaternions ``(w, x, y, z)``.
    valid : (F, S) bool
        Frames keyed per bone (a bone's rotation is left unkeyed where False).
    root_location : (F, 3) array_like, optional
        The first bone's pose location; keyed where ``valid[:, 0]``.

    Returns
    -------
    bpy.types.Action
        A new action assigned to the armature (replacing its previous action). The keyed
        bones' unkeyed channels are reset (location of all but the first bone to 0, scale
        to 1), so a previous action's values do not linger.
    """
    frames = np.asarray(frames, dtype=np.float64)
    rotations_wxyz = np.asarray(rotations_wxyz, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    action = new_action(action_name or f"{armature.name} solve")
    bag = assign_action(armature, action)
    for s, name in enumerate(names):
        pose_bone = armature.pose.bones[name]
        pose_bone.rotation_mode = "QUATERNION"
        pose_bone.scale = (1.0, 1.0, 1.0)
        if s > 0 or root_location is None:
            pose_bone.location = (0.0, 0.0, 0.0)
        group = bag.groups.new(name)
        keep = valid[:, s]
        path = f'pose.bones["{bpy.utils.escape_identifier(name)}"]'
        add_vector(bag, f"{path}.rotation_quaternion", frames[keep], rotations_wxyz[keep, s],
                   group=group)
        if s == 0 and root_location is not None:
            add_vector(bag, f"{path}.location", frames[keep],
                       np.asarray(root_location)[keep], group=group)
    return action


def bake_solution(armature, names, frames, solution, *, action_name: str | None = None):
    """:func:`bake_pose` of a :class:`core.rig.Solution`: every bone keyed where it is posed
    (``solution.posed``), the first bone's location too; returns the new action."""
    return bake_pose(armature, names, frames, np.roll(solution.rotations, 1, axis=-1),
                     solution.posed, solution.root_location, action_name=action_name)
