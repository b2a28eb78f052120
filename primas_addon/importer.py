"""Marker files (C3D, TRC, points CSV) into animated empties, one collection per take.

Conversions, recorded on the collection as custom properties so exports can undo them:
``primas_rotation`` (3×3, row-major) turns the file's up axis to Blender's +Z
(:func:`core.take.up_axis_rotation`), ``primas_scale`` turns metres into Blender units
(``1 / scene.unit_settings.scale_length``): ``location = scale * R @ xyz``. Frame ``i`` of the
take goes to scene frame ``primas_frame_offset + i * primas_frame_step``.
"""

from pathlib import Path

import bpy
import numpy as np
from bpy.props import BoolProperty, FloatProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from .. import core
from ..core.formats.markers3d import read_markers
from ..core.take import Take, up_axis_rotation
from . import bake


def scene_rate(scene) -> float:
    """Frames per second of ``scene`` (``fps / fps_base``)."""
    return scene.render.fps / scene.render.fps_base


def set_scene_rate(scene, rate: float) -> None:
    """Set ``fps`` / ``fps_base`` so that their ratio is ``rate`` (29.97 → 30 / 1.001)."""
    fps = max(1, int(np.ceil(rate - 1e-6)))
    scene.render.fps = fps
    scene.render.fps_base = fps / rate


def build_take(context, take, *, name: str, use_file_rate: bool = True,
               empty_size: float = 0.015):
    """Build the take's markers as empties in a new collection.

    Parameters
    ----------
    context : bpy.types.Context
    take : core.take.Take
        Non-marker channels (``take.marker_labels()``) are skipped.
    name : str
        Name of the new collection.
    use_file_rate : bool
        Set the scene's frame rate to the take's and key on the file's frame numbers;
        otherwise keep the scene's rate and retime the keys (fractional frames).

    Returns
    -------
    bpy.types.Collection

    Raises
    ------
    core.InputError
        The take holds no markers. Nothing is created then.
    """
    labels = take.marker_labels()
    if not labels:
        only = f" (only model outputs such as {', '.join(take.labels[:4])})" if take.labels else ""
        raise core.InputError(f"{name} holds no markers{only}; nothing was imported")
    take = take.select_markers(labels)
    scene = context.scene
    rotation = up_axis_rotation(take.metadata)
    scale = 1.0 / scene.unit_settings.scale_length
    xyz = scale * (take.xyz @ rotation.T)
    valid = take.valid()
    if use_file_rate:
        set_scene_rate(scene, take.rate)
        offset, step = float(take.first_frame), 1.0
    else:
        offset, step = float(scene.frame_start), scene_rate(scene) / take.rate
    frames = offset + step * np.arange(take.n_frames)
    created = []
    collection = bpy.data.collections.new(name)
    progress = context.window_manager
    progress.progress_begin(0, len(take.labels))
    try:
        action = bake.new_action(f"{name} markers")
        created.append(action)
        for k, label in enumerate(take.labels):
            obj = bpy.data.objects.new(label, None)
            created.append(obj)
            obj.empty_display_type = "SPHERE"
            obj.empty_display_size = empty_size
            obj["primas_label"] = label
            collection.objects.link(obj)
            bag = bake.assign_action(obj, action, label)
            keep = valid[:, k]
            if keep.any():
                obj.location = xyz[np.argmax(keep), k]
                bake.add_vector(bag, "location", frames[keep], xyz[keep, k])
            bake.add_visibility(bag, frames, keep)
            progress.progress_update(k + 1)
        collection["primas_source"] = str(take.metadata.get("source_file", name))
        collection["primas_rate"] = take.rate
        collection["primas_first_frame"] = take.first_frame
        collection["primas_frame_offset"] = offset
        collection["primas_frame_step"] = step
        collection["primas_scale"] = scale
        collection["primas_rotation"] = rotation.ravel().tolist()
        collection["primas_frames"] = take.n_frames
        scene.collection.children.link(collection)
    except Exception:
        for block in reversed(created):
            (bpy.data.actions if block is action else bpy.data.objects).remove(block)
        bpy.data.collections.remove(collection)
        raise
    finally:
        progress.progress_end()
    if use_file_rate:
        scene.frame_start = int(frames[0])
        scene.frame_end = int(frames[-1])
    return collection


