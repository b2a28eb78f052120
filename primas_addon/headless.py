"""The add-on's entry point for headless Blender: what ``primas render`` and ``primas demo`` call.

Blender runs inside the Python process through the ``bpy`` module (importing this module
imports it). The commands that drive Blender import this module, and only this one, as
``primas_blender.primas_addon.headless``: the checkout's extension package, which
``pip install -e .`` installs under the name ``primas_blender`` (``pyproject.toml``), laid
out as Blender loads it, with ``core`` inside. That ``core`` is a second copy of the
command's own, so objects pass between the two by their fields, and the errors raised here
are this copy's :class:`PrimasError`, re-exported for the commands to catch.

- :func:`render_scene` — sensor-like Cycles renders of a scene file, with their truth;
- :func:`render_session` — a capture session (the demo's) in one build;
- :func:`write_capture_blend` — the demo's ``capture.blend``.
"""

from ..core.errors import PrimasError
from .demo import render_session, write_capture_blend
from .scene.render import render_scene

__all__ = ["PrimasError", "render_scene", "render_session", "write_capture_blend"]
