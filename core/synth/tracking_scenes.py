"""Scenes for what tracking must keep: real jitter, fast props, the walking figure.

Each scene is true 3-D positions ``(F, M, 3)`` (metres, NaN where absent), seen by a
synthetic ring of cameras (:func:`core.synth.rigs.ring_rig`, 1280 × 1024, Brown–Conrady
lenses) as unidentified 2-D centres, so it goes through reconstruction, tracking and the
take exactly as a recording does (``primas reconstruct``).

* :func:`keypoint_walk` — 21 body keypoints (hips, knees, ankles, heels, toes, shoulders,
  elbows, wrists, neck, head, nose: a markerless model's points) of a slow walk at 60 Hz,
  with the jitter of real markerless data: the keypoints of Pose2Sim's demo (a real
  4-camera Qualisys calibration, 60 Hz) jump a median 1.5 cm per frame, 6.5 cm at the 95th
  percentile and up to 18 cm; here a slow walk, 5 mm of white noise and detection slips of
  4–10 cm give the same figures (seed 1: 1.5, 6.6 and 16.5 cm; ``jump_percentiles``
  measures them). The noise alone puts the median residual of a constant-velocity
  prediction near 2 cm, the fixed gate the tracker had.
* :func:`prop_walk` — the walking figure's markers and props circling beside it at given
  speeds (a hand or a racket at 10 m/s, a bat tip at 25 m/s: 25 cm per frame at 100 Hz).
* :func:`marker_walk` — the built-in figure's markers on the walk.
* :func:`observe_scene` — the unidentified observations of a scene by a ring of cameras.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..rig.figure import load_figure
from ..rig.markerset import load_markerset, markers_world
from .gait import walk
from .rigs import observe, ring_rig

__all__ = ["Scene", "keypoint_walk", "prop_walk", "marker_walk", "observe_scene",
           "jump_percentiles"]

KEYPOINTS = (
    ("pelvis", "joint"), ("thigh_L", "joint"), ("shin_L", "joint"), ("foot_L", "joint"),
    ("toe_L", "joint"), ("LHEE", "marker"), ("LTOE", "marker"), ("thigh_R", "joint"),
    ("shin_R", "joint"), ("foot_R", "joint"), ("toe_R", "joint"), ("RHEE", "marker"),
    ("RTOE", "marker"), ("neck", "joint"), ("head", "joint"), ("upper_arm_L", "joint"),
    ("forearm_L", "joint"), ("hand_L", "joint"), ("upper_arm_R", "joint"),
    ("forearm_R", "joint"), ("hand_R", "joint"),
)
"""The 21 keypoints: a segment's joint (its head) or a marker of the built-in set."""


@dataclass(frozen=True, eq=False)
class Scene:
    """True positions of a scene's points.

    Attributes
    ----------
    truth : (F, M, 3) float64
        Positions (metres, world, Z up); NaN where a point is absent.
    labels : tuple of str
        Names of the M points.
    rate : float
        Frames per second.
    """

    truth: np.ndarray
    labels: tuple
    rate: float


def marker_walk(frames: int, *, rate: float = 100.0, seed: int = 0, cadence: float = 108.0
                ) -> Scene:
    """The built-in marker set on the built-in figure's walk (:func:`core.synth.gait.walk`)."""
    figure, markerset = load_figure(), load_markerset()
    motion = walk(figure, frames=frames, rate=rate, seed=seed, cadence=cadence)
    return Scene(markers_world(markerset, figure, motion.transforms), tuple(markerset.names),
                 float(rate))


