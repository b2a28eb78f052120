"""Camera model shared by the whole system: OpenCV pinhole with Brown–Conrady distortion.

Conventions
-----------
- Pixels: x right, y down, the centre of the top-left pixel at (0, 0) (OpenCV).
- World → camera: ``X_c = R @ X + t`` (metres). The camera looks down its +Z axis, +X right,
  +Y down in the image. The world frame is Blender's (right-handed, Z up).
- Distortion: ``dist = (k1, k2, p1, p2, k3)`` applied to normalised coordinates
  ``(x, y) = (X_c / Z_c, Y_c / Z_c)``, giving ``(x', y')`` (:mod:`.distortion`, the
  Brown–Conrady model with its equations), then ``u = fx x' + s y' + cx``,
  ``v = fy y' + cy``, exactly as :func:`cv2.projectPoints` (skew ``s`` is normally 0).

Point arrays are ``(N, 2)`` / ``(N, 3)`` float64.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..errors import InputError
from .distortion import distort_normalized, undistort_normalized

__all__ = [
    "Camera",
    "CameraSet",
    "distort_normalized",
    "undistort_normalized",
    "rodrigues_to_matrix",
    "matrix_to_rodrigues",
    "express_in",
]


def _points(a, dim: int, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == dim:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise InputError(f"{name} must have shape (N, {dim}); got shape {np.shape(a)}")
    return arr


def rodrigues_to_matrix(rvec) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` from a Rodrigues (axis × angle) vector ``(3,)``."""
    r = np.asarray(rvec, dtype=np.float64).reshape(3)
    return cv2.Rodrigues(r)[0]


