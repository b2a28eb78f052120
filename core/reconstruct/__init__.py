"""3-D reconstruction of one frame set: stereometric matching and forward intersection.

- :mod:`.geometry` — the calibration stacked for matching (:func:`prepare_cameras`) and one
  frame's observations as undistorted rays;
- :mod:`.matching` — the matchers of the paper's section 5 (:mod:`.rays`, :mod:`.epipolar`,
  :mod:`.slope`, :mod:`.plane`) and their common stage;
- :mod:`.triangulation` — the linear forward intersection of rays (every stage that
  triangulates uses it);
- :mod:`.frame` — :func:`reconstruct_frame`: matching, then the image-space refinement of
  each point, with its residual and cameras.
"""

from .frame import Points3D, reconstruct_frame
from .geometry import FrameObservations, PreparedCameras, observe_frame, prepare_cameras
from .matching import MATCHERS, get_matcher, match_frame, matcher_names

__all__ = ["reconstruct_frame", "Points3D", "prepare_cameras", "PreparedCameras",
           "FrameObservations", "observe_frame", "MATCHERS", "matcher_names", "get_matcher",
           "match_frame"]
