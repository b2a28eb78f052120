"""The Blender side of PRIMAS: panels, operators and properties (bpy code only).

The maths lives in the sibling package ``core`` (imported as ``from .. import core``),
which never imports bpy.
"""

import bpy

from . import (
    calibration_panel,
    cameras_panel,
    importer,
    live,
    operators,
    panels,
    preferences,
    rig,
    rig_panel,
    rotor_panel,
)
from .scene import operators as scene_operators

_MODULES = (preferences, operators, panels, cameras_panel, calibration_panel, importer, rig, rig_panel,
            scene_operators, live, rotor_panel)


def register():
    for module in _MODULES:
        for cls in module.CLASSES:
            bpy.utils.register_class(cls)


def unregister():
    for module in reversed(_MODULES):
        for cls in reversed(module.CLASSES):
            bpy.utils.unregister_class(cls)
