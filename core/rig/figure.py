"""The built-in figure: a humanoid kinematic model and its forward kinematics.

The figure is defined as data in ``assets/figure/primas_figure.toml`` (22 segments, a T-pose)
so that the Blender armature and this module use the same numbers. Frames and conventions:

* World: Blender's, right-handed, metres, Z up; the figure stands on the floor ``z = 0``,
  faces -Y, and its left is +X.
* Segment rest frames are Blender's ``bone.matrix_local`` for a bone with the segment's
  ``head``, ``tail`` and ``roll``: origin at the head, local Y along ``tail - head``, and
  local X, Z from Blender's ``vec_roll_to_mat3``: ``R = B @ R_y(roll)``, where ``B`` is the
  minimal rotation taking (0, 1, 0) onto the unit bone vector ``n = (x, y, z)``::

      B = [[1 - x²/θ,  x,  -xz/θ  ],
           [-x,        y,  -z     ],        θ = 1 + y
           [-xz/θ,     z,  1 - z²/θ]]

  (with Blender's small-θ series and its ``diag(-1, -1, 1)`` for bones along -Y).
* Pose: each segment's local rotation ``Q`` is relative to its rest frame and expressed in
  it, exactly like a Blender pose bone's ``rotation_quaternion``. Forward kinematics::

      W_root = [R_root @ Q_root | t]                  t: root translation (pelvis head, world)
      W_s    = W_parent @ (Rest_parent⁻¹ @ Rest_s) @ [Q_s | 0]

  which is Blender's ``pose_bone.matrix`` for bones that inherit rotation. For the root bone,
  Blender's pose location is ``R_root.T @ (t - head_root)``.
* Quaternions are scipy's scalar-last ``(x, y, z, w)``; Blender's ``rotation_quaternion``
  is ``(w, x, y, z)``.

Its procedural walk is :func:`core.synth.gait.walk`.

Reference: Blender source, ``BKE_armature.cc: vec_roll_to_mat3_normalized``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import FileFormatError, InputError
from ..formats.files import ASSETS
from .reading import read_rig_file

__all__ = [
    "DEFAULT_FIGURE",
    "Segment",
    "Figure",
    "Motion",
    "blender_pose",
    "bone_matrices",
    "roll_for_axis",
    "load_figure",
    "forward_kinematics",
    "contact_points",
    "static_pose",
]

DEFAULT_FIGURE = ASSETS / "figure" / "primas_figure.toml"
"""The built-in figure's definition file."""

_SAFE_THRESHOLD = 6.1e-3  # Blender's thresholds in vec_roll_to_mat3_normalized
_CRITICAL_THRESHOLD = 2.5e-4


# --- the definition ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Segment:
    """One segment (Blender bone) of a figure, in the rest pose.

    Attributes
    ----------
    name : str
    parent : str or None
        None for the root.
    head, tail : (3,) float64
        Rest positions (world, metres) of the joint and of the far end.
    roll : float
        Blender's bone roll in radians.
    radius : (2,) float64
        Radii of the occluding body at head and tail (metres).
    contacts : (K, 3) float64
        Floor-contact points in the segment's local frame (K may be 0).
    """

    name: str
    parent: str | None
    head: np.ndarray
    tail: np.ndarray
    roll: float
    radius: np.ndarray
    contacts: np.ndarray

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.tail - self.head))


@dataclass(frozen=True, eq=False)
class Figure:
    """A kinematic tree of segments in hierarchy order (every parent before its children).

    Attributes
    ----------
    name : str
    segments : tuple of Segment
    parents : (S,) int
        Index of each segment's parent, -1 for the root (index 0).
    rest : (S, 4, 4) float64
        Rest frames in the world (Blender's ``bone.matrix_local``).
    offsets : (S, 4, 4) float64
        ``rest[parent]⁻¹ @ rest[s]`` (the root's is its rest frame).
    """

    name: str
    segments: tuple[Segment, ...]
    parents: np.ndarray
    rest: np.ndarray
    offsets: np.ndarray

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.segments)

    def __len__(self) -> int:
        return len(self.segments)

    def index(self, name: str) -> int:
        """Position of the segment called ``name``."""
        try:
            return self.names.index(name)
        except ValueError:
            raise InputError(
                f"the figure {self.name!r} has no segment {name!r}; its segments are "
                f"{', '.join(self.names)}"
            ) from None


