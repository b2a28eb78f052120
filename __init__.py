"""Blender extension root of PRIMAS for Blender.

Blender imports the folder holding ``blender_manifest.toml`` as a package, so this file
must exist. It only forwards ``register``/``unregister`` to
:mod:`primas_addon.registration`, lazily, so that importing the package never needs ``bpy``.
"""


def register():
    from .primas_addon.registration import register as _register

    _register()


def unregister():
    from .primas_addon.registration import unregister as _unregister

    _unregister()
