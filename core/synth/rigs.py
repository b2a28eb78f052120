"""Simulated camera rigs and calibration recordings with exact ground truth.

Everything is deterministic given ``seed``. World = Blender's (metres, Z up). Cameras
follow :mod:`core.camera` (OpenCV pinhole + Brown–Conrady).

- :func:`ring_rig` — N cameras on a ring around a capture volume, looking at its centre;
- :func:`observe` — noisy raw-pixel observations of world points ``(F, M, 3)`` by a rig
  (in front of the camera, inside the image, optionally one-sided markers and random
  occlusion), as :class:`SimObservations`;
- :func:`plate_poses` / :func:`plate_recording` — a planar marker plate in several poses;
- :func:`control_object` / :func:`control_recording` — a 3-D control object for DLT;
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera.model import Camera, CameraSet
from ..errors import InputError

__all__ = [
    "SimObservations",
    "look_at",
    "ring_rig",
    "observe",
    "plate_poses",
    "plate_recording",
    "control_object",
    "control_recording",
]


@dataclass
class SimObservations:
    """Observations of a simulation, the same fields as ``core.formats.observations_csv``.

    Attributes
    ----------
    frame : (N,) int64
    camera : (N,) int64
        Index into ``camera_names``.
    xy : (N, 2) float64
        Raw (distorted, noisy) pixel coordinates.
    marker : (N,) int64
        Marker index of each observation (the truth; drop it for unidentified data).
    camera_names : list of str
    truth_xy : (N, 2) float64
        Noise-free projections.
    """

    frame: np.ndarray
    camera: np.ndarray
    xy: np.ndarray
    marker: np.ndarray
    camera_names: list
    truth_xy: np.ndarray

    def __len__(self) -> int:
        return len(self.xy)

    def to_observations(self, *, identified: bool = True, marker_names=None):
        """As :class:`core.formats.observations_csv.Observations2D` (marker names ``str(m)``
        or ``marker_names[m]``; no marker column when not ``identified``)."""
        from ..formats.observations_csv import Observations2D

        marker = None
        if identified:
            names = [str(m) for m in range(self.marker.max() + 1)] if marker_names is None \
                else list(marker_names)
            marker = np.array([names[m] for m in self.marker], dtype=object)
        return Observations2D(frame=self.frame, camera=self.camera, xy=self.xy, marker=marker,
                              camera_names=list(self.camera_names))

    def subset(self, mask) -> SimObservations:
        """The observations where ``mask`` ``(N,)`` is True."""
        m = np.asarray(mask, bool)
        return SimObservations(self.frame[m], self.camera[m], self.xy[m], self.marker[m],
                               list(self.camera_names), self.truth_xy[m])


def look_at(center, target, *, up=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """World → camera ``(R (3, 3), t (3,))`` of a camera at ``center`` looking at ``target``.

    Camera +Z points at the target, +X is horizontal to the right, +Y down in the image.
    """
    c = np.asarray(center, float)
    z = np.asarray(target, float) - c
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-9:
        raise InputError("the viewing direction is parallel to 'up'; choose another up vector")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.vstack([x, y, z])
    return R, -R @ c


def ring_rig(
    n_cameras: int = 6,
    *,
    radius: float = 5.0,
    height: float = 2.5,
    target=(0.0, 0.0, 1.0),
    size=(1280, 1024),
    focal_range=(1000.0, 1400.0),
    distortion: bool = True,
    seed: int = 0,
) -> CameraSet:
    """``n_cameras`` cameras evenly on a ring, looking at ``target``.

    Each camera gets a focal length uniform in ``focal_range`` (square pixels), a principal
    point within ±2 % of the image centre and, with ``distortion``, a realistic lens:
    ``k1 ∈ [−0.20, −0.05]``, ``k2 ∈ [0, 0.10]``, ``p1, p2 ∈ ±5e-4``, ``k3 = 0`` (a few
    tens of pixels at the corners). Azimuths are jittered by ±5°, heights by ±0.3 m.

    Returns
    -------
    CameraSet
        Cameras ``cam0 … cam{n-1}``; ``metadata["target"]`` is the volume centre.
    """
    if n_cameras < 1:
        raise InputError(f"n_cameras must be at least 1; got {n_cameras}")
    rng = np.random.default_rng(seed)
    w, h = int(size[0]), int(size[1])
    target = np.asarray(target, float)
    cams = []
    for i in range(n_cameras):
        az = 2 * np.pi * i / n_cameras + np.deg2rad(rng.uniform(-5, 5))
        c = target[:2] + radius * np.array([np.cos(az), np.sin(az)])
        center = np.array([c[0], c[1], height + rng.uniform(-0.3, 0.3)])
        R, t = look_at(center, target + rng.uniform(-0.1, 0.1, 3))
        f = rng.uniform(*focal_range)
        cx = (w - 1) / 2 + rng.uniform(-0.02, 0.02) * w
        cy = (h - 1) / 2 + rng.uniform(-0.02, 0.02) * h
        K = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
        dist = np.zeros(5)
        if distortion:
            dist = np.array([rng.uniform(-0.2, -0.05), rng.uniform(0.0, 0.1),
                             rng.uniform(-5e-4, 5e-4), rng.uniform(-5e-4, 5e-4), 0.0])
        cams.append(Camera(f"cam{i}", (w, h), K, dist, R, t))
    return CameraSet(tuple(cams), {"target": target.tolist(), "units": "m"})


def observe(
    rig: CameraSet,
    points,
    *,
    sigma_px: float = 0.0,
    normals=None,
    max_angle_deg: float = 80.0,
    occlusion: float = 0.0,
    margin_px: float = 2.0,
    seed: int = 0,
) -> SimObservations:
    """Noisy observations of world points by every camera of ``rig``.

    Parameters
    ----------
    points : (F, M, 3) array_like
        Marker positions per frame (NaN: marker absent).
    sigma_px : float
        Standard deviation of the Gaussian centre noise per axis (px).
    normals : (F, 3) array_like, optional
        Outward normal of one-sided (flat) markers per frame: a camera sees them only
        from the front, at most ``max_angle_deg`` off the normal.
    occlusion : float
        Probability that an otherwise visible observation is dropped.
    margin_px : float
        Observations closer than this to the image border are dropped.

    Returns
    -------
    SimObservations
        Sorted by frame, camera, marker.
    """
    P = np.asarray(points, float)
    if P.ndim != 3 or P.shape[2] != 3:
        raise InputError(f"points must have shape (F, M, 3); got shape {P.shape}")
    F, M, _ = P.shape
    rng = np.random.default_rng(seed)
    flat = P.reshape(-1, 3)
    fr = np.repeat(np.arange(F), M)
    mk = np.tile(np.arange(M), F)
    out = []
    for ci, cam in enumerate(rig):
        with np.errstate(invalid="ignore"):
            uv = cam.project(np.nan_to_num(flat, nan=0.0))
            ok = np.all(np.isfinite(flat), axis=1) & np.all(np.isfinite(uv), axis=1)
            ok &= cam.in_image(np.nan_to_num(uv, nan=-1e9), margin=margin_px)
            Xc = flat @ cam.R.T + cam.t
            ok &= Xc[:, 2] > 0
        if normals is not None:
            n = np.asarray(normals, float)[fr]
            view = cam.center - flat
            view /= np.linalg.norm(view, axis=1, keepdims=True)
            ok &= np.einsum("ij,ij->i", n, view) > np.cos(np.deg2rad(max_angle_deg))
        if occlusion > 0:
            ok &= rng.random(len(ok)) >= occlusion
        out.append((fr[ok], np.full(ok.sum(), ci), mk[ok], uv[ok]))
    frame = np.concatenate([o[0] for o in out]).astype(np.int64)
    camera = np.concatenate([o[1] for o in out]).astype(np.int64)
    marker = np.concatenate([o[2] for o in out]).astype(np.int64)
    truth = np.vstack([o[3] for o in out]) if out else np.zeros((0, 2))
    order = np.lexsort((marker, camera, frame))
    frame, camera, marker, truth = frame[order], camera[order], marker[order], truth[order]
    xy = truth + rng.normal(0.0, sigma_px, truth.shape) if sigma_px > 0 else truth.copy()
    return SimObservations(frame, camera, xy, marker, rig.names, truth)


def plate_poses(rig: CameraSet, n_poses: int, *, spread: float = 0.8, tilt_deg=(15.0, 40.0),
                near: int = 0, near_distance: float = 3.0, plate_extent: float = 1.8,
                near_tilt_deg=(25.0, 45.0),
                seed: int = 0) -> np.ndarray:
    """Plate → world transforms ``(n_poses + near · N, 4, 4)`` in front of the rig's cameras.

    Pose ``i < n_poses`` faces camera ``i mod N`` at an angle in between it and its
    neighbour, tilted by ``tilt_deg`` about random in-plane axes, centred within ``spread``
    metres of the volume centre (``rig.metadata["target"]``). Then, for each camera, ``near``
    poses at ``near_distance`` metres (tilted by 25–45°, shifted across its image as far
    as a plate of diagonal ``plate_extent`` metres stays in view) where the plate fills
    much of that camera's view, as one records for the internal parameters. The plate frame: X along the rows, Y along the columns, Z out
    of the marker side.
    """
    rng = np.random.default_rng(seed)
    target = np.asarray(rig.metadata.get("target", (0.0, 0.0, 1.0)), float)
    centers = np.array([c.center for c in rig])
    T = np.zeros((n_poses, 4, 4))
    for i in range(n_poses):
        a = centers[i % len(rig)] - target
        b = centers[(i + 1) % len(rig)] - target
        w = rng.uniform(0.2, 0.8) if len(rig) > 1 else 0.0
        normal = (1 - w) * a / np.linalg.norm(a) + w * b / np.linalg.norm(b)
        normal /= np.linalg.norm(normal)
        axis = np.cross(normal, rng.normal(size=3))
        axis /= np.linalg.norm(axis)
        ang = np.deg2rad(rng.uniform(*tilt_deg))
        normal = normal * np.cos(ang) + np.cross(axis, normal) * np.sin(ang)
        x = np.cross((0.0, 0.0, 1.0), normal)
        x /= np.linalg.norm(x)
        roll = rng.uniform(-np.pi, np.pi)
        y = np.cross(normal, x)
        x, y = np.cos(roll) * x + np.sin(roll) * y, -np.sin(roll) * x + np.cos(roll) * y
        T[i, :3, :3] = np.column_stack([x, y, normal])
        T[i, :3, 3] = target + rng.uniform(-spread, spread, 3) * (1.0, 1.0, 0.5)
        T[i, 3, 3] = 1.0
    out = [T]
    for cam in rig if near else ():
        for _ in range(near):
            Tn = np.eye(4)
            w, h = cam.size
            half = 0.5 * plate_extent * cam.K[0, 0] / near_distance  # px, worst case
            room = np.maximum(np.array([w, h]) / 2 - half - 10.0, 0.0)
            shift = rng.uniform(-1, 1, 2) * room / cam.K[0, 0] * near_distance
            center = cam.center + cam.R.T @ np.array([shift[0], shift[1], near_distance])
            normal = -cam.R[2]
            axis = np.cross(normal, rng.normal(size=3))
            axis /= np.linalg.norm(axis)
            ang = np.deg2rad(rng.uniform(*near_tilt_deg))
            normal = normal * np.cos(ang) + np.cross(axis, normal) * np.sin(ang)
            x = np.cross(rng.normal(size=3), normal)
            x /= np.linalg.norm(x)
            Tn[:3, :3] = np.column_stack([x, np.cross(normal, x), normal])
            Tn[:3, 3] = center
            out.append(Tn[None])
    return np.concatenate(out)


def plate_recording(rig: CameraSet, local, poses, *, sigma_px: float = 0.05,
                    occlusion: float = 0.0, seed: int = 0, center_local: bool = True):
    """Observations of a plate with marker coordinates ``local (M, 3)`` in ``poses (P, 4, 4)``.

    With ``center_local`` the plate's centre (not its first marker) sits at each pose's
    origin. Returns ``(obs, world_points (P, M, 3), reference (4, 4))`` where ``reference``
    maps plate coordinates of pose 0 to the world (the frame a plate calibration uses).
    """
    local = np.asarray(local, float)
    shift = local.mean(axis=0) * (1, 1, 0) if center_local else np.zeros(3)
    poses = np.asarray(poses, float)
    X = np.einsum("pij,mj->pmi", poses[:, :3, :3], local - shift) + poses[:, None, :3, 3]
    obs = observe(rig, X, sigma_px=sigma_px, normals=poses[:, :3, 2], occlusion=occlusion,
                  seed=seed)
    ref = poses[0].copy()
    ref[:3, 3] = ref[:3, 3] - ref[:3, :3] @ shift
    return obs, X, ref


def control_object(size=(2.5, 2.5, 1.6), n=(5, 5, 4), *, center=(0.0, 0.0, 1.0)) -> np.ndarray:
    """A 3-D lattice of control points ``(n_x n_y n_z, 3)`` of extent ``size`` around ``center``."""
    axes = [np.linspace(-s / 2, s / 2, k) for s, k in zip(size, n, strict=True)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return g + np.asarray(center, float)


def control_recording(rig: CameraSet, points, *, sigma_px: float = 0.05, occlusion: float = 0.0,
                      seed: int = 0) -> SimObservations:
    """Observations (one frame, ``frame = 0``) of the control points ``(M, 3)`` (spherical markers)."""
    return observe(rig, np.asarray(points, float)[None], sigma_px=sigma_px, occlusion=occlusion,
                   seed=seed)
