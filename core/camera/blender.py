"""Exact conversion between a Blender camera and the OpenCV camera model of :mod:`.camera`.

Pure Python: the parameters are plain numbers and a ``(4, 4)`` array, so this runs without
bpy (the add-on reads and writes them in ``primas_addon/scene/cameras.py``).

Intrinsics
----------
Blender (``BKE_camera_params_compute_viewplane``) renders an image of
``W = resolution_x * resolution_percentage // 100`` by
``H = resolution_y * resolution_percentage // 100`` pixels (integer division, as Blender).
With pixel aspect ``a_x = pixel_aspect_x``, ``a_y = pixel_aspect_y`` and
``ycor = a_y / a_x`` (how much taller than wide a pixel is):

* **Sensor fit.** ``AUTO`` fits horizontally when ``a_x W >= a_y H`` and vertically
  otherwise; ``HORIZONTAL`` and ``VERTICAL`` are fixed. The sensor size used is
  ``sensor_height`` for ``VERTICAL`` and ``sensor_width`` otherwise (``AUTO`` always uses
  ``sensor_width``, even when it fits vertically: the sensor width then spans the height).
* **View factor** (pixels across the fitted sensor size): ``v = W`` for a horizontal fit,
  ``v = ycor H`` for a vertical one.
* **Focal lengths** in pixels: ``fx = lens v / sensor``, ``fy = fx / ycor = fx a_x / a_y``.
* **Principal point.** Blender's image plane spans ``[-W/2, W/2] + shift_x v`` by
  ``[-ycor H/2, ycor H/2] + shift_y v`` (in units of ``sensor / (lens v)``) and measures
  pixels from their corners; OpenCV puts the centre of the top-left pixel at (0, 0), hence
  the −0.5 pixel-centre offset, and its y axis points down::

      cx = W/2 - shift_x v - 0.5,        cy = H/2 + shift_y v / ycor - 0.5

* No skew, no lens distortion (Blender's perspective camera is an ideal pinhole).

Extrinsics
----------
Blender's camera looks down its local −Z with +Y up and +X right; OpenCV's looks down +Z
with +Y down. ``matrix_world = [[R_w, C], [0, 1]]`` is camera → world (its scale is
removed, as Blender's renderer and ``world_to_camera_view`` do), so with
``F = diag(1, -1, -1)``::

      R = F R_wᵀ,    t = -R C,    and back    R_w = Rᵀ F,    C = -Rᵀ t

The inverse, :func:`camera_to_blender`, picks ``pixel_aspect = (1, fx/fy)`` when
``fx >= fy`` and ``(fy/fx, 1)`` otherwise (Blender requires both ≥ 1),
``resolution_percentage = 100``, the given sensor width (or height) and fit, and solves the
formulas above for ``lens``, ``shift_x`` and ``shift_y``.

Blender stores these values in float32, so after a trip through bpy expect a relative error
of about 1e-7 (≈1e-4 px at the edge of a 1280-pixel image).

References
----------
Blender source: ``source/blender/blenkernel/intern/camera.cc``
(``BKE_camera_params_compute_viewplane``, ``BKE_camera_sensor_fit``) and
``scripts/modules/bpy_extras/object_utils.py`` (``world_to_camera_view``).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from .model import Camera

__all__ = [
    "SENSOR_FITS",
    "blender_to_camera",
    "camera_to_blender",
    "matrix_world_to_extrinsics",
    "extrinsics_to_matrix_world",
]

SENSOR_FITS = ("AUTO", "HORIZONTAL", "VERTICAL")

_FLIP = np.diag([1.0, -1.0, -1.0])  # Blender camera axes → OpenCV camera axes


def _positive(name: str, value) -> float:
    v = float(value)
    if not np.isfinite(v) or v <= 0:
        raise InputError(f"Blender camera {name} must be a positive number; got {value!r}")
    return v


def _fit(sensor_fit: str, width_times_aspect: float, height_times_aspect: float) -> str:
    if sensor_fit not in SENSOR_FITS:
        raise InputError(f"sensor_fit must be one of {', '.join(SENSOR_FITS)}; got {sensor_fit!r}")
    if sensor_fit == "AUTO":
        return "HORIZONTAL" if width_times_aspect >= height_times_aspect else "VERTICAL"
    return sensor_fit


def matrix_world_to_extrinsics(matrix_world) -> tuple[np.ndarray, np.ndarray]:
    """World → camera ``(R, t)`` in OpenCV axes from a Blender camera's ``matrix_world``.

    Parameters
    ----------
    matrix_world : (4, 4) array_like
        Camera → world transform (Blender: camera looks down local −Z, +Y up). A uniform or
        per-axis scale is removed; shear, reflection or a projective last row are rejected.

    Returns
    -------
    R : (3, 3) float64
        ``F R_wᵀ`` with ``F = diag(1, -1, -1)``.
    t : (3,) float64
        ``-R C`` where ``C`` is the translation column of ``matrix_world``.
    """
    M = np.asarray(matrix_world, dtype=np.float64)
    if M.shape != (4, 4):
        raise InputError(f"matrix_world must have shape (4, 4); got shape {M.shape}")
    if not np.all(np.isfinite(M)) or np.any(np.abs(M[3] - (0.0, 0.0, 0.0, 1.0)) > 1e-12):
        raise InputError(
            f"matrix_world must be finite with last row [0, 0, 0, 1]; got {M.tolist()}"
        )
    scale = np.linalg.norm(M[:3, :3], axis=0)
    if np.any(scale < 1e-12):
        raise InputError(f"matrix_world has a zero scale column; got scales {scale.tolist()}")
    Rw = M[:3, :3] / scale
    if np.max(np.abs(Rw.T @ Rw - np.eye(3))) > 1e-6 or np.linalg.det(Rw) < 0:
        raise InputError(
            "matrix_world must be a rotation and translation (with optional scale); it has "
            "shear or a mirroring: apply the transform so the camera has no negative scale"
        )
    R = _FLIP @ Rw.T
    return R, -R @ M[:3, 3]


def extrinsics_to_matrix_world(R, t) -> np.ndarray:
    """Blender ``matrix_world`` ``(4, 4)`` (camera → world, unit scale) of world → camera ``(R, t)``."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if R.shape != (3, 3) or t.shape != (3,):
        raise InputError(f"R must be (3, 3) and t (3,); got shapes {R.shape} and {t.shape}")
    M = np.eye(4)
    M[:3, :3] = R.T @ _FLIP
    M[:3, 3] = -R.T @ t
    return M


