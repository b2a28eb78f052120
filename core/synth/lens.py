"""Lens distortion for ideal renders: Blender's camera is a pinhole, real lenses are not.

A distorted camera image is made from an ideal (pinhole) render of the same focal length,
padded so that the whole distorted field is inside it and optionally *oversampled* (``s``
times the resolution): output pixel ``q`` is the mean, over ``s × s`` sub-pixel points
``q + o`` of its area, of the ideal render sampled bilinearly at ``undistort(q + o)``
(:meth:`core.camera.Camera.undistort`). That approximates the pixel's area integral over the
distorted scene; ``s = 1`` is a plain ``cv2.remap``.

Measured effect on blob centres (exact disks of radius 3.5 px, k1 = −0.15, k2 = 0.05,
640 × 480, weighted centroid, against the distorted disk centre; without remapping the
same disks give 0.0038 px RMS): ``s = 1`` 0.021 px RMS (bilinear interpolation of
box-filtered pixels aliases; cubic 0.025, Lanczos-4 0.014), ``s = 2`` 0.0073 px, ``s = 3``
0.0060 px, ``s = 4`` 0.0052 px. See ``docs/render-settings.md``.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..camera.model import Camera
from ..errors import InputError

__all__ = ["distortion_padding", "padded_camera", "distortion_maps", "apply_distortion"]


def distortion_padding(cameras, *, limit: float = 0.5) -> tuple[int, int]:
    """Extra pixels ``(px, py)`` on each side of an ideal render so that every pixel of the
    distorted images maps inside it (``(0, 0)`` without distortion).

    The border pixels of each distorted image are undistorted; the padding covers the
    farthest of them plus 2 px for the interpolation. More than ``limit`` of the image size
    per side is refused (a lens that strong wastes most of the render).
    """
    px = py = 0
    for cam in cameras:
        if not np.any(cam.dist):
            continue
        w, h = cam.size
        xs, ys = np.arange(w, dtype=float), np.arange(h, dtype=float)
        border = np.concatenate([np.column_stack([xs, np.zeros(w)]),
                                 np.column_stack([xs, np.full(w, h - 1.0)]),
                                 np.column_stack([np.zeros(h), ys]),
                                 np.column_stack([np.full(h, w - 1.0), ys])])
        ideal = cam.undistort(border)
        if np.isnan(ideal).any():
            raise InputError(f"camera {cam.name!r}: its distortion {cam.dist.tolist()} cannot be "
                             "inverted at the image border; use a milder lens")
        need = np.maximum(-ideal.min(axis=0), ideal.max(axis=0) - (w - 1, h - 1)) + 2
        px, py = max(px, int(np.ceil(need[0]))), max(py, int(np.ceil(need[1])))
        if px > limit * w or py > limit * h:
            raise InputError(f"camera {cam.name!r}: distortion {cam.dist.tolist()} needs a render "
                             f"padded by {px} x {py} px per side; use a milder lens")
    return px, py


def padded_camera(camera: Camera, padding, oversample: int = 1) -> Camera:
    """The ideal (distortion-free) camera to render for ``camera``: the image grown by
    ``padding = (px, py)`` on every side, then scaled by ``oversample`` (focal lengths and
    size times ``s``; pixel ``x`` of ``camera``'s ideal image is ``(x + p + 0.5) s − 0.5``)."""
    s = int(oversample)
    if s < 1:
        raise InputError(f"oversample must be a positive integer; got {oversample!r}")
    px, py = int(padding[0]), int(padding[1])
    K = camera.K.copy()
    K[0, 2], K[1, 2] = (K[0, 2] + px + 0.5) * s - 0.5, (K[1, 2] + py + 0.5) * s - 0.5
    K[:2, :2] *= s
    w, h = camera.size
    return camera.replace(size=((w + 2 * px) * s, (h + 2 * py) * s), K=K, dist=np.zeros(5))


def distortion_maps(camera: Camera, padding, oversample: int = 1) -> list:
    """``cv2.remap`` maps, ``s²`` pairs of ``(H, W)`` float32: for each sub-pixel offset,
    where every pixel of ``camera``'s distorted image samples the :func:`padded_camera`
    render."""
    w, h = camera.size
    s = int(oversample)
    maps = []
    for i in range(s):
        for j in range(s):
            u, v = np.meshgrid(np.arange(w) + (i + 0.5) / s - 0.5,
                               np.arange(h) + (j + 0.5) / s - 0.5)
            ideal = camera.undistort(np.column_stack([u.ravel(), v.ravel()]))
            mx = (ideal[:, 0] + padding[0] + 0.5) * s - 0.5
            my = (ideal[:, 1] + padding[1] + 0.5) * s - 0.5
            maps.append((mx.reshape(h, w).astype(np.float32), my.reshape(h, w).astype(np.float32)))
    return maps


def apply_distortion(ideal_image, maps) -> np.ndarray:
    """The distorted image ``(H, W)`` float32 from an ideal render and its
    :func:`distortion_maps` (mean of the bilinear samples; black outside the render)."""
    src = np.asarray(ideal_image, dtype=np.float32)
    out = np.zeros(maps[0][0].shape, np.float32)
    for mx, my in maps:
        out += cv2.remap(src, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=0.0)
    return out / len(maps)
