"""The PRIMAS tab in the 3D viewport's sidebar."""

import bpy

from .preferences import preferences


class PRIMAS_PT_markers(bpy.types.Panel):
    bl_label = "Marker Processor"
    bl_idname = "PRIMAS_PT_markers"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "PRIMAS"

    def draw(self, context):
        layout = self.layout
        layout.label(text="Sub-pixel marker centres from an image")
        col = layout.column(align=True)
        prefs = preferences(context)
        for image in bpy.data.images[:8]:
            op = col.operator("primas.detect_markers", text=f"Detect in {image.name}")
            op.image_name = image.name
            if prefs is not None:
                op.method = prefs.default_method
        if not bpy.data.images:
            col.label(text="Open or render an image first", icon="INFO")


CLASSES = (PRIMAS_PT_markers,)
