"""Registering the add-on with Blender: every module's ``CLASSES``, in order.

Each module of the add-on that defines Blender classes lists them in ``CLASSES``, in the
order they register (a property group before what points at it). :func:`register`
registers the modules of :data:`MODULES` in turn and :func:`unregister` undoes it in
reverse; the extension's root ``__init__.py`` calls them when Blender enables or disables
the extension.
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

#: The modules whose ``CLASSES`` are registered, in order.
MODULES = (preferences, operators, panels, cameras_panel, calibration_panel, importer, rig,
           rig_panel, scene_operators, live, rotor_panel)


def register() -> None:
    """Register every class of :data:`MODULES` with Blender."""
    for module in MODULES:
        for cls in module.CLASSES:
            bpy.utils.register_class(cls)


def unregister() -> None:
    """Unregister them, last first."""
    for module in reversed(MODULES):
        for cls in reversed(module.CLASSES):
            bpy.utils.unregister_class(cls)
