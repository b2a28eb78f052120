"""Marker centre estimation: from a camera image to sub-pixel marker centres.

:func:`detect_markers` runs the marker processor of the paper (sections 2–3): the
comparator threshold splits each line into run-length segments, segments are grouped into
blobs (marker images), optional filters drop what is not a marker, and one *centre
estimator*, chosen by name, turns each blob into a sub-pixel centre plus quality figures.

Estimators (see :data:`ESTIMATORS`)
-----------------------------------
Binary (1-bit, from the segments alone): ``centroid`` (equation (1)), ``circle``,
``bewri``, ``ring``. Grey-scale (from the selected grey values): ``weighted``,
``weighted-boundary``, ``interpolated``, ``interpolated-rows``, ``model``.

Adding an estimator is one function ``f(ctx: BlobContext) -> (xy, quality)`` in a module
of this package and one line in :data:`ESTIMATORS`.
"""


from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from .blobs import Blobs, extract_blobs
from .components import row_pair_max
from .estimators.registry import BINARY_ESTIMATORS, resolve_estimator
from .image import GreyImage, as_grey, read_image
from .masks import StaticMask, blobs_hitting_mask
from .segments import Segments
from .selection import SELECTION_MODES, BlobPixels, select_pixels
from .windows import BlobWindows

__all__ = ["BlobContext", "MarkerImages", "detect_markers", "detect_file"]


@dataclass(eq=False)
class BlobContext:
    """Everything an estimator may use for one image; each form is built on demand.

    Attributes
    ----------
    image : GreyImage
    blobs : Blobs
        The blobs to estimate (after filtering), in three forms: ``segments``,
        ``pixels(mode)`` and ``windows()``.
    threshold : float
        Comparator level (raw counts).
    selection_level : float
        Low level for the grey-value selection (raw counts).
    selection : str
        Data-selector mode (see :mod:`core.detect.selection`).
    background : float or None
        Known background level (raw counts), or None to estimate it per blob.
    options : dict
        Estimator-specific keyword options.
    """

    image: GreyImage
    blobs: Blobs
    threshold: float
    selection_level: float
    selection: str = "neighbours"
    background: float | None = None
    options: dict = field(default_factory=dict)
    _other_modes: dict = field(default_factory=dict, repr=False)

    @property
    def segments(self) -> Segments:
        """Comparator segments of the blobs."""
        return self.blobs.segments

    @property
    def n_blobs(self) -> int:
        return self.blobs.n_blobs

    def pixels(self, mode: str | None = None) -> BlobPixels:
        """Selected grey pixels of every blob (cached per mode)."""
        mode = mode or self.selection
        if mode == self.blobs.mode:
            return self.blobs.pixels
        if mode not in self._other_modes:
            self._other_modes[mode] = select_pixels(
                self.image.data,
                self.segments,
                level=self.selection_level,
                mode=mode,
                background=self.background,
            )
        return self._other_modes[mode]

    def windows(self) -> list[BlobWindows]:
        """The blobs as dense windows (for the selection mode of the context)."""
        return self.blobs.windows

    @property
    def windows_native(self) -> bool:
        """True when the blobs, or most of them, were cut out as windows in one pass:
        :meth:`windows` is then the cheapest form (:meth:`pixels` is derived from it; on
        the general path it is the other way round)."""
        return self.blobs.windows_native


@dataclass(frozen=True, eq=False)
class MarkerImages:
    """The marker images found in one camera image.

    Attributes
    ----------
    xy : (N, 2) float64
        Sub-pixel centres (x right, y down, centre of the top-left pixel at (0, 0)).
    quality : dict of str → (N,) ndarray
        Per-marker figures: always ``area`` (pixels above threshold), ``radius``
        (``sqrt(area/π)``), ``border`` (blob touches the image edge); estimators add their
        own (e.g. ``circularity``, ``distortion``, ``residual``).
    method : str
    threshold : float
    shape : (int, int)
        Image ``(H, W)``.
    bytes_per_frame : int
        Data volume the camera sends for the frame: the segments (and the selected grey
        values, for grey estimators); computed on first access.
    notes : tuple of str
        Why markers were dropped or nothing was found, for the user.
    """

    xy: np.ndarray
    quality: dict
    method: str
    threshold: float
    shape: tuple[int, int]
    notes: tuple[str, ...] = ()
    _volume: object = field(default=None, repr=False)

    @property
    def bytes_per_frame(self) -> int:
        v = self._volume
        if callable(v):
            v = int(v())
            object.__setattr__(self, "_volume", v)
        return int(v or 0)

    def __len__(self) -> int:
        return len(self.xy)

    def columns(self) -> list[str]:
        """CSV column names: ``x, y``, the common quality figures, then the estimator's."""
        common = [k for k in ("area", "radius", "border") if k in self.quality]
        return ["x", "y", *common, *(k for k in self.quality if k not in common)]

    def to_csv(self) -> str:
        """The markers as CSV text, header first, one row per marker."""
        names = self.columns()
        cols = [np.asarray(self.quality[k]) for k in names[2:]]
        lines = [",".join(names)]
        for i, (x, y) in enumerate(self.xy):
            lines.append(",".join([f"{x:.4f}", f"{y:.4f}", *(_csv_value(c[i]) for c in cols)]))
        return "\n".join(lines) + "\n"


