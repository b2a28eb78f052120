"""The marker processor: a camera image in, sub-pixel marker centres out (paper sections 2–3).

The image makes one trip through the stage:

1. :mod:`.image` — the camera image as raw counts (8 to 16 bits, grey or colour);
2. :mod:`.components` — the front end, the pixel-rate stage: the image's components above
   the selection level, the isolated ones cut out as one stack of :mod:`.windows`, by the
   compiled scan (:mod:`.kernels.scan`) or, without numba, OpenCV's contours;
3. :mod:`.blobs` — the one back end: the blobs in three forms (the comparator's run-length
   :mod:`.segments`, the data selector's grey values of :mod:`.selection`, the windows),
   touching markers by the general path on crops (:mod:`.crops`);
4. :mod:`.processor` — :func:`detect_markers`: the blob filters (area, static-reflection
   :mod:`.masks`, border), one centre estimator of :mod:`.estimators` chosen by name, and
   the quality figures of :class:`MarkerImages`;
5. :mod:`.shape` — whole marker images only (not cut by an occluder, not merged), for
   recordings where the markers can be hidden by the body.
"""

from .estimators.registry import BINARY_ESTIMATORS, ESTIMATORS, estimator_names
from .image import GreyImage, as_grey
from .masks import StaticMask
from .processor import BlobContext, MarkerImages, detect_file, detect_markers
from .selection import SELECTION_MODES

__all__ = ["detect_markers", "detect_file", "MarkerImages", "BlobContext", "estimator_names", "ESTIMATORS",
           "BINARY_ESTIMATORS", "GreyImage", "as_grey", "StaticMask", "SELECTION_MODES"]
