"""Simulated capture volumes and volume-calibration recordings (ball, wand, L-frame, rotor).

Everything is deterministic given ``seed``. World = Blender's (metres, Z up). Cameras follow
:mod:`core.camera`; observations are :class:`core.synth.rigs.SimObservations` (from
:func:`core.synth.rigs.observe`, spherical markers seen from every side).

- :func:`volume_rig` — 8 cameras around a 4 m capture volume (1280 × 1024, realistic
  distortion), the rig of the volume-calibration targets;
- :func:`ball_wave` — one marker moved through the volume (``shape="volume"``), or along a
  line / in a plane (degenerate recordings for the error paths);
- :func:`wand_wave` — a rod with markers at known positions along it (default wand: 0,
  0.2 and 0.5 m) waved through the volume, random directions;
- :func:`lframe_local` / :func:`lframe_recording` — the L-frame that sets the floor;
- :func:`rotor_rig` / :func:`rotor_recording` — a 10 m wind-turbine rotor seen from 30–60 m
  by 4 cameras; a blade carrying markers sweeps the rotor disk while the nacelle yaws;
- :func:`accuracy` — a calibration measured against the truth on an independent test
  recording (differential accuracy 1 : N, 3-D point error), beside the true cameras.
"""

from __future__ import annotations

import numpy as np

from ..calibration.floor import DEFAULT_LFRAME
from ..calibration.stick import DEFAULT_WAND
from ..camera.model import Camera, CameraSet
from ..errors import InputError
from .rigs import SimObservations, look_at, observe, ring_rig

__all__ = [
    "DEFAULT_WAND",
    "DEFAULT_LFRAME",
    "ROTOR_WAND",
    "volume_rig",
    "ball_wave",
    "wand_wave",
    "lframe_local",
    "lframe_recording",
    "rotor_rig",
    "rotor_recording",
    "accuracy",
]


ROTOR_WAND = (-5.0, 1.5, 5.0)
"""Markers along a 10 m rotor (metres from the hub along the blades)."""
VOLUME_CENTER = (0.0, 0.0, 1.0)


def volume_rig(n_cameras: int = 8, *, radius: float = 5.0, height: float = 2.8,
               size=(1280, 1024), focal_range=(850.0, 1050.0), seed: int = 0) -> CameraSet:
    """``n_cameras`` cameras on a ring of ``radius`` around a 4 m × 4 m × 2 m volume.

    The volume is centred at (0, 0, 1) m; cameras (``core.synth.rigs.ring_rig``) look at
    its centre from ``height`` ± 0.3 m with focal lengths in ``focal_range`` px (the whole
    volume in view) and a realistic lens (k1 ∈ [−0.20, −0.05], k2 ∈ [0, 0.10], small
    tangential terms: tens of pixels at the image corners).
    """
    return ring_rig(n_cameras, radius=radius, height=height, target=VOLUME_CENTER, size=size,
                    focal_range=focal_range, distortion=True, seed=seed)


def _inside(n, extent, center, rng):
    return center + rng.uniform(-0.5, 0.5, (n, 3)) * np.asarray(extent, float)


def ball_wave(n_frames: int, *, extent=(4.0, 4.0, 2.0), center=VOLUME_CENTER,
              shape: str = "volume", seed: int = 0) -> np.ndarray:
    """One marker's positions ``(F, 1, 3)`` waved through the volume.

    ``shape="volume"``: a smooth random path (a sum of three random sinusoids per axis)
    filling the box ``extent`` around ``center``; ``"line"``: along one straight line through
    the centre; ``"plane"``: in the horizontal plane through the centre (both degenerate
    for single-marker calibration).
    """
    if n_frames < 1:
        raise InputError(f"n_frames must be at least 1; got {n_frames}")
    rng = np.random.default_rng(seed)
    c = np.asarray(center, float)
    ext = np.asarray(extent, float)
    s = np.linspace(0.0, 1.0, n_frames)
    freq = rng.uniform(3.0, 17.0, (3, 3))
    phase = rng.uniform(0, 2 * np.pi, (3, 3))
    path = np.stack([np.sum(np.sin(2 * np.pi * freq[a, :, None] * s + phase[a, :, None]),
                            axis=0) for a in range(3)], axis=1) / 3.0
    path = np.clip(path / np.abs(path).max(axis=0) * 0.5, -0.5, 0.5) * ext
    if shape == "line":
        d = np.array([1.0, 0.6, 0.3]) / np.linalg.norm([1.0, 0.6, 0.3])
        path = np.outer(path[:, 0] / ext[0] * 2 * ext.max() * 0.5, d)
    elif shape == "plane":
        path[:, 2] = 0.0
    elif shape != "volume":
        raise InputError(f"shape must be 'volume', 'line' or 'plane'; got {shape!r}")
    return (c + path)[:, None, :]


