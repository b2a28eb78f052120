"""A simulated rotor set-up with exact ground truth: cameras, their view of the truth, the
calibration rod's recording, and how well a calibration measures the rotor disk.

* :func:`rotor_cameras` — ``n`` cameras on the ground 30–60 m from the hub, in front of the
  rotor on long baselines (spread over ±55° about the axis), each with a focal length chosen
  so a marker of radius ``R_m`` at the camera's distance ``d`` to the hub images with radius
  ``r_px = f R_m / d`` (default 3 px, so 2–4 px across the rotor disk), mild distortion;
* :func:`observe_markers` — the truth projected to raw pixel centres with Gaussian noise
  (:func:`core.synth.rigs.observe`); two images of one camera nearer than ``merge_px``
  merge into one blob on a real sensor, which a blob-shape test rejects, so both are
  dropped;
* :func:`rod_recording` — a long calibration rod (default markers at 0, 1.6 and 4 m)
  carried through the rotor disk (rotor stopped) at random orientations;
* :func:`calibration_accuracy` — tip-to-tip lines across the disk, projected exactly and
  triangulated with a calibration.
"""

from __future__ import annotations

import numpy as np

from ..camera.model import Camera, CameraSet
from ..errors import InputError
from ..rotor.cameras import ROTOR_ROD
from ..rotor.model import RotorModel, RotorTruth

_LAYOUT = ((-55.0, 36.0), (-18.0, 52.0), (22.0, 44.0), (57.0, 58.0))  # azimuth deg, distance m


def rotor_cameras(model: RotorModel | None = None, *, n_cameras: int = 4, size=(1280, 1024),
                  marker_px: float = 3.0, layout=None, seed: int = 0) -> CameraSet:
    """``n_cameras`` cameras 30–60 m from the hub of ``model`` (default :class:`RotorModel`).

    ``layout`` — ``(azimuth_deg, distance_m)`` per camera about the rotor axis (defaults for
    up to 4 cameras, then evenly spread); cameras stand 1–3 m above the ground and aim at the
    hub (± 0.3 m). ``marker_px`` sets the focal length ``f = marker_px d / marker_radius``.
    """
    model = model or RotorModel()
    rng = np.random.default_rng(seed)
    if layout is None:
        layout = _LAYOUT[:n_cameras] if n_cameras <= len(_LAYOUT) else [
            (-55 + 110 * i / (n_cameras - 1), 30 + 30 * i / (n_cameras - 1))
            for i in range(n_cameras)]
    if len(layout) < 2:
        raise InputError(f"a rotor needs at least 2 cameras; got {len(layout)}")
    from .rigs import look_at

    hub = np.asarray(model.hub, float)
    a = model.axis_rest()
    heading = np.arctan2(a[0], -a[1])
    w, h = int(size[0]), int(size[1])
    cams = []
    for i, (az_deg, dist) in enumerate(layout):
        z = rng.uniform(1.0, 3.0)
        ground = np.sqrt(max(dist ** 2 - (hub[2] - z) ** 2, 1.0))
        az = heading + np.radians(az_deg)
        center = np.array([hub[0] + ground * np.sin(az), hub[1] - ground * np.cos(az), z])
        R, t = look_at(center, hub + rng.uniform(-0.3, 0.3, 3))
        f = marker_px * np.linalg.norm(hub - center) / model.marker_radius
        K = np.array([[f, 0.0, (w - 1) / 2 + rng.uniform(-8, 8)],
                      [0.0, f, (h - 1) / 2 + rng.uniform(-8, 8)], [0.0, 0.0, 1.0]])
        dist_c = np.array([rng.uniform(-0.05, -0.02), rng.uniform(0.0, 0.02),
                           rng.uniform(-1e-4, 1e-4), rng.uniform(-1e-4, 1e-4), 0.0])
        cams.append(Camera(f"cam{i}", (w, h), K, dist_c, R, t))
    return CameraSet(tuple(cams), {"units": "m", "method": "ground truth",
                                   "target": hub.tolist()})


