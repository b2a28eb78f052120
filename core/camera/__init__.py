"""The camera model every stage shares: OpenCV pinhole with Brown–Conrady distortion.

World → camera ``X_c = R X + t`` (metres, the world is Blender's: right-handed, Z up);
pixels x right, y down, the centre of the top-left pixel at (0, 0). :mod:`.model` holds
:class:`Camera` and :class:`CameraSet`, :mod:`.distortion` the lens model (the one
implementation of the distortion and its Jacobians), :mod:`.blender` the exact conversion
to and from a Blender camera's parameters (pure maths; the add-on applies them).
"""

from .distortion import (
    distort,
    distort_normalized,
    distortion_coefficient_jacobian,
    undistort_normalized,
)
from .model import (
    Camera,
    CameraSet,
    express_in,
    matrix_to_rodrigues,
    rodrigues_to_matrix,
)

__all__ = ["Camera", "CameraSet", "distort", "distortion_coefficient_jacobian",
           "distort_normalized", "undistort_normalized", "rodrigues_to_matrix",
           "matrix_to_rodrigues", "express_in"]
