"""Markers onto a rig: marker-to-bone mappings and the per-frame bone solve (pure numpy).

Modules: ``modes`` (the solve modes, defined once), ``figure`` (the built-in figure),
``markerset`` and ``mapping`` (their files, read through ``reading``), ``solve`` (calibration
and the per-frame solve) and ``drive`` (what the add-on's rig operators compute).
"""

from .mapping import (
    MAPPINGS_DIR,
    BoneMapping,
    Mapping,
    check_mapping,
    load_mapping,
    mapping_from_markerset,
    save_mapping,
)
from .solve import Calibration, Skeleton, Solution, calibrate, local_pose, solve

__all__ = [
    "MAPPINGS_DIR",
    "BoneMapping",
    "Mapping",
    "check_mapping",
    "load_mapping",
    "mapping_from_markerset",
    "save_mapping",
    "Calibration",
    "Skeleton",
    "Solution",
    "calibrate",
    "local_pose",
    "solve",
]