def wand_wave(n_frames: int, *, positions=DEFAULT_WAND, extent=(3.6, 3.6, 1.8),
              center=VOLUME_CENTER, seed: int = 0) -> np.ndarray:
    """Marker positions ``(F, M, 3)`` of a wand with markers at ``positions`` (m) along it.

    The wand's midpoint is uniform in the box ``extent`` around ``center``; its direction
    is uniform on the sphere (``M = 2`` is a scale rod).
    """
    rng = np.random.default_rng(seed)
    pos = np.asarray(positions, float)
    mid = _inside(n_frames, extent, np.asarray(center, float), rng)
    d = rng.normal(size=(n_frames, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    along = pos - 0.5 * (pos.min() + pos.max())
    return mid[:, None, :] + along[None, :, None] * d[:, None, :]


def lframe_local(markers=None) -> tuple[list[str], np.ndarray]:
    """Names and local coordinates ``(M, 3)`` of an L-frame (default :data:`DEFAULT_LFRAME`)."""
    m = DEFAULT_LFRAME if markers is None else markers
    return list(m), np.array([m[k] for k in m], float)


def lframe_recording(rig: CameraSet, pose, *, n_frames: int = 20, sigma_px: float = 0.02,
                     markers=None, seed: int = 0) -> tuple[SimObservations, np.ndarray]:
    """A static L-frame in ``pose (4, 4)`` (L-frame → world) recorded for ``n_frames``.

    Returns the observations (marker = index into :func:`lframe_local`) and the world
    positions ``(M, 3)``.
    """
    _, local = lframe_local(markers)
    T = np.asarray(pose, float)
    X = local @ T[:3, :3].T + T[:3, 3]
    obs = observe(rig, np.repeat(X[None], n_frames, axis=0), sigma_px=sigma_px, seed=seed)
    return obs, X


def rotor_rig(*, n_cameras: int = 4, hub=(0.0, 0.0, 40.0), distance=(30.0, 60.0),
              size=(1280, 1024), rotor_diameter: float = 10.0, seed: int = 0) -> CameraSet:
    """``n_cameras`` cameras on the ground 30–60 m from a rotor hub at ``hub``.

    The rotor faces −Y (its axis along Y); cameras stand within ±60° of its axis, in front,
    and their focal length makes the rotor disk fill about 60 % of the image height.
    Lenses have mild distortion (k1 ∈ [−0.06, −0.02]).
    """
    rng = np.random.default_rng(seed)
    hub = np.asarray(hub, float)
    w, h = int(size[0]), int(size[1])
    cams = []
    for i in range(n_cameras):
        az = np.deg2rad(-60 + 120 * (i + 0.5) / n_cameras + rng.uniform(-8, 8))
        d = rng.uniform(*distance)
        ground = hub[:2] + d * np.array([np.sin(az), -np.cos(az)])
        center = np.array([ground[0], ground[1], rng.uniform(1.0, 5.0)])
        R, t = look_at(center, hub + rng.uniform(-0.5, 0.5, 3))
        rng_to_hub = np.linalg.norm(hub - center)
        f = 0.6 * h * rng_to_hub / rotor_diameter
        K = np.array([[f, 0.0, (w - 1) / 2 + rng.uniform(-10, 10)],
                      [0.0, f, (h - 1) / 2 + rng.uniform(-10, 10)], [0.0, 0.0, 1.0]])
        dist = np.array([rng.uniform(-0.06, -0.02), rng.uniform(0.0, 0.03),
                         rng.uniform(-2e-4, 2e-4), rng.uniform(-2e-4, 2e-4), 0.0])
        cams.append(Camera(f"cam{i}", (w, h), K, dist, R, t))
    return CameraSet(tuple(cams), {"target": hub.tolist(), "units": "m"})


def rotor_recording(n_frames: int, *, positions=ROTOR_WAND, hub=(0.0, 0.0, 40.0),
                    yaw_deg: float = 35.0, tilt_deg: float = 10.0, revolutions: float = 20.0,
                    seed: int = 0) -> np.ndarray:
    """Marker positions ``(F, M, 3)`` along the rotor (``positions`` m from the hub).

    The default :data:`ROTOR_WAND` puts a marker at each blade tip (10 m apart) and one on
    a blade 1.5 m from the hub (unequal gaps of 6.5 and 3.5 m). The rotor turns ``revolutions`` times while the nacelle yaws smoothly within
    ±``yaw_deg`` and the shaft tilts within ±``tilt_deg`` (so the markers do not stay in
    one plane).
    """
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, n_frames)
    ang = 2 * np.pi * revolutions * s + rng.uniform(0, 2 * np.pi)
    yaw = np.deg2rad(yaw_deg) * np.sin(2 * np.pi * (1.3 * s) + rng.uniform(0, 2 * np.pi))
    tilt = np.deg2rad(tilt_deg) * np.sin(2 * np.pi * (0.7 * s) + rng.uniform(0, 2 * np.pi))
    # blade direction in the rotor plane (x-z) rotated by yaw about Z and tilt about X
    b = np.column_stack([np.cos(ang), np.zeros(n_frames), np.sin(ang)])
    ct, st = np.cos(tilt), np.sin(tilt)
    b = np.column_stack([b[:, 0], ct * b[:, 1] - st * b[:, 2], st * b[:, 1] + ct * b[:, 2]])
    cy, sy = np.cos(yaw), np.sin(yaw)
    b = np.column_stack([cy * b[:, 0] - sy * b[:, 1], sy * b[:, 0] + cy * b[:, 1], b[:, 2]])
    pos = np.asarray(positions, float)
    return np.asarray(hub, float) + pos[None, :, None] * b[:, None, :]


def accuracy(calibrated, truth: CameraSet, *, n_test: int = 400, length: float = 0.5,
             sigma_px: float = 0.02, recording=None, seed: int = 99) -> dict:
    """Accuracy of ``calibrated`` cameras on a fresh test recording, beside the true ones.

    A rod with two markers ``length`` metres apart (:func:`wand_wave`, or ``recording``
    ``(F, 2, 3)``) is observed by the ``truth`` rig with ``sigma_px`` noise; its identified
    markers are triangulated (:func:`core.reconstruct.triangulation.triangulate`) once with the
    calibrated and once with the true cameras (the same observations).

    The calibrated world is related to the true one through the first camera's pose
    (``X_cal = R0_calᵀ (R0 X + t0 − t0_cal)``): exact for calibrations whose world is
    their first camera's frame.

    Returns
    -------
    dict
        ``length_rms_mm``, ``one_in`` (the paper's 1 : N, :func:`report.one_in`) and
        ``point_rms_mm`` (3-D error of the triangulated markers) for the calibration, the
        same with suffix ``_true`` for the true cameras, and ``point_ratio``.
    """
    from ..calibration.report import length_errors, one_in
    from ..reconstruct.triangulation import triangulate

    cal = list(calibrated)
    tru = list(truth)
    target = np.asarray(truth.metadata.get("target", VOLUME_CENTER), float)
    W = wand_wave(n_test, positions=(0.0, length), seed=seed) if recording is None else \
        np.asarray(recording, float)
    obs = observe(truth, W, sigma_px=sigma_px, seed=seed + 1)
    pid = obs.frame * W.shape[1] + obs.marker
    n = W.shape[0] * W.shape[1]
    pairs = np.column_stack([np.arange(0, n, 2), np.arange(1, n, 2)])
    c0, t0 = cal[0], tru[0]
    centers = {"": (target @ t0.R.T + t0.t - c0.t) @ c0.R, "_true": target}
    out = {}
    for key, cams in (("", cal), ("_true", tru)):
        X, _ = triangulate(cams, obs.camera, pid, obs.xy, n)
        err = length_errors(X, pairs, np.full(len(pairs), length))
        rms = float(np.sqrt(np.mean(err ** 2)))
        ref = W.reshape(-1, 3) if key else (W.reshape(-1, 3) @ t0.R.T + t0.t - c0.t) @ c0.R
        d = np.linalg.norm(X - ref, axis=1)
        out["length_rms_mm" + key] = rms * 1e3
        out["one_in" + key] = one_in(cams, centers[key], rms)
        out["point_rms_mm" + key] = float(np.sqrt(np.nanmean(d ** 2))) * 1e3
    out["point_ratio"] = out["point_rms_mm"] / out["point_rms_mm_true"]
    return out