def blender_to_camera(
    *,
    lens: float,
    sensor_width: float,
    sensor_height: float,
    sensor_fit: str,
    shift_x: float,
    shift_y: float,
    resolution_x: int,
    resolution_y: int,
    resolution_percentage: int = 100,
    pixel_aspect_x: float = 1.0,
    pixel_aspect_y: float = 1.0,
    matrix_world,
    name: str = "Camera",
) -> Camera:
    """The :class:`~.camera.Camera` that images exactly as a Blender perspective camera.

    Parameters
    ----------
    lens : float
        Focal length in mm (``Camera.lens``).
    sensor_width, sensor_height : float
        Sensor size in mm (``Camera.sensor_width`` / ``sensor_height``).
    sensor_fit : {'AUTO', 'HORIZONTAL', 'VERTICAL'}
    shift_x, shift_y : float
        Lens shift in units of the fitted sensor size (``Camera.shift_x`` / ``shift_y``).
    resolution_x, resolution_y, resolution_percentage : int
        ``scene.render`` resolution; the image is ``resolution * percentage // 100`` pixels.
    pixel_aspect_x, pixel_aspect_y : float
        ``scene.render.pixel_aspect_x`` / ``_y``.
    matrix_world : (4, 4) array_like
        The camera object's ``matrix_world``.
    name : str
        Name of the returned camera.

    Returns
    -------
    Camera
        ``size = (W, H)``, ``K`` and ``(R, t)`` from the formulas of this module's docstring;
        zero distortion.
    """
    lens = _positive("lens", lens)
    sensor_width = _positive("sensor_width", sensor_width)
    sensor_height = _positive("sensor_height", sensor_height)
    ax = _positive("pixel_aspect_x", pixel_aspect_x)
    ay = _positive("pixel_aspect_y", pixel_aspect_y)
    if not (np.isfinite(shift_x) and np.isfinite(shift_y)):
        raise InputError(f"lens shift must be finite; got ({shift_x!r}, {shift_y!r})")
    W = int(resolution_x) * int(resolution_percentage) // 100
    H = int(resolution_y) * int(resolution_percentage) // 100
    if W <= 0 or H <= 0:
        raise InputError(
            f"rendered image would be {W} x {H} pixels (resolution {resolution_x} x "
            f"{resolution_y} at {resolution_percentage} %); use a positive resolution"
        )
    ycor = ay / ax
    fit = _fit(sensor_fit, ax * W, ay * H)
    sensor = sensor_height if sensor_fit == "VERTICAL" else sensor_width
    viewfac = W if fit == "HORIZONTAL" else ycor * H
    fx = lens * viewfac / sensor
    K = [
        [fx, 0.0, W / 2 - shift_x * viewfac - 0.5],
        [0.0, fx / ycor, H / 2 + shift_y * viewfac / ycor - 0.5],
        [0.0, 0.0, 1.0],
    ]
    R, t = matrix_world_to_extrinsics(matrix_world)
    return Camera(name, (W, H), K, np.zeros(5), R, t)


