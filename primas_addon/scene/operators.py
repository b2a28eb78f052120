"""Operators: build a synthetic capture scene from its TOML description, and render it."""

import bpy
from bpy.props import IntProperty, StringProperty

from ... import core
from ...core.synth import scene as core_scene
from . import build, render


def _load(op, path):
    try:
        return core_scene.load_scene(bpy.path.abspath(path))
    except (core.PrimasError, OSError) as exc:
        op.report({"ERROR"}, str(exc))
        return None


def _rendered(summary, directory) -> str:
    """The report of :func:`.render.render_scene`'s ``summary``."""
    return (f"rendered {len(summary['frames'])} frames x {len(summary['cameras'])} cameras "
            f"to {directory} ({summary['seconds_per_image']:.2f} s per image)")


class PRIMAS_OT_build_scene(bpy.types.Operator):
    """Build a synthetic capture scene (cameras, markers, calibration objects, figure) from a
    scene description (TOML) in a new scene"""

    bl_idname = "primas.build_scene"
    bl_label = "Build Capture Scene"
    bl_options = {"REGISTER", "UNDO"}

    filepath: StringProperty(name="Scene", description="Scene description (TOML)",
                             subtype="FILE_PATH")

    def execute(self, context):
        desc = _load(self, self.filepath)
        if desc is None:
            return {"CANCELLED"}
        try:
            built = build.build_scene(desc)
        except (core.PrimasError, OSError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        render.sensor_settings(built["scene"], samples=desc.samples, seed=desc.seed)
        if context.window is not None:
            context.window.scene = built["scene"]
        markers = sum(len(m.names) for _, m in built["motions"])
        self.report({"INFO"}, f"built {desc.name!r}: {len(built['cameras'])} cameras, "
                              f"{markers} markers, frames {desc.frame_start}-{desc.frame_end}")
        return {"FINISHED"}


class PRIMAS_OT_render_scene(bpy.types.Operator):
    """Render a synthetic capture scene like a mocap camera, with its ground truth
    (scene.toml, calibration.toml, markers.csv, CAMERA/NNNNNN.png)"""

    bl_idname = "primas.render_scene"
    bl_label = "Render Capture Scene"

    filepath: StringProperty(name="Scene", description="Scene description (TOML)",
                             subtype="FILE_PATH")
    directory: StringProperty(name="Output", description="Output folder", subtype="DIR_PATH")
    samples: IntProperty(name="Samples", description="Samples per pixel (0: the scene's)",
                         default=0, min=0)

    def execute(self, context):
        desc = _load(self, self.filepath)
        if desc is None:
            return {"CANCELLED"}
        if not self.directory:
            self.report({"ERROR"}, "no output folder; set directory to where the images go")
            return {"CANCELLED"}
        try:
            summary = render.render_scene(desc, bpy.path.abspath(self.directory),
                                          samples=self.samples or None)
        except (core.PrimasError, OSError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, _rendered(summary, self.directory))
        return {"FINISHED"}


CLASSES = (PRIMAS_OT_build_scene, PRIMAS_OT_render_scene)
