"""Camera calibration: the shared bundle adjustment, DLT, plate (SMAC) and quality figures.

- :mod:`.bundle` — :class:`Bundle` (cameras with named parameter groups, free points,
  rigid objects with per-frame poses, robust loss, outlier rejection);
- :mod:`.dlt` — classical and Hatze's modified DLT, :func:`calibrate_dlt`;
- :mod:`.grid` — the plate's marker grid and the ordering of unidentified blobs;
- :mod:`.plate` — :func:`calibrate_plate` (SMAC);
- :mod:`.report` — the quality figures stored in ``CameraSet.metadata``.
"""

from .bundle import GROUPS, Bundle, BundleResult
from .dlt import calibrate_dlt
from .grid import GridOrderError, order_grid, plate_coordinates
from .plate import calibrate_plate
from .report import quality_metadata, summary, triangulate

__all__ = [
    "GROUPS",
    "Bundle",
    "BundleResult",
    "GridOrderError",
    "calibrate_dlt",
    "calibrate_plate",
    "order_grid",
    "plate_coordinates",
    "quality_metadata",
    "summary",
    "triangulate",
]