def camera_to_blender(
    camera: Camera,
    *,
    sensor_width: float = 36.0,
    sensor_height: float | None = None,
    sensor_fit: str = "AUTO",
    ignore_distortion: bool = False,
) -> dict:
    """Blender camera parameters that image exactly as ``camera`` (the inverse of
    :func:`blender_to_camera`).

    Parameters
    ----------
    camera : Camera
        Must have zero skew; its distortion must be zero unless ``ignore_distortion``.
    sensor_width : float
        Sensor width in mm to express the focal length against (Blender's default is 36).
    sensor_height : float, optional
        Sensor height in mm; defaults to the image's physical aspect,
        ``sensor_width * a_y H / (a_x W)``. Used for the focal length only with
        ``sensor_fit='VERTICAL'``.
    sensor_fit : {'AUTO', 'HORIZONTAL', 'VERTICAL'}
    ignore_distortion : bool
        Drop non-zero distortion (Blender cannot render it) instead of raising.

    Returns
    -------
    dict
        ``name, lens, sensor_width, sensor_height, sensor_fit, shift_x, shift_y,
        resolution_x, resolution_y, resolution_percentage, pixel_aspect_x, pixel_aspect_y``
        and ``matrix_world`` ``(4, 4)``: the keyword arguments of :func:`blender_to_camera`.
    """
    K = camera.K
    if K[0, 1] != 0:
        raise InputError(f"camera {camera.name!r} has skew {K[0, 1]}; Blender cameras have none")
    if np.any(camera.dist) and not ignore_distortion:
        raise InputError(
            f"camera {camera.name!r} has lens distortion {camera.dist.tolist()}, which a "
            "Blender camera cannot render; pass ignore_distortion=True to drop it"
        )
    W, H = camera.size
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    ycor = fx / fy
    ax, ay = (1.0, ycor) if ycor >= 1.0 else (1.0 / ycor, 1.0)
    sensor_width = _positive("sensor_width", sensor_width)
    if sensor_height is None:
        sensor_height = sensor_width * ay * H / (ax * W)
    sensor_height = _positive("sensor_height", sensor_height)
    fit = _fit(sensor_fit, ax * W, ay * H)
    sensor = sensor_height if sensor_fit == "VERTICAL" else sensor_width
    viewfac = W if fit == "HORIZONTAL" else ycor * H
    params = dict(
        name=camera.name,
        lens=fx * sensor / viewfac,
        sensor_width=sensor_width,
        sensor_height=sensor_height,
        sensor_fit=sensor_fit,
        shift_x=(W / 2 - 0.5 - cx) / viewfac,
        shift_y=(cy + 0.5 - H / 2) * ycor / viewfac,
        resolution_x=W,
        resolution_y=H,
        resolution_percentage=100,
        pixel_aspect_x=ax,
        pixel_aspect_y=ay,
        matrix_world=extrinsics_to_matrix_world(camera.R, camera.t),
    )
    _check_blender_ranges(params)
    return params


def _check_blender_ranges(p: dict) -> None:
    """Blender clamps silently; say so instead of handing it values it would change."""
    if p["lens"] < 1.0:
        raise InputError(
            f"camera {p['name']!r} would need a {p['lens']:.3g} mm lens, below Blender's "
            "1 mm minimum; choose a larger sensor_width"
        )
    if p["sensor_width"] < 1.0 or p["sensor_height"] < 1.0:
        raise InputError(
            f"camera {p['name']!r}: sensor {p['sensor_width']:.3g} x "
            f"{p['sensor_height']:.3g} mm is below Blender's 1 mm minimum; choose a larger one"
        )
    if max(abs(p["shift_x"]), abs(p["shift_y"])) > 10.0:
        raise InputError(
            f"camera {p['name']!r}: its principal point needs a lens shift of "
            f"({p['shift_x']:.3g}, {p['shift_y']:.3g}), beyond Blender's ±10"
        )
    if max(p["pixel_aspect_x"], p["pixel_aspect_y"]) > 200.0:
        raise InputError(
            f"camera {p['name']!r}: fx/fy needs a pixel aspect beyond Blender's maximum of 200"
        )