def _csv_value(value) -> str:
    if isinstance(value, (bool, np.bool_, int, np.integer)):
        return str(int(value))
    return f"{float(value):.6g}"


def _empty(method, threshold, shape, notes):
    q = {"area": np.zeros(0, np.int64), "radius": np.zeros(0), "border": np.zeros(0, bool)}
    return MarkerImages(np.zeros((0, 2)), q, method, float(threshold), shape, tuple(notes), 0)


def detect_markers(
    image,
    *,
    threshold: float | None = None,
    method: str = "interpolated",
    selection: str = "neighbours",
    selection_level: float | None = None,
    background: float | None = None,
    bits: int | None = None,
    min_area: int = 1,
    max_area: int | None = None,
    min_circularity: float | None = None,
    mask=None,
    drop_border: bool = False,
    **options,
) -> MarkerImages:
    """Find the marker images in a camera image and estimate their centres.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) array_like
        uint8/uint16/bool/float grey or colour image (see :func:`core.detect.image.as_grey`).
    threshold : float, optional
        Comparator level in the image's raw counts; a pixel is part of a blob when its
        value is above it. Default: half of the image's maximum.
    method : str
        Centre estimator, one of :data:`ESTIMATORS`.
    selection : {"above", "neighbours", "boundary"}
        Data-selector mode for the grey estimators (:mod:`core.detect.selection`).
    selection_level : float, optional
        Low level for selecting grey values, raw counts. Default: a quarter of the way
        from the background (given, or the image minimum) to the threshold, so that
        partly covered edge pixels are kept.
    background : float, optional
        Known background level (raw counts); default: estimated per blob.
    bits : int, optional
        Signal bit depth of integer images (see :func:`core.detect.image.as_grey`).
    min_area, max_area : int, optional
        Blob size limits in pixels above threshold.
    min_circularity : float, optional
        Drop markers whose ``circularity`` quality (1 for a perfect disk) is below this.
    mask : StaticMask or (H, W) bool array, optional
        Pixels of static reflections; blobs that overlap them are dropped.
    drop_border : bool
        Drop blobs that touch the image edge (their centres are biased).
    **options
        Estimator-specific options (e.g. ``crossing_level`` for ``interpolated``).

    Returns
    -------
    MarkerImages
    """
    grey = as_grey(image, bits=bits)
    data = grey.data
    if selection not in SELECTION_MODES:
        raise InputError(f"selection must be one of {SELECTION_MODES}; got {selection!r}")
    estimate = resolve_estimator(method)
    # the maximum is only needed for the default threshold or a sample minimum above the
    # threshold; the row-pair maximum halves its search (reductions over flat data and
    # over rows first are several times faster here), and extract_blobs may reuse it
    pairs = row_pair_max(data) if threshold is None else None

    def maximum():
        return float(np.maximum.reduce((data if pairs is None else pairs).ravel()))

    # the background reference for the default selection level: the minimum of a sparse
    # sample (every 8th row, every 4th column of those rows' minima)
    lo = float(np.minimum.reduce(data[::8], axis=0)[::4].min())
    hi = None
    if threshold is None:
        hi = maximum()
        if hi <= 0:
            return _empty(method, 0.0, data.shape, ["the image is black: no markers"])
        threshold = 0.5 * hi
    threshold = float(threshold)
    if not np.isfinite(threshold):
        raise InputError(f"threshold must be a finite number; got {threshold}")
    if lo > threshold and lo == (maximum() if hi is None else hi) and float(data.min()) == lo:
        return _empty(
            method, threshold, data.shape,
            [f"every pixel is {lo:g}, above the threshold {threshold:g}: the image is "
             "saturated or the threshold too low; reduce exposure or raise the threshold"],
        )
    notes: list[str] = []
    if selection_level is None:
        base = lo if background is None else float(background)
        selection_level = base + 0.25 * (threshold - base)
    selection_level = min(float(selection_level), threshold)
    binary = method in BINARY_ESTIMATORS
    blobs = extract_blobs(
        data,
        threshold=threshold,
        level=threshold if binary else selection_level,
        mode="above" if binary else selection,
        background=background,
        row_pairs=pairs,
    )
    blobs = _filter_blobs(blobs, min_area, max_area, mask, drop_border, notes)
    if blobs.n_blobs == 0:
        if not notes:
            notes.append(f"no pixel is above the threshold {threshold:g}")
        return _empty(method, threshold, data.shape, notes)
    ctx = BlobContext(grey, blobs, threshold, selection_level, selection, background, options)
    xy, quality = estimate(ctx)
    area = blobs.areas()
    quality = {
        "area": area,
        "radius": np.sqrt(area / np.pi),
        "border": blobs.touches_border(),
        **quality,
    }
    value_bytes = 1 if data.dtype == np.uint8 else 2

    def volume():
        return blobs.bytes_per_frame(grey=not binary, value_bytes=value_bytes)

    keep = np.isfinite(xy[:, 0]) & np.isfinite(xy[:, 1])
    if min_circularity is not None and "circularity" in quality:
        keep &= quality["circularity"] >= min_circularity
        n_round = int(np.count_nonzero(quality["circularity"] < min_circularity))
        if n_round:
            notes.append(f"{n_round} blob(s) below circularity {min_circularity:g} dropped")
    if not np.all(keep):
        n_bad = int(np.count_nonzero(~np.all(np.isfinite(xy), axis=1)))
        if n_bad:
            notes.append(f"{n_bad} blob(s) without a centre estimate dropped")
        xy = xy[keep]
        quality = {k: np.asarray(v)[keep] for k, v in quality.items()}
    return MarkerImages(
        np.ascontiguousarray(xy, dtype=np.float64), quality, method, threshold,
        data.shape, tuple(notes), volume,
    )