def keypoint_walk(frames: int = 600, *, rate: float = 60.0, seed: int = 0,
                  cadence: float = 45.0, sigma: float = 0.005, correlation: float = 0.0,
                  slips: float = 0.04, slip_size=(0.04, 0.10)) -> Scene:
    """21 keypoints of a slow walk with the jitter of markerless keypoints.

    Parameters
    ----------
    frames : int
    rate : float
        Frames per second.
    seed : int
    cadence : float
        Steps per minute of the walk (45: a slow walk, 0.8 cm per frame at the median).
    sigma : float
        Standard deviation (metres) per coordinate of the keypoints' noise, an AR(1)
        process with lag-one ``correlation``.
    slips : float
        Probability per keypoint and frame that the detection slips: it is displaced by a
        random direction times a length uniform in ``slip_size`` (metres) for 1–3 frames.

    Returns
    -------
    Scene
    """
    if frames < 2 or not sigma >= 0 or not 0 <= correlation < 1 or not 0 <= slips < 1:
        raise InputError(f"need frames >= 2, sigma >= 0, 0 <= correlation < 1 and 0 <= "
                         f"slips < 1; got {frames}, {sigma}, {correlation}, {slips}")
    figure, markerset = load_figure(), load_markerset()
    motion = walk(figure, frames=frames, rate=rate, seed=seed, cadence=cadence)
    markers = markers_world(markerset, figure, motion.transforms)
    joints = motion.transforms[:, :, :3, 3]
    cols = [joints[:, figure.index(name)] if kind == "joint"
            else markers[:, markerset.index(name)] for name, kind in KEYPOINTS]
    truth = np.stack(cols, axis=1)
    rng = np.random.default_rng(seed + 1000)
    shape = truth.shape
    noise = np.zeros(shape)
    step = rng.normal(0.0, sigma * np.sqrt(1 - correlation**2), shape)
    noise[0] = rng.normal(0.0, sigma, shape[1:])
    for f in range(1, shape[0]):
        noise[f] = correlation * noise[f - 1] + step[f]
    for f, k in np.argwhere(rng.random(shape[:2]) < slips):
        direction = rng.normal(size=3)
        length = rng.uniform(*slip_size)
        noise[f:f + int(rng.integers(1, 4)), k] += length * direction / np.linalg.norm(direction)
    return Scene(truth + noise, tuple(name for name, _ in KEYPOINTS), float(rate))


def prop_walk(frames: int, *, rate: float = 100.0, seed: int = 0, speeds=(10.0, 25.0),
              radii=(0.5, 0.8)) -> Scene:
    """The walking figure's markers and props on circles beside the pelvis.

    Prop ``i`` runs at ``speeds[i]`` (m/s) on a vertical circle of radius ``radii[i]``
    (metres), centred 1 m to the figure's side of the pelvis (alternating sides) and 1.2 m
    high, so its acceleration is ``speed² / radius`` (200 m/s² at 10 m/s on 0.5 m, 780 m/s²
    at 25 m/s on 0.8 m). Labels: the marker set's, then ``PROP1``, ``PROP2``, ...
    """
    if len(speeds) != len(radii):
        raise InputError(f"need one radius per speed; got {len(speeds)} speeds and "
                         f"{len(radii)} radii")
    body = marker_walk(frames, rate=rate, seed=seed)
    figure = load_figure()
    motion = walk(figure, frames=frames, rate=rate, seed=seed)
    pelvis = motion.transforms[:, figure.index("pelvis"), :3, 3]
    t = np.arange(frames) / rate
    props = []
    for i, (speed, radius) in enumerate(zip(speeds, radii, strict=True)):
        side = np.array([1.0 if i % 2 == 0 else -1.0, 0.0, 0.0])
        centre = pelvis * [1, 1, 0] + side + [0.0, 0.0, 1.2]
        angle = speed / radius * t + i
        props.append(centre + radius * np.stack([0 * t, np.cos(angle), np.sin(angle)], 1))
    truth = np.concatenate([body.truth, np.stack(props, axis=1)], axis=1)
    labels = body.labels + tuple(f"PROP{i + 1}" for i in range(len(speeds)))
    return Scene(truth, labels, float(rate))


def observe_scene(scene: Scene, *, cameras: int = 4, radius: float = 5.0,
                  sigma_px: float = 0.1, occlusion: float = 0.0, seed: int = 0):
    """The scene's unidentified 2-D centres seen by a ring of ``cameras``.

    Returns
    -------
    rig : CameraSet
    observations : core.formats.observations_csv.Observations2D
        Frames ``0 … F-1``, no marker column (as a marker processor gives them).
    """
    rig = ring_rig(cameras, radius=radius, seed=seed)
    sim = observe(rig, scene.truth, sigma_px=sigma_px, occlusion=occlusion, seed=seed + 1)
    return rig, sim.to_observations(identified=False)


def jump_percentiles(scene: Scene, q=(50, 95, 100)) -> np.ndarray:
    """Percentiles ``q`` of the points' frame-to-frame jumps (metres)."""
    jumps = np.linalg.norm(np.diff(scene.truth, axis=0), axis=2)
    return np.nanpercentile(jumps, q)
