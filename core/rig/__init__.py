"""Markers onto a rig: marker-to-bone mappings and the per-frame bone solve (pure numpy)."""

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
