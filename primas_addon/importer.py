"""Marker files (C3D, TRC, points CSV) into animated empties, one collection per take.

Conversions, recorded on the collection as custom properties so exports can undo them:
``primas_rotation`` (3×3, row-major) turns the file's up axis to Blender's +Z
(:func:`core.take.up_axis_rotation`), ``primas_scale`` turns metres into Blender units
(``1 / scene.unit_settings.scale_length``): ``location = scale * R @ xyz``. Frame ``i`` of the
take goes to scene frame ``primas_frame_offset + i * primas_frame_step``.

Names: every marker's empty is named after its label (``primas_label``). Labels are the
take's, made unique by :func:`core.take.unique_labels` when the file is read: a repeated
label gets ``_2``, ``_3``, ... (the lowest no other label of the file has), so ``RKNE``,
``RKNE`` become ``RKNE``, ``RKNE_2`` in core and in Blender alike. Blender adds its own
``.001`` only when an object of that name already exists (a second import of the same file);
``primas_label`` keeps the label then. Model outputs (off by default), analog channels, force
platforms and events go into child collections and timeline markers
(:mod:`primas_addon.import_channels`); the collection's own objects stay the markers.
"""

from pathlib import Path

import bpy
import numpy as np
from bpy.props import BoolProperty, FloatProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from .. import core
from ..core.formats.markers3d import read_markers
from ..core.take import Take, up_axis_rotation
from . import bake, import_channels


def scene_rate(scene) -> float:
    """Frames per second of ``scene`` (``fps / fps_base``)."""
    return scene.render.fps / scene.render.fps_base


def set_scene_rate(scene, rate: float) -> None:
    """Set ``fps`` / ``fps_base`` so that their ratio is ``rate`` (29.97 → 30 / 1.001)."""
    fps = max(1, int(np.ceil(rate - 1e-6)))
    scene.render.fps = fps
    scene.render.fps_base = fps / rate


def build_take(context, take, *, name: str, use_file_rate: bool = True,
               empty_size: float = 0.015, outputs: bool = False, analog: bool = True,
               events: bool = True):
    """Build the take's markers as empties in a new collection.

    Parameters
    ----------
    context : bpy.types.Context
    take : core.take.Take
        Non-marker channels (``take.marker_labels()``) are skipped unless ``outputs``.
    name : str
        Name of the new collection.
    use_file_rate : bool
        Set the scene's frame rate to the take's and key on the file's frame numbers;
        otherwise keep the scene's rate and retime the keys (fractional frames).
    outputs : bool
        Also bring in the model outputs (angles, forces, moments, powers ...) as empties in
        the child collection ``<name> outputs`` (see :mod:`primas_addon.import_channels`).
    analog : bool
        Bring in the analog channels (custom properties of the empty ``<name> analog``) and
        the force platforms, in the child collection ``<name> analog``.
    events : bool
        Add the take's events as timeline markers.

    Returns
    -------
    bpy.types.Collection
        Its objects are the markers; ``primas_outputs``, ``primas_analog_channels``,
        ``primas_platforms`` and ``primas_events`` count what else was built.

    Raises
    ------
    core.InputError
        The take holds no markers (and no model outputs to bring in). Nothing is created
        then.
    """
    labels = take.marker_labels()
    has_outputs = outputs and len(labels) < len(take.labels)
    if not labels and not has_outputs:
        only = f" (only model outputs such as {', '.join(take.labels[:4])})" if take.labels else ""
        hint = "; tick Model Outputs to bring them in" if take.labels else ""
        raise core.InputError(f"{name} holds no markers{only}; nothing was imported{hint}")
    full, take = take, take.select_markers(labels)
    scene = context.scene
    rotation, scale = blender_axes(scene, take)
    xyz = scale * (take.xyz @ rotation.T)
    valid = take.valid()
    if use_file_rate:
        set_scene_rate(scene, take.rate)
        offset, step = float(take.first_frame), 1.0
    else:
        offset, step = float(scene.frame_start), scene_rate(scene) / take.rate
    frames = offset + step * np.arange(take.n_frames)
    created, markers = [], []
    collection = bpy.data.collections.new(name)
    created.append(collection)
    progress = context.window_manager
    progress.progress_begin(0, len(take.labels))
    try:
        action = bake.new_action(f"{name} markers")
        created.append(action)
        for k, label in enumerate(take.labels):
            obj, bag = bake.animated_empty(label, collection, action, frames, xyz[:, k],
                                           valid[:, k], display="SPHERE", size=empty_size,
                                           created=created)
            obj["primas_label"] = label
            bake.add_visibility(bag, frames, valid[:, k])
            progress.progress_update(k + 1)
        _build_extras(context, full, collection, name, frames, (offset, step),
                      (rotation, scale), dict(outputs=outputs, analog=analog, events=events),
                      created, markers)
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
        for marker in markers:
            scene.timeline_markers.remove(marker)
        for block in reversed(created):
            _remove(block)
        raise
    finally:
        progress.progress_end()
    if use_file_rate:
        scene.frame_start = int(frames[0])
        scene.frame_end = int(frames[-1])
    return collection