def bone_matrices(heads, tails, rolls) -> np.ndarray:
    """Blender's rest matrices (``bone.matrix_local``) of bones given head, tail and roll.

    Parameters
    ----------
    heads, tails : (N, 3) array_like
        Bone ends in armature space (metres).
    rolls : (N,) array_like
        Bone rolls in radians (``edit_bone.roll``).

    Returns
    -------
    (N, 4, 4) float64
        ``[[R, head], [0, 1]]`` with ``R = B(n) @ R_y(roll)``, ``n = (tail - head)/|tail - head|``
        (see the module docstring for ``B``): local Y along the bone.
    """
    heads = np.asarray(heads, dtype=np.float64).reshape(-1, 3)
    tails = np.asarray(tails, dtype=np.float64).reshape(-1, 3)
    rolls = np.asarray(rolls, dtype=np.float64).reshape(-1)
    vec = tails - heads
    length = np.linalg.norm(vec, axis=1)
    if np.any(length <= 0):
        raise InputError("bones need tail != head; got a zero-length bone")
    x, y, z = (vec / length[:, None]).T
    theta = 1.0 + y
    theta_alt = x * x + z * z
    regular = (theta > _SAFE_THRESHOLD) | (theta_alt > _CRITICAL_THRESHOLD**2)
    theta = np.where(theta <= _SAFE_THRESHOLD, theta_alt * 0.5 + theta_alt**2 * 0.125, theta)
    theta = np.where(regular, theta, 1.0)
    b = np.empty((len(x), 3, 3))
    b[:, 0] = np.stack([1 - x * x / theta, x, -x * z / theta], axis=1)
    b[:, 1] = np.stack([-x, y, -z], axis=1)
    b[:, 2] = np.stack([-x * z / theta, z, 1 - z * z / theta], axis=1)
    b[~regular] = np.diag([-1.0, -1.0, 1.0])
    out = np.zeros((len(x), 4, 4))
    out[:, :3, :3] = b @ _rot("y", rolls)
    out[:, :3, 3] = heads
    out[:, 3, 3] = 1.0
    return out


def roll_for_axis(head, tail, axis) -> float:
    """The roll (radians) that turns a bone's local X onto ``axis`` projected ⟂ the bone.

    Blender's "Recalculate Roll" with a given axis: near -Y the roll-0 frame twists quickly
    with the bone direction, so the rolls of forward-pointing bones (feet, toes) come from
    here. ``axis`` must not be parallel to the bone.
    """
    zero = bone_matrices(head, tail, 0.0)[0, :3, :3]
    y = zero[:, 1]
    target = np.asarray(axis, dtype=np.float64) - (np.dot(axis, y)) * y
    if np.linalg.norm(target) < 1e-9:
        raise InputError(f"axis {axis} is parallel to the bone; pick another axis for its X")
    # R_y(roll) turns local X towards -local Z: X' = cos(roll) X - sin(roll) Z
    return float(np.arctan2(-np.dot(target, zero[:, 2]), np.dot(target, zero[:, 0])))


def _vector(table, key, where, path, *, length=3):
    value = table.get(key)
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (length,) or not np.all(np.isfinite(arr)):
        raise FileFormatError(
            f"{path}: [segments.{where}] {key} must be {length} finite numbers; got {value!r}"
        )
    return arr