def collection_positions(collection):
    """Keyed marker positions of an imported collection, in Blender units and axes.

    Returns
    -------
    frames : (F,) float64
        The scene frame of every sample.
    labels : list of str
    xyz : (F, K, 3) float64
        The empties' keyed locations; NaN where a sample has no key (a gap).
    """
    offset = float(collection["primas_frame_offset"])
    step = float(collection["primas_frame_step"])
    count = int(collection["primas_frames"])
    empties = [o for o in collection.objects if "primas_label" in o]
    xyz = np.full((count, len(empties), 3), np.nan)
    for k, obj in enumerate(empties):
        bag = bake.channelbag_of(obj)
        if bag is None:
            continue
        for axis in range(3):
            fcurve = bag.fcurves.find("location", index=axis)
            if fcurve is None:
                continue
            frames, values = bake.read_fcurve(fcurve)
            rows = np.rint((frames - offset) / step).astype(np.int64)
            xyz[rows, k, axis] = values
    return offset + step * np.arange(count), [o["primas_label"] for o in empties], xyz


def collection_take(collection, *, axes: str = "file"):
    """The take held by an imported collection, in metres.

    ``axes="file"`` undoes :func:`build_take`'s rotation (the file's own axes, as read);
    ``axes="blender"`` keeps Blender's Z-up axes (``metadata["up_axis"] = "+Z"``).
    """
    _, labels, xyz = collection_positions(collection)
    xyz = xyz / float(collection["primas_scale"])
    meta = {"source_file": collection.get("primas_source", collection.name)}
    if axes == "file":
        rotation = np.asarray(collection["primas_rotation"], dtype=np.float64).reshape(3, 3)
        xyz = xyz @ rotation  # inverse of R @ p
    elif axes == "blender":
        meta["up_axis"] = "+Z"
    else:
        raise core.InputError(f"axes must be 'file' or 'blender'; got {axes!r}")
    return Take(xyz=xyz, labels=labels, rate=float(collection["primas_rate"]),
                first_frame=int(collection["primas_first_frame"]), metadata=meta)


def read_take(path, *, csv_rate: float = 0.0):
    """The take of a marker file (:func:`core.formats.markers3d.read_markers`); a points CSV
    without a time column is read at ``csv_rate`` Hz (0: the reader's default)."""
    path = Path(path)
    options = {"rate": csv_rate} if path.suffix.lower() == ".csv" and csv_rate else {}
    return read_markers(path, **options)


def imported_summary(take, collection) -> str:
    """What :func:`build_take` made of ``take``: markers, frames, rate, gaps, skipped
    channels."""
    gaps = int((~take.select_markers(take.marker_labels()).valid()).sum())
    skipped = len(take.labels) - len(take.marker_labels())
    note = f"; skipped {skipped} non-marker channel(s)" if skipped else ""
    return (f"{len(collection.objects)} markers × {take.n_frames} frames at {take.rate:g} Hz "
            f"into {collection.name!r} ({gaps} missing samples left as gaps{note})")


class PRIMAS_OT_import_markers(bpy.types.Operator, ImportHelper):
    """Import marker trajectories (C3D, TRC, points CSV) as animated empties"""

    bl_idname = "primas.import_markers"
    bl_label = "Import Markers"
    bl_options = {"REGISTER", "UNDO"}

    filter_glob: StringProperty(default="*.c3d;*.trc;*.csv", options={"HIDDEN"})
    use_file_rate: BoolProperty(
        name="Use File Rate",
        description="Set the scene frame rate to the file's; otherwise retime the keys",
        default=True,
    )
    csv_rate: FloatProperty(
        name="CSV Rate",
        description="Frame rate of a points CSV without a time column (0: the reader's default)",
        default=0.0,
        min=0.0,
    )

    def execute(self, context):
        path = Path(self.filepath)
        try:
            take = read_take(path, csv_rate=self.csv_rate)
            collection = build_take(context, take, name=path.stem,
                                    use_file_rate=self.use_file_rate)
        except (core.PrimasError, OSError) as exc:
            self.report({"ERROR"}, f"cannot import {path.name}: {exc}")
            return {"CANCELLED"}
        self.report({"INFO"}, imported_summary(take, collection))
        return {"FINISHED"}

    @classmethod
    def register(cls):
        bpy.types.TOPBAR_MT_file_import.append(_menu_import)

    @classmethod
    def unregister(cls):
        bpy.types.TOPBAR_MT_file_import.remove(_menu_import)


def _menu_import(self, _context):
    self.layout.operator(PRIMAS_OT_import_markers.bl_idname,
                         text="PRIMAS Markers (.c3d, .trc, .csv)")


CLASSES = (PRIMAS_OT_import_markers,)