def observe_markers(cameras, points, *, sigma_px: float = 0.04, merge_px: float = 6.0,
                    seed: int = 0):
    """Raw-pixel centres of ``points`` ``(F, M, 3)`` (or a :class:`RotorTruth`) seen by
    ``cameras``, with ``sigma_px`` noise per axis; images nearer than ``merge_px`` to
    another image of the same camera and frame are dropped (merged blobs).

    Returns :class:`core.synth.rigs.SimObservations` (``marker`` = index into the points).
    """
    from .rigs import observe

    P = points.markers if isinstance(points, RotorTruth) else np.asarray(points, float)
    obs = observe(cameras if isinstance(cameras, CameraSet) else CameraSet(tuple(cameras)),
                  P, sigma_px=sigma_px, seed=seed)
    if merge_px > 0 and len(obs):
        keep = np.ones(len(obs), bool)
        key = obs.frame * (int(obs.camera.max()) + 1) + obs.camera
        starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
        ends = np.r_[starts[1:], len(key)]
        from scipy.spatial import cKDTree

        for s, e in zip(starts, ends, strict=True):
            if e - s < 2:
                continue
            pairs = cKDTree(obs.truth_xy[s:e]).query_pairs(merge_px, output_type="ndarray")
            keep[s + pairs.ravel()] = False
        obs = obs.subset(keep)
    return obs


def rod_recording(model: RotorModel | None = None, n_frames: int = 800, *,
                  positions=ROTOR_ROD, cover: float = 1.0, seed: int = 0) -> np.ndarray:
    """Rod marker positions ``(F, M, 3)``: its middle uniform over the rotor disk (a disk of
    ``cover`` × the rotor radius about the hub, ±1 m along the axis), direction uniform on
    the sphere. ``cover < 1`` gives a calibration that does not reach the blade tips."""
    model = model or RotorModel()
    rng = np.random.default_rng(seed)
    a, u, v = model.plane_basis()
    r = model.radius * cover * np.sqrt(rng.uniform(0, 1, n_frames))
    ang = rng.uniform(0, 2 * np.pi, n_frames)
    mid = (np.asarray(model.hub, float) + (r * np.cos(ang))[:, None] * u +
           (r * np.sin(ang))[:, None] * v + rng.uniform(-1, 1, n_frames)[:, None] * a)
    d = rng.normal(size=(n_frames, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pos = np.asarray(positions, float)
    along = pos - 0.5 * (pos.min() + pos.max())
    return mid[:, None, :] + along[None, :, None] * d[:, None, :]


def calibration_accuracy(calibrated, truth, model: RotorModel | None = None, *,
                         n_lines: int = 400, seed: int = 7) -> dict:
    """How well ``calibrated`` cameras measure the rotor disk, free of centre noise.

    Tip-to-tip lines of one rotor diameter across the disk (random azimuths, ±0.5 m along
    the axis) are projected exactly by the ``truth`` cameras and triangulated with the
    calibrated ones (:func:`core.reconstruct.triangulation.triangulate`).

    Returns
    -------
    dict
        ``diameter_rms_mm`` (RMS of measured − true diameter), ``diameter_one_in`` (the
        diameter over that RMS: the 1 : N of the rotor diameter), ``point_rms_mm`` (3-D
        error of the line ends in the world) and ``point_one_in``.
    """
    from ..reconstruct.triangulation import triangulate

    model = model or RotorModel()
    rng = np.random.default_rng(seed)
    a, u, v = model.plane_basis()
    ang = rng.uniform(0, 2 * np.pi, n_lines)
    e = np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v
    mid = np.asarray(model.hub, float) + rng.uniform(-0.5, 0.5, n_lines)[:, None] * a
    X = np.stack([mid - model.radius * e, mid + model.radius * e], axis=1).reshape(-1, 3)
    cams_t, cams_c = list(truth), list(calibrated)
    cam = np.repeat(np.arange(len(cams_t)), len(X))
    pid = np.tile(np.arange(len(X)), len(cams_t))
    xy = np.vstack([c.project(X) for c in cams_t])
    Y, _ = triangulate(cams_c, cam, pid, xy, len(X))
    Y = Y.reshape(-1, 2, 3)
    dl = np.linalg.norm(Y[:, 1] - Y[:, 0], axis=1) - model.diameter
    d_rms = float(np.sqrt(np.nanmean(dl ** 2)))
    p_rms = float(np.sqrt(np.nanmean(np.sum((Y.reshape(-1, 3) - X) ** 2, axis=1))))
    return {"diameter_rms_mm": d_rms * 1e3, "diameter_one_in": model.diameter / d_rms,
            "point_rms_mm": p_rms * 1e3, "point_one_in": model.diameter / p_rms}
