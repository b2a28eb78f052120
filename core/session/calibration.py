"""Calibration of a session from its recordings: plate, then wand, then L-frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import CalibrationError, InputError
from ..formats.observations_csv import Observations2D


def _in_run(obs: Observations2D, obj) -> Observations2D:
    return obs.select((obs.frame >= obj.start) & (obs.frame < obj.start + obj.frames))


@dataclass
class SessionCalibration:
    """The calibration of a session and the steps that made it.

    Attributes
    ----------
    cameras : CameraSet
        The final calibration (L-frame world, metres).
    plate : list of CameraSet
        Each camera's own plate calibration (its internal parameters).
    stick : CameraSet
        The wand calibration (world = the first camera's frame).
    stick_result, floor_result
        :class:`core.calibration.stick.StickResult`, :class:`core.calibration.floor.FloorResult`.
    notes : list of str
    """

    cameras: object
    plate: list
    stick: object
    stick_result: object
    floor_result: object
    notes: list = field(default_factory=list)


def _object_of(scene, kind: str):
    found = [o for o in scene.objects if o.type == kind]
    if not found:
        raise InputError(f"the scene {scene.name!r} records no {kind}; the demo needs a plate, a "
                         "wand, an L-frame and the figure")
    return found[0]


def calibrate_session(obs: Observations2D, scene, sizes, *,
                      refine_intrinsics: bool = True) -> SessionCalibration:
    """Plate → wand → L-frame calibration from the session's detected centres.

    Parameters
    ----------
    obs : Observations2D
        Every recording's centres (raw pixels), cameras in the scene's order.
    scene : core.synth.scene.Scene
        For the frame runs of the recordings and the objects' dimensions (plate grid,
        wand marker positions) — what a user knows of the tools.
    sizes : list of (w, h)
        Image size per camera.
    refine_intrinsics : bool
        False: the wand adjustment holds the plate's internal parameters; True: it adjusts
        them too, starting from the plate's (focal length, principal point, k1, k2,
        tangential terms).
    """
    from ..calibration.floor import calibrate_floor
    from ..calibration.grid import plate_coordinates
    from ..calibration.plate import calibrate_plate
    from ..calibration.stick import calibrate_stick

    names = list(obs.camera_names)
    plate, wand, lframe = (_object_of(scene, k) for k in ("plate", "wand", "lframe"))
    p = plate.params
    local = plate_coordinates(p["rows"], p["cols"], p["spacing"], offset=p["offset"])
    plate_obs = _in_run(obs, plate)
    intrinsics, plates, notes = [], [], []
    for ci, name in enumerate(names):
        mine = plate_obs.select(plate_obs.camera == ci)
        frames, counts = np.unique(mine.frame, return_counts=True)
        full = frames[counts == len(local)]
        if len(full) < 3:
            raise CalibrationError(
                f"camera {name} saw the whole plate ({len(local)} markers) in {len(full)} "
                "pose(s); record at least 3 poses of the plate filling its view")
        sel = mine.select(np.isin(mine.frame, full))
        cs, pr = calibrate_plate([name], sel.frame, np.zeros(len(sel.frame), np.int64), sel.xy,
                                 local, grid=(p["rows"], p["cols"], p["offset"]),
                                 sizes=[sizes[ci]])
        plates.append(cs)
        intrinsics.append(cs[0].replace(R=np.eye(3), t=np.zeros(3)))
        notes += [f"plate {name}: {s['reason']}" for s in pr.skipped]
    w = _in_run(obs, wand)
    stick, stick_result = calibrate_stick(intrinsics, w.frame, w.camera, w.xy,
                                          positions=wand.params["positions"],
                                          intrinsics=not refine_intrinsics)
    notes += [f"wand: {n}" for n in stick_result.notes]
    lf = _in_run(obs, lframe)
    final, floor_result = calibrate_floor(stick, lf.frame, lf.camera, lf.xy)
    return SessionCalibration(final, plates, stick, stick_result, floor_result, notes)
