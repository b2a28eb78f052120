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

from .. import jit
from ..errors import InputError
from .blobs import MAX_BLOBS, Blobs, blob_pixels, extract_blobs
from .components import row_pair_max
from .estimators.registry import BINARY_ESTIMATORS, resolve_estimator
from .image import GreyImage, as_grey, read_image
from .masks import StaticMask, blobs_hitting_mask
from .segments import Segments
from .selection import SELECTION_MODES, BlobPixels, default_level
from .windows import BlobWindows

__all__ = ["BlobContext", "MarkerImages", "detect_markers", "detect_file", "MAX_AREA",
           "MAX_EXTENT"]

#: Default blob size limits of :func:`detect_markers`: a marker image of more pixels above
#: the threshold, or wider or taller, is not a marker (a lamp, a window, a lit floor, a
#: wrong exposure) and is dropped before any grey value is read. A 25 mm marker 0.5 m
#: from a 1600-pixel camera of 60° field of view is about 70 px across (3 800 px); 5 000
#: px is a disk of radius 40 px, and 200 px leaves room for elongated (motion-blurred)
#: markers. Pass None for no limit.
MAX_AREA = 5000
MAX_EXTENT = 200

#: Why blobs were dropped, the keys of :attr:`MarkerImages.dropped`.
DROP_REASONS = ("oversized", "too_many", "small", "masked", "border", "round", "no_centre",
                "outside")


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
            self._other_modes[mode] = blob_pixels(
                self.image.data,
                self.segments,
                threshold=self.threshold,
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
    dropped : dict of str → int
        How many blobs were dropped, by reason (every key of :data:`DROP_REASONS`):
        ``oversized`` (above ``max_area`` or ``max_extent``), ``too_many`` (blobs of a frame
        with more than :data:`core.detect.blobs.MAX_BLOBS`), ``small`` (below ``min_area``),
        ``masked``, ``border``, ``round`` (below ``min_circularity``), ``no_centre`` (the
        estimator gave none), ``outside`` (the estimate fell outside the blob: off its
        box, or on no pixel of it above the threshold).
    """

    xy: np.ndarray
    quality: dict
    method: str
    threshold: float
    shape: tuple[int, int]
    notes: tuple[str, ...] = ()
    _volume: object = field(default=None, repr=False)
    dropped: dict = field(default_factory=lambda: dict.fromkeys(DROP_REASONS, 0))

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


def _empty(method, threshold, shape, notes, dropped=None):
    q = {"area": np.zeros(0, np.int64), "radius": np.zeros(0), "border": np.zeros(0, bool)}
    return MarkerImages(np.zeros((0, 2)), q, method, float(threshold), shape, tuple(notes), 0,
                        {**dict.fromkeys(DROP_REASONS, 0), **(dropped or {})})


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
    max_area: int | None = MAX_AREA,
    max_extent: int | None = MAX_EXTENT,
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
        from the background (given, or the median of a sparse sample of the frame) to the
        threshold and at least 3 noise σ above it, so that partly covered edge pixels are
        kept and the background is not (:func:`core.detect.selection.default_level`).
        Around a blob whose selection would flood past its surroundings the level is
        raised above the local background (:mod:`core.detect.crops`).
    background : float, optional
        Known background level (raw counts); default: estimated per blob.
    bits : int, optional
        Signal bit depth of integer images (see :func:`core.detect.image.as_grey`).
    min_area, max_area : int, optional
        Blob size limits in pixels above threshold; larger blobs are dropped before any
        grey value is read (default :data:`MAX_AREA`, 5 000 px; None: no limit).
    max_extent : int, optional
        Blobs wider or taller than this many pixels are dropped likewise (default
        :data:`MAX_EXTENT`, 200 px; None: no limit). The count of blobs dropped by the
        two limits is ``dropped["oversized"]`` of the result.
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

    threshold = _default_threshold(threshold, maximum) if threshold is None else float(threshold)
    if threshold is None:
        return _empty(method, 0.0, data.shape, ["the image is black: no markers"])
    if not np.isfinite(threshold):
        raise InputError(f"threshold must be a finite number; got {threshold}")
    saturated = _saturated(data, threshold, maximum)
    if saturated:
        return _empty(method, threshold, data.shape, [saturated])
    notes: list[str] = []
    dropped = dict.fromkeys(DROP_REASONS, 0)
    if selection_level is None:
        selection_level = default_level(data, threshold, background)
    selection_level = min(float(selection_level), threshold)
    binary = method in BINARY_ESTIMATORS
    blobs = extract_blobs(
        data,
        threshold=threshold,
        level=threshold if binary else selection_level,
        mode="above" if binary else selection,
        background=background,
        row_pairs=pairs,
        max_area=max_area,
        max_extent=max_extent,
    )
    if blobs.oversized:
        dropped["oversized"] = blobs.oversized
        limits = [f"larger than {max_area} px"] if max_area is not None else []
        limits += [f"wider or taller than {max_extent} px"] if max_extent is not None else []
        notes.append(f"{blobs.oversized} blob(s) {' or '.join(limits)} dropped (not markers: "
                     "a lamp, a window, a lit floor or a wrong exposure; see max_area, "
                     "max_extent)")
    if blobs.too_many:
        dropped["too_many"] = blobs.too_many
        notes.append(f"{blobs.too_many} blobs above the threshold {threshold:g}, more than "
                     f"{MAX_BLOBS}: noise, not markers; raise the threshold or reduce the "
                     "exposure")
    blobs = _filter_blobs(blobs, min_area, mask, drop_border, notes, dropped)
    if blobs.n_blobs == 0:
        if not notes:
            notes.append(f"no pixel is above the threshold {threshold:g}")
        return _empty(method, threshold, data.shape, notes, dropped)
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

    finite = np.isfinite(xy[:, 0]) & np.isfinite(xy[:, 1])
    inside = _inside_blobs(xy, blobs.boxes(), data, threshold)
    keep = finite & inside
    if min_circularity is not None and "circularity" in quality:
        keep &= quality["circularity"] >= min_circularity
        dropped["round"] = int(np.count_nonzero(quality["circularity"] < min_circularity))
        if dropped["round"]:
            notes.append(f"{dropped['round']} blob(s) below circularity {min_circularity:g} "
                         "dropped")
    dropped["no_centre"] = int(np.count_nonzero(~finite))
    if dropped["no_centre"]:
        notes.append(f"{dropped['no_centre']} blob(s) without a centre estimate dropped")
    dropped["outside"] = int(np.count_nonzero(finite & ~inside))
    if dropped["outside"]:
        notes.append(f"{dropped['outside']} blob(s) whose centre estimate fell outside the "
                     "blob dropped (irregular blobs: noise, touching markers or a threshold "
                     "near the background)")
    if not np.all(keep):
        xy = xy[keep]
        quality = {k: np.asarray(v)[keep] for k, v in quality.items()}
    notes.extend(_unrefined_note(method, quality))
    return MarkerImages(
        np.ascontiguousarray(xy, dtype=np.float64), quality, method, threshold,
        data.shape, tuple(notes), volume, dropped,
    )


def _unrefined_note(method, quality) -> list[str]:
    """The note on the markers an estimator with a per-frame budget of work
    (:mod:`core.detect.estimators.budget`) did not refine: quality ``fitted`` False."""
    if "fitted" not in quality:
        return []
    left = int(np.count_nonzero(~np.asarray(quality["fitted"], dtype=bool)))
    if not left:
        return []
    return [f"{left} marker(s) not refined by the '{method}' estimator: the frame's budget of "
            "work ran out (the frame holds many blobs: noise, a lamp or a lit floor; raise "
            "the threshold, or the option fit_budget: --fit-budget of primas detect); they "
            "keep the estimator's cheap centre, flagged fitted = 0 (the likeliest marker "
            "images were refined first)"]


def _default_threshold(threshold, maximum):
    """Half of the image's maximum (None for a black image)."""
    hi = maximum()
    return None if hi <= 0 else 0.5 * hi


def _saturated(data, threshold, maximum) -> str:
    """Why nothing can be found where every pixel holds one value above the threshold, or
    ''. A sparse sample's minimum tells most frames apart at once."""
    lo = float(data[::16, ::8].min())
    if lo <= threshold or lo != maximum() or float(data.min()) != lo:
        return ""
    return (f"every pixel is {lo:g}, above the threshold {threshold:g}: the image is "
            "saturated or the threshold too low; reduce exposure or raise the threshold")


def _inside_blobs(xy, boxes, data, threshold) -> np.ndarray:
    """``(N,)`` bool: each centre lies on its blob: within its comparator box ``(N, 4)``
    (pixel edges included, ``± 0.5`` px) and on a pixel above the threshold (one of the up
    to four pixels whose squares hold it, on an edge or a corner). A blob that reaches the
    image edge may have its centre beyond that edge (its box is open there); inside the
    image the same holds for it. NaN centres give False. (Within a box, a pixel above the
    threshold belongs to the blob unless two blobs' boxes interleave.)"""
    from .kernels import checks

    if jit.AVAILABLE:
        on = np.empty(len(xy), dtype=bool)
        checks.inside_blobs(np.ascontiguousarray(xy, dtype=np.float64), boxes, data,
                            float(threshold), on)
        return on
    h, w = data.shape
    lo = boxes[:, :2] - 0.5
    hi = boxes[:, 2:] + 0.5
    beyond = np.zeros(len(xy), bool)
    with np.errstate(invalid="ignore"):
        for axis, size in ((0, w), (1, h)):
            out = ((xy[:, axis] < -0.5) & (boxes[:, axis] == 0)) | (
                (xy[:, axis] > size - 0.5) & (boxes[:, 2 + axis] == size - 1))
            beyond |= out
            lo[out, axis], hi[out, axis] = -np.inf, np.inf
        inside = np.all((xy >= lo) & (xy <= hi), axis=1)
    on = np.zeros(len(xy), bool)
    if not inside.any():
        return inside
    x, y = xy[inside, 0], xy[inside, 1]
    clip_x = np.clip(x, 0, w - 1)
    clip_y = np.clip(y, 0, h - 1)
    hit = np.zeros(len(x), bool)
    for cx in (np.floor(clip_x + 0.5), np.ceil(clip_x - 0.5)):
        for cy in (np.floor(clip_y + 0.5), np.ceil(clip_y - 0.5)):
            c = np.clip(cx, 0, w - 1).astype(np.int64)
            r = np.clip(cy, 0, h - 1).astype(np.int64)
            hit |= data[r, c] > threshold
    on[inside] = hit | beyond[inside]
    return on


def _filter_blobs(blobs: Blobs, min_area, mask, drop_border, notes, dropped) -> Blobs:
    """Apply the blob filters, noting what they dropped."""
    if blobs.n_blobs == 0 or not ((min_area and min_area > 1) or mask is not None or drop_border):
        return blobs
    keep = np.ones(blobs.n_blobs, dtype=bool)
    area = blobs.areas()
    if min_area and min_area > 1:
        small = area < min_area
        dropped["small"] = int(small.sum())
        if small.any():
            notes.append(f"{int(small.sum())} blob(s) smaller than {min_area} px dropped")
        keep &= ~small
    if mask is not None:
        hit = blobs_hitting_mask(blobs.segments, mask)
        dropped["masked"] = int(hit.sum())
        if hit.any():
            notes.append(f"{int(hit.sum())} blob(s) on masked static reflections dropped")
        keep &= ~hit
    if drop_border:
        edge = blobs.touches_border()
        dropped["border"] = int(edge.sum())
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
