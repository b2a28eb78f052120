"""Cameras for a rotor: stick calibration of the set-up and reconstruction of its frames.

The simulated set-up (cameras, the truth seen by them, the rod's recording) is
:mod:`core.synth.rotor`.

* :func:`calibrate_rotor_cameras` — :func:`core.calibration.stick.calibrate_stick` on such a
  recording, the result expressed in a world fixed by the first camera's surveyed pose and
  the volume the rod covered stored as ``metadata["calibrated_volume"]`` (``min``, ``max``,
  metres), which the analysis checks the rotor against;
* :func:`reconstruct_observations` — every frame through
  :func:`core.reconstruct.reconstruct_frame`.
"""


from __future__ import annotations

import numpy as np

from ..camera.model import Camera, express_in
from ..errors import InputError

__all__ = ["ROTOR_ROD", "calibrate_rotor_cameras", "calibrated_volume",
           "reconstruct_observations"]


ROTOR_ROD = (0.0, 1.6, 4.0)
"""Marker positions (m) along the calibration rod carried through the rotor disk."""


def calibrated_volume(points) -> dict:
    """``{"min": [x, y, z], "max": [x, y, z]}`` of calibration points ``(N, 3)`` (the 1st
    and 99th percentiles, so a few stray points do not widen it)."""
    X = np.asarray(points, float).reshape(-1, 3)
    X = X[np.all(np.isfinite(X), axis=1)]
    if not len(X):
        raise InputError("no calibration points to take the calibrated volume from")
    return {"min": np.percentile(X, 1, axis=0).tolist(),
            "max": np.percentile(X, 99, axis=0).tolist()}


def calibrate_rotor_cameras(cameras, frame, camera, xy, *, surveyed: Camera,
                            positions=ROTOR_ROD, **options):
    """Stick calibration of a rotor set-up from an unidentified rod recording.

    ``cameras`` carry the known internal parameters; ``surveyed`` is the first camera's pose
    in the site's world (a survey or GPS), which fixes the world of the result (the stick
    calibration's own world is the first camera's frame). ``options`` go to
    :func:`core.calibration.stick.calibrate_stick`.

    Returns ``(CameraSet, StickResult)``; the metadata gain ``calibrated_volume`` (world).
    """
    from ..calibration.bundle import rodrigues_batch
    from ..calibration.stick import calibrate_stick

    cs, res = calibrate_stick(list(cameras), frame, camera, xy, positions=positions,
                              what="the rod", **options)
    c0 = cs[0]
    # camera 0 both ways: R0c X_cal + t0c = R0s X_site + t0s, so X_cal = Rw X_site + tw
    T = np.eye(4)
    T[:3, :3] = c0.R.T @ surveyed.R
    T[:3, 3] = c0.R.T @ (surveyed.t - c0.t)
    Tinv = np.linalg.inv(T)
    out = express_in(cs, T)
    rv, tv = res.bundle.poses[0]
    d = rodrigues_batch(rv)[:, :, 0]
    a = np.asarray(positions, float) - positions[0]
    X = (tv[:, None, :] + a[None, :, None] * d[:, None, :]).reshape(-1, 3)
    X = X @ Tinv[:3, :3].T + Tinv[:3, 3]
    md = dict(out.metadata, calibrated_volume=calibrated_volume(X),
              reference=f"camera {c0.name} at its surveyed pose")
    return out.replace(**md), res


def reconstruct_observations(cameras, frame, camera, xy, *, n_frames: int | None = None,
                             gate_px: float = 1.0, sigma_px: float | None = None):
    """:class:`core.reconstruct.Points3D` of every frame ``0 … n_frames − 1`` from raw
    centres ``xy (N, 2)`` with frame and camera indices ``(N,)``."""
    from ..reconstruct.frame import reconstruct_frame
    from ..reconstruct.geometry import prepare_cameras

    frame = np.asarray(frame, np.int64)
    camera = np.asarray(camera, np.int64)
    xy = np.asarray(xy, float)
    n = int(frame.max()) + 1 if n_frames is None else int(n_frames)
    prepared = prepare_cameras(cameras)
    C = len(prepared)
    order = np.lexsort((camera, frame))
    frame, camera, xy = frame[order], camera[order], xy[order]
    bounds = np.searchsorted(frame, np.arange(n + 1))
    out = []
    for f in range(n):
        s, e = bounds[f], bounds[f + 1]
        cm = camera[s:e]
        per = [xy[s:e][cm == c] for c in range(C)]
        out.append(reconstruct_frame(prepared, per, gate_px=gate_px, sigma_px=sigma_px))
    return out
