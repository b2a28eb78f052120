"""Camera calibration: the shared bundle adjustment, the methods and their quality figures.

- :mod:`.api` — one keyword-only function per method (``dlt``, ``plate``, ``ball``,
  ``stick``, ``link``, ``floor``), :func:`calibrate` by name and :func:`calibrate_files`
  (observation files in, calibration file out), as ``primas calibrate`` and the Calibration
  panel run them; :mod:`.settings` reads their settings;
- :mod:`.bundle` — :class:`Bundle` (cameras with named parameter groups, free points,
  rigid objects with per-frame poses, robust loss, outlier rejection);
- :mod:`.dlt` — classical and Hatze's modified DLT, :func:`calibrate_dlt`;
- :mod:`.grid` — the plate's marker grid and the ordering of unidentified blobs;
- :mod:`.plate` — :func:`calibrate_plate` (SMAC);
- :mod:`.report` — the quality figures stored in ``CameraSet.metadata``.
"""

from ..reconstruct.triangulation import triangulate
from .api import METHOD_NAMES, CalibrationResult, calibrate, calibrate_files
from .bundle import GROUPS, Bundle, BundleResult
from .dlt import calibrate_dlt
from .grid import GridOrderError, order_grid, plate_coordinates
from .plate import calibrate_plate
from .report import quality_metadata, summary

__all__ = [
    "GROUPS",
    "METHOD_NAMES",
    "CalibrationResult",
    "Bundle",
    "BundleResult",
    "calibrate",
    "calibrate_files",
    "GridOrderError",
    "calibrate_dlt",
    "calibrate_plate",
    "order_grid",
    "plate_coordinates",
    "quality_metadata",
    "summary",
    "triangulate",
]
