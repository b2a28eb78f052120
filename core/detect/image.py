"""Camera images as the marker processor accepts them.

A camera image is a 2-D array ``(H, W)`` of grey values: 8- or 16-bit unsigned integers
(with any signal bit depth up to the container's, e.g. 10- or 12-bit data in ``uint16``),
booleans (a 1-bit comparator image) or finite floats. Colour images ``(H, W, 3|4)`` are
converted to grey with the Rec. 601 luma weights (channel order RGB; for OpenCV's BGR the
weights are mirrored by passing ``channel_order="bgr"``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import FileFormatError, ImageError
from ..formats.files import read_bytes

__all__ = ["GreyImage", "as_grey", "read_image"]

_LUMA_RGB = np.array([0.299, 0.587, 0.114])


@dataclass(frozen=True, eq=False)
class GreyImage:
    """A validated grey image.

    Attributes
    ----------
    data : (H, W) ndarray
        uint8, uint16 or float32/float64 grey values (raw counts, not rescaled).
    full_scale : float
        The largest value the signal can take (``2**bits - 1`` for integer data, 1.0 for
        floats and booleans).
    bits : int or None
        Signal bit depth where known.
    """

    data: np.ndarray
    full_scale: float
    bits: int | None

    @property
    def shape(self) -> tuple[int, int]:
        return self.data.shape


def as_grey(image, *, bits: int | None = None, channel_order: str = "rgb") -> GreyImage:
    """Validate a camera image and return it as a :class:`GreyImage`.

    Parameters
    ----------
    image : array_like, shape (H, W), (H, W, 1), (H, W, 3) or (H, W, 4)
        uint8, uint16, bool or float grey or colour values.
    bits : int, optional
        Signal bit depth (1–16) for integer images whose signal does not fill the
        container (e.g. 12-bit data in uint16). Default: the container's depth.
    channel_order : {"rgb", "bgr"}
        Channel order of colour images.

    Raises
    ------
    ImageError
        Empty, wrongly shaped, wrongly typed or non-finite images, and values above the
        declared bit depth.
    """
    if isinstance(image, GreyImage):
        return image
    arr = np.asarray(image)
    if arr.dtype == object or arr.dtype.kind not in "biuf":
        raise ImageError(
            f"camera image must hold numbers (uint8, uint16, bool or float); got dtype {arr.dtype}"
        )
    if arr.ndim == 3 and arr.shape[2] in (1, 3, 4):
        arr = _to_grey(arr, channel_order)
    if arr.ndim != 2:
        raise ImageError(
            f"camera image must have shape (H, W) or (H, W, 3); got shape {np.shape(image)}"
        )
    if arr.size == 0:
        raise ImageError(f"camera image is empty (shape {arr.shape}); pass a frame with pixels")
    if arr.dtype == bool:
        return GreyImage(arr.view(np.uint8), 1.0, 1)
    if arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)):
            n = int(np.count_nonzero(~np.isfinite(arr)))
            raise ImageError(
                f"camera image has {n} NaN or infinite pixel values; replace them (e.g. with 0) "
                "before detection"
            )
        data = arr if arr.dtype in (np.float32, np.float64) else arr.astype(np.float32)
        return GreyImage(data, 1.0 if bits is None else float(2**bits - 1), bits)
    # integers
    if arr.dtype.kind == "i":
        if arr.min() < 0:
            raise ImageError("camera image has negative values; pass unsigned grey values")
        arr = arr.astype(np.uint16 if arr.max() > 255 else np.uint8)
    if arr.dtype.itemsize > 2:
        if arr.max() > 65535:
            raise ImageError(
                f"camera image values exceed 16 bits (max {arr.max()}); scale them to uint16"
            )
        arr = arr.astype(np.uint16)
    container = arr.dtype.itemsize * 8
    if bits is None:
        bits = container
    if not 1 <= bits <= container:
        raise ImageError(f"bits must be between 1 and {container} for {arr.dtype} images; got {bits}")
    top = 2**bits - 1
    if bits < container and arr.max() > top:
        raise ImageError(
            f"camera image has values up to {arr.max()}, above the declared {bits}-bit range "
            f"(max {top}); pass the right bits= or leave it out"
        )
    return GreyImage(np.ascontiguousarray(arr), float(top), bits)


def _to_grey(arr: np.ndarray, channel_order: str) -> np.ndarray:
    if arr.shape[2] == 1:
        return arr[:, :, 0]
    if channel_order not in ("rgb", "bgr"):
        raise ImageError(f"channel_order must be 'rgb' or 'bgr'; got {channel_order!r}")
    weights = _LUMA_RGB if channel_order == "rgb" else _LUMA_RGB[::-1]
    if arr.dtype in (np.uint8, np.uint16, np.float32, np.float64):
        # one pass in OpenCV (rounded to the nearest count for integers), no float copy of
        # the frame; an alpha channel weighs 0
        matrix = np.zeros((1, arr.shape[2]))
        matrix[0, :3] = weights
        return cv2.transform(np.ascontiguousarray(arr), matrix)
    grey = arr[:, :, :3].astype(np.float64) @ weights
    if arr.dtype.kind in "ui":
        return np.rint(grey).astype(arr.dtype)
    if arr.dtype == bool:
        return grey > 0.5
    return grey.astype(arr.dtype)


def read_image(path, *, what: str = "image file", hint: str = "") -> np.ndarray:
    """Read an image file unchanged (8/16-bit, grey or BGR colour) with OpenCV.

    Parameters
    ----------
    path : str or os.PathLike
    what : str
        What the file is, for the errors (e.g. ``"rendered image"``).
    hint : str
        What to do when the file does not exist (default: give a PNG or TIFF image).

    Returns
    -------
    (H, W) or (H, W, C) ndarray
        As :func:`cv2.imread` with ``IMREAD_UNCHANGED`` (uint8 or uint16).

    Raises
    ------
    InputError
        The file does not exist, is a folder or cannot be read (see
        :mod:`core.formats.files`).
    FileFormatError
        OpenCV cannot decode it as an image.
    """
    p = Path(path)
    data = read_bytes(p, what, hint=hint or "give the path of a PNG or TIFF image")
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    if image is None:
        raise FileFormatError(f"cannot read {what} {p} as an image; give a PNG, TIFF or other "
                              "file OpenCV reads")
    return image
