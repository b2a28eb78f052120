"""The end-to-end demo's pure-Python stages (``primas demo``): rendered images in, a
calibrated, reconstructed, labelled and solved take out, scored against the scene's truth.

:mod:`.stages` holds the stages and their scoring, :mod:`.report` the ``report.html`` and
``summary.json``. The Blender parts (building and rendering the session, ``capture.blend``)
live in ``primas_addon/demo.py``; ``core`` never imports bpy.
"""

from .stages import (
    Reconstruction,
    SessionCalibration,
    calibrate_session,
    demo_scene,
    detect_folder,
    reconstruct_take,
    score_bones,
    score_calibration,
    score_markers,
    solve_bones,
)

__all__ = [
    "SessionCalibration",
    "Reconstruction",
    "calibrate_session",
    "demo_scene",
    "detect_folder",
    "reconstruct_take",
    "score_bones",
    "score_calibration",
    "score_markers",
    "solve_bones",
]