def matrix_to_rodrigues(R) -> np.ndarray:
    """Rodrigues vector ``(3,)`` of a rotation matrix ``(3, 3)``."""
    return cv2.Rodrigues(np.asarray(R, dtype=np.float64).reshape(3, 3))[0].reshape(3)


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera.

    Parameters
    ----------
    name : str
    size : (int, int)
        Image ``(width, height)`` in pixels.
    K : (3, 3) array_like
        Intrinsic matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``.
    dist : (5,) array_like
        ``(k1, k2, p1, p2, k3)``; shorter vectors are zero-padded.
    R : (3, 3) array_like
        World → camera rotation.
    t : (3,) array_like
        World → camera translation in metres.
    """

    name: str
    size: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        K = np.array(self.K, dtype=np.float64)
        if K.shape != (3, 3):
            raise InputError(f"camera {self.name!r}: K must be 3x3; got shape {K.shape}")
        if K[1, 0] != 0 or np.any(K[2] != (0.0, 0.0, 1.0)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise InputError(
                f"camera {self.name!r}: K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with "
                f"fx, fy > 0; got {K.tolist()}"
            )
        dist = np.zeros(5)
        d = np.asarray(self.dist, dtype=np.float64).ravel()
        if d.size > 5:
            raise InputError(
                f"camera {self.name!r}: expected at most 5 distortion terms "
                f"(k1, k2, p1, p2, k3); got {d.size}"
            )
        dist[: d.size] = d
        R = np.array(self.R, dtype=np.float64)
        if R.shape == (3,):
            R = rodrigues_to_matrix(R)
        if R.shape != (3, 3):
            raise InputError(f"camera {self.name!r}: R must be 3x3; got shape {R.shape}")
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise InputError(f"camera {self.name!r}: R is not a rotation matrix")
        t = np.array(self.t, dtype=np.float64)
        if t.size != 3:
            raise InputError(f"camera {self.name!r}: t must have shape (3,); got shape {t.shape}")
        t = t.reshape(3)
        if np.shape(self.size) != (2,):
            raise InputError(
                f"camera {self.name!r}: size must be (width, height); got {self.size!r}"
            )
        size = (int(self.size[0]), int(self.size[1]))
        if size[0] <= 0 or size[1] <= 0:
            raise InputError(f"camera {self.name!r}: image size must be positive; got {size}")
        for arr in (K, dist, R, t):
            if not np.all(np.isfinite(arr)):
                raise InputError(f"camera {self.name!r}: parameters must be finite")
            arr.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "size", size)

    # --- derived quantities -------------------------------------------------------------
    @property
    def rvec(self) -> np.ndarray:
        """Rodrigues vector ``(3,)`` of :attr:`R`."""
        return matrix_to_rodrigues(self.R)

    @property
    def center(self) -> np.ndarray:
        """Projection centre ``(3,)`` in world coordinates, ``C = -Rᵀ t``."""
        return -self.R.T @ self.t

    @property
    def P(self) -> np.ndarray:
        """Projection matrix ``(3, 4)`` ``K [R | t]`` (distortion not included)."""
        return self.K @ np.column_stack([self.R, self.t])

    def replace(self, **changes) -> Camera:
        """A copy with some fields replaced (``name``, ``size``, ``K``, ``dist``, ``R``, ``t``)."""
        fields = dict(name=self.name, size=self.size, K=self.K, dist=self.dist, R=self.R, t=self.t)
        fields.update(changes)
        return Camera(**fields)

    # --- projection -----------------------------------------------------------------------
    def project(self, X) -> np.ndarray:
        """Project world points to raw (distorted) pixels, as :func:`cv2.projectPoints`.

        Parameters
        ----------
        X : (N, 3) or (3,) array_like
            World points in metres.

        Returns
        -------
        (N, 2) float64
            Pixel coordinates (OpenCV convention). Points at or behind the camera
            (``Z_c <= 0``) give NaN.
        """
        X = _points(X, 3, "X")
        Xc = X @ self.R.T + self.t
        z = Xc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = Xc[:, :2] / z[:, None]
        xy[z <= 0] = np.nan
        xyd = distort_normalized(xy, self.dist)
        K = self.K
        u = K[0, 0] * xyd[:, 0] + K[0, 1] * xyd[:, 1] + K[0, 2]
        v = K[1, 1] * xyd[:, 1] + K[1, 2]
        return np.column_stack([u, v])

    def normalize(self, uv) -> np.ndarray:
        """Raw pixels → undistorted normalised coordinates ``(X_c/Z_c, Y_c/Z_c)``.

        Parameters
        ----------
        uv : (N, 2) or (2,) array_like
            Raw (distorted) pixel coordinates.

        Returns
        -------
        (N, 2) float64
            The inverse of :meth:`project` up to depth; NaN where the distortion cannot be
            inverted (see :func:`undistort_normalized`).
        """
        uv = _points(uv, 2, "uv")
        K = self.K
        y = (uv[:, 1] - K[1, 2]) / K[1, 1]
        x = (uv[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        return undistort_normalized(np.column_stack([x, y]), self.dist)

    def undistort(self, uv) -> np.ndarray:
        """Raw pixels → ideal (distortion-free) pinhole pixels with the same ``K``.

        Parameters
        ----------
        uv : (N, 2) or (2,) array_like
            Raw (distorted) pixel coordinates.

        Returns
        -------
        (N, 2) float64
            ``K @ (x, y, 1)`` of :meth:`normalize`; NaN where it is NaN.
        """
        xy = self.normalize(uv)
        K = self.K
        return np.column_stack(
            [K[0, 0] * xy[:, 0] + K[0, 1] * xy[:, 1] + K[0, 2], K[1, 1] * xy[:, 1] + K[1, 2]]
        )

    def rays(self, uv) -> np.ndarray:
        """Observation vectors (the paper's ``v_i``) of raw pixels.

        Parameters
        ----------
        uv : (N, 2) array_like
            Raw (distorted) pixel coordinates.

        Returns
        -------
        (N, 3) float64
            Unit direction vectors in world coordinates; each ray starts at
            :attr:`center`. NaN where the pixel cannot be undistorted.
        """
        xy = self.normalize(uv)
        d_cam = np.column_stack([xy, np.ones(len(xy))])
        d = d_cam @ self.R  # R^T d for each row
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def in_image(self, uv, margin: float = 0.0) -> np.ndarray:
        """Boolean mask ``(N,)``: pixel inside the image (with optional margin)."""
        uv = _points(uv, 2, "uv")
        w, h = self.size
        return (
            (uv[:, 0] >= -0.5 + margin)
            & (uv[:, 0] <= w - 0.5 - margin)
            & (uv[:, 1] >= -0.5 + margin)
            & (uv[:, 1] <= h - 0.5 - margin)
        )


@dataclass(frozen=True, eq=False)
class CameraSet:
    """Ordered cameras of one calibration plus its metadata (units, method, quality figures)."""

    cameras: tuple[Camera, ...]
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        cams = tuple(self.cameras)
        if not cams:
            raise InputError("a CameraSet needs at least one camera")
        names = [c.name for c in cams]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise InputError(f"camera names must be unique; repeated: {', '.join(dupes)}")
        object.__setattr__(self, "cameras", cams)
        object.__setattr__(self, "metadata", dict(self.metadata))

    def __len__(self) -> int:
        return len(self.cameras)

    def __iter__(self):
        return iter(self.cameras)

    def __getitem__(self, key) -> Camera:
        if isinstance(key, str):
            return self.cameras[self.index(key)]
        return self.cameras[key]

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def index(self, name: str) -> int:
        """Position of the camera called ``name``; raises :class:`InputError` naming the known ones."""
        for i, c in enumerate(self.cameras):
            if c.name == name:
                return i
        raise InputError(
            f"no camera named {name!r} in this calibration; its cameras are: "
            f"{', '.join(self.names)}"
        )

    def replace(self, cameras=None, **metadata) -> CameraSet:
        """A copy with new cameras and/or metadata entries merged in."""
        md = dict(self.metadata)
        md.update(metadata)
        return CameraSet(tuple(cameras) if cameras is not None else self.cameras, md)


def express_in(rig: CameraSet, T) -> CameraSet:
    """The cameras of ``rig`` in the frame whose pose in the world is ``T (4, 4)``.

    A point ``X'`` of the new frame is ``X = T[:3, :3] X' + T[:3, 3]`` in the old one, so
    ``R' = R T_R`` and ``t' = R T_t + t``.
    """
    T = np.asarray(T, float)
    cams = [c.replace(R=c.R @ T[:3, :3], t=c.R @ T[:3, 3] + c.t) for c in rig]
    return rig.replace(cameras=cams)
