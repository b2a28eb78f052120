"""The camera model every stage shares: OpenCV pinhole with Brown–Conrady distortion.

World → camera ``X_c = R X + t`` (metres, the world is Blender's: right-handed, Z up);
pixels x right, y down, the centre of the top-left pixel at (0, 0). :mod:`.model` holds
:class:`Camera` and :class:`CameraSet`, :mod:`.blender` the exact conversion to and from a
Blender camera's parameters (pure maths; the add-on applies them).
"""

from .model import (
    Camera,
    CameraSet,
    distort_normalized,
    express_in,
    matrix_to_rodrigues,
    rodrigues_to_matrix,
    undistort_normalized,
)

__all__ = ["Camera", "CameraSet", "distort_normalized", "undistort_normalized",
           "rodrigues_to_matrix", "matrix_to_rodrigues", "express_in"]