def _filter_blobs(blobs: Blobs, min_area, max_area, mask, drop_border, notes) -> Blobs:
    """Apply the blob filters, noting what they dropped."""
    if blobs.n_blobs == 0 or not (
        (min_area and min_area > 1) or max_area is not None or mask is not None or drop_border
    ):
        return blobs
    keep = np.ones(blobs.n_blobs, dtype=bool)
    area = blobs.areas()
    if min_area and min_area > 1:
        small = area < min_area
        if small.any():
            notes.append(f"{int(small.sum())} blob(s) smaller than {min_area} px dropped")
        keep &= ~small
    if max_area is not None:
        big = area > max_area
        if big.any():
            notes.append(f"{int(big.sum())} blob(s) larger than {max_area} px dropped")
        keep &= ~big
    if mask is not None:
        hit = blobs_hitting_mask(blobs.segments, mask)
        if hit.any():
            notes.append(f"{int(hit.sum())} blob(s) on masked static reflections dropped")
        keep &= ~hit
    if drop_border:
        edge = blobs.touches_border()
        if edge.any():
            notes.append(f"{int(edge.sum())} blob(s) touching the image edge dropped")
        keep &= ~edge
    return blobs if keep.all() else blobs.select(keep)


def detect_file(path, *, bits: int | None = None, mask=None, **options):
    """Marker centres of one camera image file.

    Parameters
    ----------
    path : path
        8/16-bit grey or colour image (PNG, TIFF, ... anything OpenCV reads; colour in
        OpenCV's BGR order).
    bits : int, optional
        Signal bit depth of integer images (see :func:`core.detect.image.as_grey`).
    mask : path, optional
        Static-reflection mask of this camera (``.npz`` or ``.png``,
        :meth:`core.detect.masks.StaticMask.load`).
    **options
        Of :func:`core.detect.detect_markers` (``threshold`` in raw counts, ``method``, ...).

    Returns
    -------
    MarkerImages
    """
    grey = as_grey(read_image(path), bits=bits, channel_order="bgr")
    return detect_markers(grey, mask=StaticMask.load(mask) if mask else None, **options)