def load_figure(path=None) -> Figure:
    """Read a figure definition (TOML; the built-in figure when ``path`` is None).

    Raises
    ------
    InputError
        The file does not exist or cannot be read (naming it).
    FileFormatError
        The file is not TOML, a segment lacks ``head``/``tail``/``roll``, has a zero length,
        names an unknown parent or comes before its parent, or there is not exactly one root.
    """
    path = Path(DEFAULT_FIGURE if path is None else path)
    doc = read_rig_file(path, "figure file")
    table = doc.get("segments")
    if not isinstance(table, dict) or not table:
        raise FileFormatError(f"{path}: no [segments.NAME] tables; define at least the root")
    segments = []
    for name, seg in table.items():
        if not isinstance(seg, dict):
            raise FileFormatError(f"{path}: segments.{name} must be a table [segments.{name}]")
        parent = seg.get("parent")
        if parent is not None and parent not in [s.name for s in segments]:
            raise FileFormatError(
                f"{path}: segment {name!r} names the parent {parent!r}, which is not defined "
                "before it; list every parent before its children"
            )
        if (parent is None) != (not segments):
            why = "has no parent" if parent is None else "is first"
            raise FileFormatError(f"{path}: segment {name!r} {why}; the first segment must be "
                                  "the only one without a parent (the root)")  # fmt: skip
        head, tail = _vector(seg, "head", name, path), _vector(seg, "tail", name, path)
        if np.linalg.norm(tail - head) < 1e-6:
            raise FileFormatError(f"{path}: segment {name!r} has tail == head; give it a length")
        roll = seg.get("roll")
        if isinstance(roll, bool) or not isinstance(roll, (int, float)) or not np.isfinite(roll):
            raise FileFormatError(
                f"{path}: segment {name!r} needs roll = a number of degrees; got {roll!r}"
            )
        radius = _vector(seg, "radius", name, path, length=2) if "radius" in seg else np.zeros(2)
        contacts = np.asarray(seg.get("contacts", np.zeros((0, 3))), dtype=np.float64)
        if contacts.ndim != 2 or contacts.shape[1] != 3:
            raise FileFormatError(
                f"{path}: segment {name!r} contacts must be a list of [x, y, z]; got {contacts.shape}"
            )
        segments.append(Segment(name, parent, head, tail, np.radians(roll), radius, contacts))
    rest = bone_matrices(
        [s.head for s in segments], [s.tail for s in segments], [s.roll for s in segments]
    )
    names = [s.name for s in segments]
    parents = np.array([-1 if s.parent is None else names.index(s.parent) for s in segments])
    offsets = rest.copy()
    offsets[1:] = np.linalg.inv(rest[parents[1:]]) @ rest[1:]
    # contact points are given in the world rest pose; store them in the local frame
    segments = [replace(s, contacts=(s.contacts - s.head) @ rest[i, :3, :3])
                for i, s in enumerate(segments)]  # fmt: skip
    return Figure(
        str(doc.get("figure", {}).get("name", path.stem)), tuple(segments), parents, rest, offsets
    )


# --- kinematics -------------------------------------------------------------------------------


def _rot(axis: str, angle) -> np.ndarray:
    """Rotation matrices (..., 3, 3) about a coordinate axis by ``angle`` radians."""
    angle = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    one, zero = np.ones_like(angle), np.zeros_like(angle)
    rows = {
        "x": [[one, zero, zero], [zero, c, -s], [zero, s, c]],
        "y": [[c, zero, s], [zero, one, zero], [-s, zero, c]],
        "z": [[c, -s, zero], [s, c, zero], [zero, zero, one]],
    }[axis]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def _as_matrices(rotations, frames: int, count: int) -> np.ndarray:
    rotations = np.asarray(rotations, dtype=np.float64)
    if rotations.shape == (frames, count, 3, 3):
        return rotations
    if rotations.shape == (frames, count, 4):
        return Rotation.from_quat(rotations.reshape(-1, 4)).as_matrix().reshape(frames, count, 3, 3)
    raise InputError(
        f"rotations must be (F, S, 3, 3) matrices or (F, S, 4) quaternions (x, y, z, w) with "
        f"F = {frames} frames and S = {count} segments; got shape {rotations.shape}"
    )


def forward_kinematics(figure: Figure, root_translation, rotations) -> np.ndarray:
    """World transforms of every segment, vectorised over frames.

    Parameters
    ----------
    figure : Figure
    root_translation : (F, 3) array_like
        World position of the root segment's head (metres).
    rotations : (F, S, 3, 3) or (F, S, 4) array_like
        Local rotations relative to the rest pose, in each segment's rest frame (matrices,
        or scipy quaternions ``(x, y, z, w)``).

    Returns
    -------
    (F, S, 4, 4) float64
        ``W_s`` of the module docstring; with identity rotations and the rest head as the
        translation these are ``figure.rest``.
    """
    root_translation = np.asarray(root_translation, dtype=np.float64)
    if root_translation.ndim != 2 or root_translation.shape[1] != 3:
        raise InputError(f"root_translation must be (F, 3); got shape {root_translation.shape}")
    frames, count = len(root_translation), len(figure)
    rot = _as_matrices(rotations, frames, count)
    out = np.zeros((frames, count, 4, 4))
    out[..., 3, 3] = 1.0
    out[:, 0, :3, :3] = figure.rest[0, :3, :3] @ rot[:, 0]
    out[:, 0, :3, 3] = root_translation
    for s in range(1, count):
        parent = out[:, figure.parents[s]]
        off = figure.offsets[s]
        out[:, s, :3, :3] = parent[:, :3, :3] @ (off[:3, :3] @ rot[:, s])
        out[:, s, :3, 3] = parent[:, :3, :3] @ off[:3, 3] + parent[:, :3, 3]
    return out


