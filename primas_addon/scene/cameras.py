"""Read a Blender camera object's parameters into plain values, and apply them back.

No maths here: ``core.camera.blender.blender_to_camera(**camera_params(obj, scene))`` gives
the OpenCV camera, and ``apply_camera_params(obj, scene, core.camera.blender.camera_to_blender(cam))``
sets a Blender camera to image exactly as ``cam``. Resolution and pixel aspect belong to
``scene.render`` in Blender, so they are shared by all cameras of a scene.
"""

import numpy as np
from mathutils import Matrix

_DATA_KEYS = ("lens", "sensor_width", "sensor_height", "sensor_fit", "shift_x", "shift_y")
_RENDER_KEYS = (
    "resolution_x",
    "resolution_y",
    "resolution_percentage",
    "pixel_aspect_x",
    "pixel_aspect_y",
)


def _check_perspective(obj):
    if obj.type != "CAMERA" or obj.data.type != "PERSP":
        raise ValueError(
            f"object {obj.name!r} is not a perspective camera (type {obj.type}); "
            "select a camera object whose lens type is Perspective"
        )


def camera_params(obj, scene) -> dict:
    """The keyword arguments of ``core.camera.blender.blender_to_camera`` for ``obj``."""
    _check_perspective(obj)
    params = {key: getattr(obj.data, key) for key in _DATA_KEYS}
    params.update({key: getattr(scene.render, key) for key in _RENDER_KEYS})
    params["matrix_world"] = np.array(obj.matrix_world, dtype=np.float64)
    params["name"] = obj.name
    return params


def apply_camera_params(obj, scene, params: dict) -> None:
    """Set ``obj`` (a camera object) and ``scene.render`` from a ``camera_to_blender`` dict."""
    if obj.type != "CAMERA":
        raise ValueError(f"object {obj.name!r} is a {obj.type}, not a camera")
    obj.data.type = "PERSP"
    obj.data.lens_unit = "MILLIMETERS"
    for key in _DATA_KEYS:
        setattr(obj.data, key, params[key])
    for key in _RENDER_KEYS:
        setattr(scene.render, key, params[key])
    obj.matrix_world = Matrix(np.asarray(params["matrix_world"], dtype=np.float64).tolist())
