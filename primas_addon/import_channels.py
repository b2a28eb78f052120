"""What a take holds besides its markers, into Blender: model outputs, analog channels, force
platforms and events (File > Import > PRIMAS Markers builds them through
:func:`primas_addon.importer.build_take`).

* **Model outputs** (C3D POINT groups ANGLES, FORCES, MOMENTS, POWERS, SCALARS, REACTIONS):
  one empty per output, named after its label, in the child collection ``<take> outputs``;
  its ``location`` F-curves hold the file's three values in the file's own units (degrees,
  N/kg, Nmm/kg, W/kg ...: neither turned to Blender's axes nor scaled, since they are not
  positions), keyed where the sample is valid. Custom properties: ``primas_output`` (the
  label), ``primas_kind`` (``"angles"``, ...), ``primas_units`` (POINT:ANGLE_UNITS, ... when
  the file has them).
* **Analog channels**: one empty ``<take> analog`` in the child collection ``<take> analog``
  with one float custom property per channel, named after the channel's label (cut to
  Blender's 63 characters, ``_2``, ``_3`` ... where that makes two equal), animated by an
  F-curve keyed at every sample (LINEAR) at its scene frame (fractional between frames);
  the property's description gives the units. ``primas_analog_rate``,
  ``primas_analog_labels``, ``primas_analog_units`` describe them.
* **Force platforms**: a quad mesh per platform, ``<take> FP1``, ... in the analog
  collection, at the platform's corners (turned and scaled like the markers), with
  ``primas_platform_type``, ``primas_channels`` (the analog properties it drives) and
  ``primas_origin`` (m, in the plate's axes).
* **Events**: timeline markers named ``"<context> <label>"`` (``Left Foot Strike``, ``RHS``)
  at the event's scene frame, rounded to a whole frame as timeline markers are.
"""

import bpy
import numpy as np

from ..core.formats.c3d import UNITS
from . import bake

#: POINT parameters naming the units of each kind of model output.
UNIT_PARAMETERS = {"angles": "ANGLE_UNITS", "forces": "FORCE_UNITS", "moments": "MOMENT_UNITS",
                   "powers": "POWER_UNITS", "scalars": "SCALAR_UNITS"}


def build_outputs(take, parent, name: str, frames, created: list):
    """The model outputs of ``take`` as empties in a new child collection of ``parent``.

    Returns the collection (None when the take has none). Every datablock made is appended
    to ``created``.
    """
    kinds = {label: kind for kind, labels in take.metadata.get("point_kinds", {}).items()
             for label in labels if label in take.labels}
    if not kinds:
        return None
    outputs = take.select_markers(list(kinds))
    values = outputs.xyz / UNITS.get(str(take.metadata.get("source_units", "m")), 1.0)
    valid = outputs.valid()
    point = take.metadata.get("c3d_parameters", {}).get("POINT", {})
    collection = bpy.data.collections.new(f"{name} outputs")
    created.append(collection)
    parent.children.link(collection)
    action = bake.new_action(f"{name} outputs")
    created.append(action)
    for k, label in enumerate(outputs.labels):
        obj, _ = bake.animated_empty(label, collection, action, frames, values[:, k],
                                     valid[:, k], display="PLAIN_AXES", size=0.01,
                                     created=created)
        obj["primas_output"] = label
        obj["primas_kind"] = kinds[label]
        unit = point.get(UNIT_PARAMETERS.get(kinds[label], ""), "")
        obj["primas_units"] = str(unit if isinstance(unit, str) else "").strip()
    return collection


def property_names(labels) -> list[str]:
    """Custom-property names for ``labels``: cut to 63 characters, unique (``_2``, ...)."""
    out, seen = [], set()
    for label in labels:
        name, n = label[:63], 1
        while name in seen:
            n += 1
            suffix = f"_{n}"
            name = label[: 63 - len(suffix)] + suffix
        seen.add(name)
        out.append(name)
    return out


def build_analog(take, parent, name: str, frames_of, axes, created: list):
    """The analog channels as animated custom properties of an empty in a new child
    collection of ``parent``, with the force platforms; returns that collection (None
    when the take has neither).

    ``frames_of(i)`` gives the scene frame of (fractional) take frame index ``i``; ``axes``
    is ``(rotation, scale)`` of the markers (``location = scale * rotation @ xyz``).
    """
    analog = take.analog
    if (analog is None or analog.n_channels == 0) and not take.force_platforms:
        return None
    collection = bpy.data.collections.new(f"{name} analog")
    created.append(collection)
    parent.children.link(collection)
    names = []
    if analog is not None and analog.n_channels:
        names = _build_channels(analog, collection, name, frames_of(
            np.arange(analog.n_samples) * (take.rate / analog.rate)), created)
    _build_platforms(take, collection, name, names, axes, created)
    return collection


def _build_channels(analog, collection, name: str, frames, created: list) -> list[str]:
    obj = bpy.data.objects.new(f"{name} analog", None)
    created.append(obj)
    obj.empty_display_type = "PLAIN_AXES"
    obj.empty_display_size = 0.05
    collection.objects.link(obj)
    names = property_names(analog.labels)
    obj["primas_analog_rate"] = analog.rate
    obj["primas_analog_labels"] = list(analog.labels)
    obj["primas_analog_properties"] = names
    obj["primas_analog_units"] = list(analog.units)
    action = bake.new_action(f"{name} analog")
    created.append(action)
    bag = bake.assign_action(obj, action, "analog")
    group = bag.groups.new("Analog")
    for c, prop in enumerate(names):
        obj[prop] = float(analog.samples[0, c]) if analog.n_samples else 0.0
        units = f"({analog.units[c]})" if analog.units[c] else ""
        description = " ".join(p for p in (analog.descriptions[c], units) if p)
        obj.id_properties_ui(prop).update(description=description or analog.labels[c])
        bake.add_fcurve(bag, f'["{bpy.utils.escape_identifier(prop)}"]', 0, frames,
                        analog.samples[:, c], group=group)
    return names


def _build_platforms(take, collection, name: str, channel_names, axes, created: list):
    rotation, scale = axes
    for i, platform in enumerate(take.force_platforms):
        corners = scale * (platform.corners @ rotation.T)
        mesh = bpy.data.meshes.new(f"{name} FP{i + 1}")
        created.append(mesh)
        mesh.from_pydata([tuple(c) for c in corners], [], [(0, 1, 2, 3)])
        mesh.update()
        obj = bpy.data.objects.new(f"{name} FP{i + 1}", mesh)
        created.append(obj)
        obj["primas_platform_type"] = platform.type
        obj["primas_channels"] = [channel_names[c] for c in platform.channels
                                  if c < len(channel_names)]
        obj["primas_origin"] = platform.origin.tolist()
        obj.display_type = "WIRE"
        collection.objects.link(obj)


def build_events(scene, take, frames_of) -> list:
    """Timeline markers of ``take.events``; returns them."""
    frames = frames_of(take.event_frames() - take.first_frame)
    return [scene.timeline_markers.new(event.name, frame=int(round(frame)))
            for event, frame in zip(take.events, frames, strict=True)]