def contact_points(figure: Figure, transforms) -> np.ndarray:
    """World positions (F, K, 3) of all floor-contact points (segment order) per frame."""
    transforms = np.asarray(transforms, dtype=np.float64)
    parts = [
        np.einsum("fij,kj->fki", transforms[:, i, :3, :3], s.contacts)
        + transforms[:, i, None, :3, 3]
        for i, s in enumerate(figure.segments)
        if len(s.contacts)
    ]
    return np.concatenate(parts, axis=1) if parts else np.zeros((len(transforms), 0, 3))


@dataclass(frozen=True, eq=False)
class Motion:
    """A performance of a figure.

    Attributes
    ----------
    rate : float
        Frames per second.
    root_translation : (F, 3) float64
        World position of the root's head.
    rotations : (F, S, 4) float64
        Local rotations as scipy quaternions ``(x, y, z, w)``, sign-continuous over frames.
    transforms : (F, S, 4, 4) float64
        World transforms from :func:`forward_kinematics`.
    segment_names : tuple of str
    """

    rate: float
    root_translation: np.ndarray
    rotations: np.ndarray
    transforms: np.ndarray
    segment_names: tuple[str, ...]

    @property
    def frames(self) -> int:
        return len(self.root_translation)

    @property
    def times(self) -> np.ndarray:
        """(F,) seconds from the first frame."""
        return np.arange(self.frames) / self.rate

    @property
    def matrices(self) -> np.ndarray:
        """(F, S, 3, 3) local rotation matrices."""
        f, s = self.rotations.shape[:2]
        return Rotation.from_quat(self.rotations.reshape(-1, 4)).as_matrix().reshape(f, s, 3, 3)


def blender_pose(figure: Figure, motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """A motion as Blender pose-bone channels (``location``, ``rotation_quaternion``).

    Returns
    -------
    location : (F, 3) float64
        The root bone's pose location, ``R_root.T @ (t - head_root)``; other bones have none.
    quaternions : (F, S, 4) float64
        Every bone's ``rotation_quaternion`` in Blender's ``(w, x, y, z)`` order.
    """
    rest = figure.rest[0]
    location = (motion.root_translation - rest[:3, 3]) @ rest[:3, :3]
    return location, np.roll(motion.rotations, 1, axis=-1)


def _motion(figure, rate, root_translation, local_matrices) -> Motion:
    f, s = local_matrices.shape[:2]
    quat = Rotation.from_matrix(local_matrices.reshape(-1, 3, 3)).as_quat().reshape(f, s, 4)
    if f > 1:  # q and -q are one rotation: pick signs so consecutive frames agree
        flips = np.einsum("fsi,fsi->fs", quat[1:], quat[:-1]) < 0
        sign = np.concatenate([np.ones((1, s)), np.cumprod(np.where(flips, -1.0, 1.0), axis=0)])
        quat = quat * sign[..., None]
    transforms = forward_kinematics(figure, root_translation, local_matrices)
    return Motion(float(rate), root_translation, quat, transforms, figure.names)


def _check_frames_rate(frames, rate):
    if not isinstance(frames, (int, np.integer)) or frames < 1:
        raise InputError(f"frames must be a positive integer; got {frames!r}")
    if not np.isfinite(rate) or rate <= 0:
        raise InputError(f"rate must be a positive number of frames per second; got {rate!r}")


def static_pose(figure: Figure, *, frames: int = 1, rate: float = 100.0) -> Motion:
    """The rest pose (T-pose, feet on the floor) held for ``frames`` frames.

    Its transforms equal ``figure.rest``: the static frame for rest-pose calibration.
    """
    _check_frames_rate(frames, rate)
    root = np.repeat(figure.rest[None, 0, :3, 3], frames, axis=0)
    eye = np.broadcast_to(np.eye(3), (frames, len(figure), 3, 3)).copy()
    return _motion(figure, rate, root, eye)
