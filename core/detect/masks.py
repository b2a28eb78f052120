"""Masks of static reflections, learnt from frames of the empty capture volume.

Real systems see bright things that are not markers: lamps, shiny screws, the other
cameras' strobes. Recording a few frames of the empty volume and masking every pixel that
was above the threshold in any of them (grown by a margin, since a reflection flickers
and blooms) removes them: :func:`core.detect.detect_markers` drops every blob that
overlaps the mask (``mask=``). A real marker that passes over a masked pixel is dropped
in that frame too; keep the margin small.

The other filters real systems have — minimum and maximum blob area, minimum
circularity, dropping blobs on the image border — are arguments of
:func:`~core.detect.detect_markers`.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import FileFormatError, ImageError, InputError
from ..formats.files import read_bytes
from .image import as_grey
from .segments import Segments

__all__ = ["StaticMask", "mask_row_cumsum"]

_NPZ_VERSION = 1


@dataclass(frozen=True, eq=False)
class StaticMask:
    """Pixels of static reflections of one camera.

    Attributes
    ----------
    pixels : (H, W) bool
        True where a static reflection was seen (after growing).
    row_cumsum : (H, W + 1) int32
        Row-wise cumulative sums of ``pixels`` with a leading zero column, so that the
        number of masked pixels in columns ``a..b`` of row ``y`` is
        ``row_cumsum[y, b + 1] - row_cumsum[y, a]`` (what ``detect_markers`` uses).
    """

    pixels: np.ndarray
    row_cumsum: np.ndarray

    @classmethod
    def from_pixels(cls, pixels) -> StaticMask:
        """A mask from an ``(H, W)`` boolean array (nonzero = masked)."""
        arr = np.asarray(pixels)
        if arr.ndim != 2 or arr.size == 0:
            raise InputError(f"mask pixels must be a non-empty (H, W) array; got shape {arr.shape}")
        if arr.dtype.kind not in "biuf":
            raise InputError(f"mask pixels must be boolean or numbers; got dtype {arr.dtype}")
        pixels = np.ascontiguousarray(arr != 0)
        pixels.setflags(write=False)
        csum = mask_row_cumsum(pixels)
        csum.setflags(write=False)
        return cls(pixels, csum)

    @classmethod
    def learn(cls, frames, *, threshold: float | None = None, grow: int = 2,
              channel_order: str = "rgb") -> StaticMask:
        """Learn the mask from frames of the empty volume.

        Parameters
        ----------
        frames : sequence of (H, W) or (H, W, 3) images, or an (F, H, W) array
            Frames of one camera with no markers in view (any dtype
            :func:`core.detect.image.as_grey` accepts).
        threshold : float, optional
            Level in raw counts: a pixel is a reflection where it is above it in any frame.
            Use the threshold you detect with. Default: half the images' full scale
            (127.5 for 8-bit, 0.5 for float images).
        grow : int
            Margin in pixels: the reflection pixels are dilated by a
            ``(2 grow + 1) × (2 grow + 1)`` square (every pixel within Chebyshev distance
            ``grow``).
        channel_order : {"rgb", "bgr"}
            Of colour frames (OpenCV reads BGR).

        Returns
        -------
        StaticMask
        """
        if isinstance(frames, np.ndarray) and frames.ndim == 2:
            raise InputError(
                f"frames must be a sequence of images; got one image of shape {frames.shape} "
                "(wrap it in a list)"
            )
        if isinstance(grow, bool) or not isinstance(grow, (int, np.integer)) or grow < 0:
            raise InputError(f"grow must be a non-negative integer (pixels); got {grow!r}")
        if threshold is not None and not np.isfinite(threshold):
            raise InputError(f"threshold must be a finite number; got {threshold}")
        seen = None
        count = 0
        for frame in frames:
            grey = as_grey(frame, channel_order=channel_order)
            level = 0.5 * grey.full_scale if threshold is None else float(threshold)
            if seen is None:
                seen = np.zeros(grey.shape, dtype=bool)
            elif grey.shape != seen.shape:
                raise ImageError(
                    f"frame {count} has shape {grey.shape} but frame 0 has {seen.shape}; "
                    "learn a mask from frames of one camera"
                )
            seen |= grey.data > level
            count += 1
        if seen is None:
            raise InputError("no frames given; record a few frames of the empty volume")
        if grow > 0 and seen.any():
            kernel = np.ones((2 * grow + 1, 2 * grow + 1), dtype=np.uint8)
            seen = cv2.dilate(seen.view(np.uint8), kernel).astype(bool)
        return cls.from_pixels(seen)

    @property
    def shape(self) -> tuple[int, int]:
        return self.pixels.shape

    @property
    def n_pixels(self) -> int:
        """Number of masked pixels."""
        return int(self.row_cumsum[:, -1].sum())

    def save(self, path) -> Path:
        """Write the mask: ``.png`` (8-bit, 255 = masked) or ``.npz`` (bit-packed)."""
        path = Path(path)
        if path.suffix.lower() == ".png":
            if not cv2.imwrite(str(path), self.pixels.view(np.uint8) * np.uint8(255)):
                raise FileFormatError(f"could not write the mask to {path}; check the folder exists")
        elif path.suffix.lower() == ".npz":
            np.savez_compressed(
                path, version=np.int64(_NPZ_VERSION), shape=np.array(self.shape, dtype=np.int64),
                bits=np.packbits(self.pixels, axis=None),
            )
        else:
            raise InputError(f"mask file must end in .png or .npz; got {path.name!r}")
        return path

    @classmethod
    def load(cls, path) -> StaticMask:
        """Read a mask written by :meth:`save` (a PNG: any nonzero pixel is masked).

        Raises
        ------
        InputError
            The name does not end in ``.png`` or ``.npz``; the file does not exist, is a
            folder or cannot be read (see :mod:`core.formats.files`).
        FileFormatError
            Not a PNG image, or not a PRIMAS ``.npz`` mask (a key missing, another
            version, truncated bits).
        """
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix not in (".png", ".npz"):
            raise InputError(f"mask file must end in .png or .npz; got {path.name!r}")
        data = read_bytes(path, "mask file", hint="learn one with StaticMask.learn")
        if suffix == ".png":
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE) if data \
                else None
            if img is None:
                raise FileFormatError(f"mask file {path} is not a readable PNG image")
            return cls.from_pixels(img)
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                version, shape, bits = int(z["version"]), tuple(int(v) for v in z["shape"]), z["bits"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise FileFormatError(f"mask file {path} is not a PRIMAS mask (.npz): {exc}") from None
        if version != _NPZ_VERSION:
            raise FileFormatError(f"mask file {path} has version {version}; expected {_NPZ_VERSION}")
        if len(shape) != 2 or min(shape) < 1 or bits.dtype != np.uint8 or bits.size * 8 < shape[0] * shape[1]:
            raise FileFormatError(f"mask file {path} is truncated or malformed (shape {shape})")
        pixels = np.unpackbits(bits, count=shape[0] * shape[1]).reshape(shape)
        return cls.from_pixels(pixels)


def blobs_hitting_mask(segments: Segments, mask) -> np.ndarray:
    csum = getattr(mask, "row_cumsum", None)
    if csum is None:
        csum = mask_row_cumsum(np.asarray(mask, dtype=bool))
    if csum.shape != (segments.shape[0], segments.shape[1] + 1):
        raise InputError(
            f"mask has shape {csum.shape[0]}x{csum.shape[1] - 1} but the image is "
            f"{segments.shape[0]}x{segments.shape[1]}; learn the mask from frames of this camera"
        )
    # row-wise cumulative sums give the masked count inside every run in O(1)
    per_run = csum[segments.y, segments.x2 + 1] - csum[segments.y, segments.x1]
    hits = np.bincount(segments.blob, weights=per_run, minlength=segments.n_blobs)
    return hits > 0


def mask_row_cumsum(pixels: np.ndarray) -> np.ndarray:
    """``(H, W + 1)`` int32 row-wise cumulative sums of a boolean mask (leading zero column)."""
    out = np.zeros((pixels.shape[0], pixels.shape[1] + 1), dtype=np.int32)
    np.cumsum(pixels, axis=1, dtype=np.int32, out=out[:, 1:])
    return out