def blender_axes(scene, take):
    """``(rotation, scale)`` from the take's axes and metres to Blender's:
    ``location = scale * rotation @ xyz``."""
    return up_axis_rotation(take.metadata), 1.0 / scene.unit_settings.scale_length


def _build_extras(context, take, collection, name, frames, timing, axes, wanted, created,
                  markers):
    """Model outputs, analog channels, force platforms and events (as ``wanted``)."""
    offset, step = timing

    def frames_of(index):
        return offset + step * np.asarray(index, dtype=np.float64)

    built = {"primas_outputs": 0, "primas_analog_channels": 0, "primas_platforms": 0,
             "primas_events": 0}
    if wanted["outputs"]:
        child = import_channels.build_outputs(take, collection, name, frames, created)
        built["primas_outputs"] = 0 if child is None else len(child.objects)
    if wanted["analog"]:
        if import_channels.build_analog(take, collection, name, frames_of, axes, created):
            built["primas_analog_channels"] = take.analog.n_channels if take.analog else 0
            built["primas_platforms"] = len(take.force_platforms)
    if wanted["events"]:
        markers += import_channels.build_events(context.scene, take, frames_of)
        built["primas_events"] = len(take.events)
    for key, value in built.items():
        collection[key] = value


_DATA = {bpy.types.Object: "objects", bpy.types.Mesh: "meshes", bpy.types.Action: "actions",
         bpy.types.Collection: "collections"}


def _remove(block) -> None:
    """Delete a datablock :func:`build_take` made (undoing a failed import)."""
    for kind, attr in _DATA.items():
        if isinstance(block, kind):
            getattr(bpy.data, attr).remove(block)
            return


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
    channels, and the model outputs, analog channels, force platforms and events."""
    gaps = int((~take.select_markers(take.marker_labels()).valid()).sum())
    outputs = int(collection.get("primas_outputs", 0))
    skipped = len(take.labels) - len(take.marker_labels()) - outputs
    note = f"; skipped {skipped} non-marker channel(s)" if skipped else ""
    extras = [f"{n} {what}" for key, what in (
        ("primas_outputs", "model output(s)"), ("primas_analog_channels", "analog channel(s)"),
        ("primas_platforms", "force platform(s)"), ("primas_events", "event(s)"))
        if (n := int(collection.get(key, 0)))]
    also = f"; with {', '.join(extras)}" if extras else ""
    return (f"{len(collection.objects)} markers × {take.n_frames} frames at {take.rate:g} Hz "
            f"into {collection.name!r} ({gaps} missing samples left as gaps{note}){also}")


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
    import_outputs: BoolProperty(
        name="Model Outputs",
        description="Also bring in the model outputs (angles, forces, moments, powers) as "
                    "empties named after their labels, holding the file's values in its units",
        default=False,
    )
    import_analog: BoolProperty(
        name="Analog Channels",
        description="Bring in the analog channels (force plates, EMG) as animated custom "
                    "properties of an empty, and the force platforms as quads",
        default=True,
    )
    import_events: BoolProperty(
        name="Events",
        description="Add the file's events (foot strikes, toe offs) as timeline markers",
        default=True,
    )

    def execute(self, context):
        path = Path(self.filepath)
        try:
            take = read_take(path, csv_rate=self.csv_rate)
            collection = build_take(
                context, take, name=path.stem, use_file_rate=self.use_file_rate,
                outputs=self.import_outputs, analog=self.import_analog, events=self.import_events)
        except (core.PrimasError, OSError) as exc:
            self.report({"ERROR"}, f"cannot import {path.name}: {exc}")
            return {"CANCELLED"}
        for warning in take.metadata.get("warnings", []):
            self.report({"WARNING"}, f"{path.name}: {warning}")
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
