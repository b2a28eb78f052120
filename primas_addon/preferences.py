"""Add-on preferences: defaults the panels start from."""

import bpy
from bpy.props import EnumProperty, StringProperty

from .. import core

# AddonPreferences belong to the extension's root package (bl_ext.<repo>.<id>), not to
# this sub-package.
ROOT_PACKAGE = __package__.rpartition(".")[0]


def _estimators(_self, _context):
    return [(name, name, f"Centre estimator '{name}'") for name in core.estimator_names()]


class PRIMAS_AP_preferences(bpy.types.AddonPreferences):
    bl_idname = ROOT_PACKAGE

    default_method: EnumProperty(
        name="Centre Estimator", items=_estimators,
        description="Estimator the Detect Markers buttons use")
    live_listen: StringProperty(
        name="Live Host Address", default="127.0.0.1:9760",
        description="Address the live capture host listens on (127.0.0.1 keeps it local)")
    markerset: StringProperty(
        name="Marker Set", subtype="FILE_PATH", default="",
        description="Marker set TOML for labelling; empty: the built-in figure's")

    def draw(self, context):
        col = self.layout.column()
        col.prop(self, "default_method")
        col.prop(self, "live_listen")
        col.prop(self, "markerset")


def preferences(context):
    """The add-on's preferences (None where the add-on is not enabled by that name)."""
    addon = context.preferences.addons.get(ROOT_PACKAGE)
    return addon.preferences if addon else None


CLASSES = (PRIMAS_AP_preferences,)
