"""Operators: gather settings, call the core, build or update the scene, report."""

import bpy
import numpy as np
from bpy.props import EnumProperty, FloatProperty, StringProperty

from .. import core

#: The text block the detected markers are listed in.
TEXT = "PRIMAS markers"


def _estimator_items(_self, _context):
    return [(name, name, f"Centre estimator '{name}'") for name in core.estimator_names()]


def image_to_array(image) -> np.ndarray:
    """Grey values ``(H, W)`` float32 of a Blender image, rows top-down (OpenCV order)."""
    w, h = image.size
    if w == 0 or h == 0:
        raise core.ImageError(f"image {image.name!r} has no pixels; load or render it first")
    rgba = np.empty(w * h * image.channels, dtype=np.float32)
    image.pixels.foreach_get(rgba)
    rgba = rgba.reshape(h, w, image.channels)[::-1]  # Blender stores the bottom row first
    if image.channels == 1:
        return np.ascontiguousarray(rgba[:, :, 0])
    return np.ascontiguousarray(rgba[:, :, :3] @ np.array([0.299, 0.587, 0.114], np.float32))


def list_markers(result, *, name: str = TEXT):
    """Write the markers found (:class:`core.detect.processor.MarkerImages`) as CSV into
    the text block ``name`` (made if absent); returns the text block."""
    text = bpy.data.texts.get(name) or bpy.data.texts.new(name)
    text.from_string(result.to_csv())
    return text


class PRIMAS_OT_detect_markers(bpy.types.Operator):
    """Find the markers in an image and list their sub-pixel centres in a text block"""

    bl_idname = "primas.detect_markers"
    bl_label = "Detect Markers"
    bl_options = {"REGISTER", "UNDO"}

    image_name: StringProperty(name="Image", description="Image datablock to process")
    method: EnumProperty(name="Estimator", items=_estimator_items)
    threshold: FloatProperty(
        name="Threshold",
        description="Comparator level (0..1 of full scale); 0 uses half the image maximum",
        default=0.0,
        min=0.0,
        max=1.0,
    )

    def execute(self, context):
        image = bpy.data.images.get(self.image_name)
        if image is None:
            self.report({"ERROR"}, f"no image named {self.image_name!r}; open one first")
            return {"CANCELLED"}
        try:
            result = core.detect_markers(
                image_to_array(image), method=self.method, threshold=self.threshold or None
            )
        except core.PrimasError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        list_markers(result)
        note = f" ({'; '.join(result.notes)})" if result.notes else ""
        self.report({"INFO"}, f"{len(result)} marker(s) in {image.name!r}{note}")
        return {"FINISHED"}


CLASSES = (PRIMAS_OT_detect_markers,)
