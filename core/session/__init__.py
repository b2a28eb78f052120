"""A capture session from its recordings: detection, calibration, takes.

1. :mod:`.detection` — marker centres in every image of the recordings
   (``CAMERA/NNNNNN.png``) → :class:`core.formats.observations_csv.Observations2D`,
   optionally only whole marker images (:func:`core.detect.shape.whole_blobs`);
2. :mod:`.calibration` — from the recordings alone: each camera's internal parameters from
   its own plate poses (:func:`core.calibration.plate.calibrate_plate`), the external
   parameters and the scale from the wand (:func:`core.calibration.stick.calibrate_stick`,
   which by default also refines the plate's internal parameters: a few poses per camera
   leave the focal length ~0.1 % and the principal point ~1 px off, which moves the camera
   centres by millimetres), and the world axes from the L-frame
   (:func:`core.calibration.floor.calibrate_floor`);
3. :mod:`.takes` — matching and forward intersection per frame
   (:func:`core.reconstruct.reconstruct_frame`), tracking and labelling
   (:func:`core.track.take_from_points`), then gap filling and the bone solve
   (:func:`core.rig.solve`); a recording's files into a written take
   (:func:`.takes.reconstruct_recording`, ``primas reconstruct``);
4. :mod:`.live` — live capture: the host built from the session's files, with its socket,
   OSC publisher and recording (:class:`.live.LiveCapture`, ``primas host`` and Blender's
   Capture panel), and a camera node streaming to it (:func:`.live.stream_camera`,
   ``primas node``).

Which frames hold which recording (plate, wand, L-frame, performance) comes from the
session's description: the user records them one after another and knows which is which.
"""

from .calibration import SessionCalibration, calibrate_session
from .detection import detect_folder
from .live import LiveCapture, stream_camera
from .takes import (
    TRACKING,
    Reconstruction,
    RecordingTake,
    reconstruct_recording,
    reconstruct_take,
    solve_bones,
)

__all__ = ["detect_folder", "SessionCalibration", "calibrate_session",
           "TRACKING", "Reconstruction", "RecordingTake", "reconstruct_recording",
           "reconstruct_take", "solve_bones", "LiveCapture", "stream_camera"]
