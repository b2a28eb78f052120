"""The Blender side of PRIMAS: panels, operators and properties (bpy code only).

The maths lives in the sibling package ``core`` (imported as ``from .. import core``),
which never imports bpy. :mod:`.registration` registers the add-on's classes with Blender
(:func:`register`, :func:`unregister`, called by the extension's root ``__init__.py``).
"""

from .registration import register, unregister

__all__ = ["register", "unregister"]
