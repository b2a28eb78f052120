"""PRIMAS core: pure-Python motion-capture maths and file formats (never imports bpy).

Inside Blender this package is ``bl_ext.<repo>.primas.core``; in tests and on the command
line it is ``core``. It therefore keeps no module-level mutable state and uses only
relative imports.
"""

from .camera.model import Camera, CameraSet
from .detect.estimators.registry import estimator_names
from .detect.processor import MarkerImages, detect_markers
from .errors import (
    CalibrationError,
    FileFormatError,
    ImageError,
    InputError,
    MissingFileError,
    PrimasError,
    ProtocolError,
    ReconstructionError,
    UndecodableFileError,
)
from .formats.calibration_toml import load_calibration, save_calibration
from .reconstruct.frame import Points3D, reconstruct_frame

__version__ = "0.1.0"

__all__ = [
    "Camera",
    "MarkerImages",
    "detect_markers",
    "estimator_names",
    "CameraSet",
    "CalibrationError",
    "FileFormatError",
    "ImageError",
    "InputError",
    "MissingFileError",
    "PrimasError",
    "ProtocolError",
    "ReconstructionError",
    "UndecodableFileError",
    "load_calibration",
    "save_calibration",
    "Points3D",
    "reconstruct_frame",
]
