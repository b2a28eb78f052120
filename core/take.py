"""A take: labelled 3-D marker trajectories over frames, as the file formats hold them.

:class:`Take` is what C3D, TRC and the points CSV read into and write from
(``core.formats.markers3d``), and what reconstruction and tracking produce.

Conventions
-----------
* Coordinates are metres in the file's own axes (C3D and TRC coordinates are not rotated on
  read); ``metadata["up_axis"]`` names the file's vertical (``"+Z"``, ``"+Y"``, ...) and
  :func:`up_axis_rotation` gives the rotation that turns it to Blender's +Z.
* ``residual`` is the RMS reprojection error in pixels; NaN where the sample is missing (or
  its residual unknown); 0 means "interpolated or filtered", as in C3D.
* ``cameras`` counts the cameras that saw the sample (0 where missing or unknown);
  ``camera_mask`` optionally holds which of the first seven cameras did (bit ``i`` = camera
  ``i + 1``), as C3D stores it.
* Frames are consecutive: frame ``i`` of the arrays has number ``first_frame + i`` and time
  ``i / rate`` seconds after the first frame.

Metadata keys used by the readers and writers (all optional): ``source_file``,
``source_format`` (``"c3d"``, ``"trc"``, ``"csv"``), ``source_units`` (``"mm"``, ``"m"``, ...),
``up_axis``, ``x_screen``/``y_screen`` (C3D), ``processing`` (dict: gap filling, filter, ...),
``non_marker_labels`` (labels of model outputs — angles, forces, moments, powers, scalars — that
are not markers), ``point_kinds`` (kind → labels), ``original_labels`` (the file's labels
before they were made unique), ``c3d_parameters`` (every C3D parameter, ``{group: {name:
value}}``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .errors import InputError

__all__ = ["Take", "up_axis_rotation", "unique_labels"]


@dataclass(frozen=True, eq=False, kw_only=True)
class Take:
    """Labelled 3-D marker trajectories of one recording.

    Parameters
    ----------
    xyz : (F, K, 3) float64
        Positions in metres; NaN (all three coordinates) where the marker is missing.
    labels : sequence of str, length K
        Unique, non-empty marker labels.
    rate : float
        Frame rate in Hz (> 0).
    first_frame : int
        Number of the first frame (C3D and TRC count from 1).
    residual : (F, K) float64, optional
        RMS reprojection error in px; NaN where missing or unknown; 0 = interpolated or
        filtered. Default: 0 where valid, NaN where missing.
    cameras : (F, K) int64, optional
        Number of cameras that saw each sample; default 0.
    camera_mask : (F, K) uint8, optional
        Bit ``i`` set when camera ``i + 1`` (of the first seven) saw the sample; None if unknown.
    metadata : dict
        Units of the source, processing applied, source file, axes (see the module docstring).
    """

    xyz: np.ndarray
    labels: list[str]
    rate: float
    first_frame: int = 1
    residual: np.ndarray | None = None
    cameras: np.ndarray | None = None
    camera_mask: np.ndarray | None = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        xyz = np.array(self.xyz, dtype=np.float64)
        if xyz.ndim != 3 or xyz.shape[2] != 3:
            raise InputError(f"xyz must have shape (F, K, 3); got shape {xyz.shape}")
        n_frames, n_markers = xyz.shape[:2]
        labels = [str(label) for label in self.labels]
        if len(labels) != n_markers:
            raise InputError(
                f"labels must have one entry per marker ({n_markers}, from xyz of shape "
                f"{xyz.shape}); got {len(labels)}"
            )
        if "" in labels or len(set(labels)) != len(labels):
            dupes = sorted({lab for lab in labels if labels.count(lab) > 1})
            raise InputError(
                f"labels must be unique and non-empty; got repeated {dupes}"
                + (" and an empty label" if "" in labels else "")
                + "; make them unique with core.take.unique_labels"
            )
        rate = float(self.rate)
        if not np.isfinite(rate) or rate <= 0:
            raise InputError(f"rate must be a positive number of Hz; got {self.rate!r}")
        missing = ~np.isfinite(xyz).all(axis=2)
        xyz[missing] = np.nan
        shape = (n_frames, n_markers)
        if self.residual is None:
            residual = np.where(missing, np.nan, 0.0)
        else:
            residual = _per_sample(self.residual, np.float64, "residual", shape)
            residual[missing] = np.nan
        if self.cameras is None:
            cameras = np.zeros(shape, np.int64)
        else:
            cameras = _per_sample(self.cameras, np.int64, "cameras", shape)
            cameras[missing] = 0
        mask = None
        if self.camera_mask is not None:
            mask = _per_sample(self.camera_mask, np.uint8, "camera_mask", shape)
            mask[missing] = 0
        for name, value in (("xyz", xyz), ("residual", residual), ("cameras", cameras)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "camera_mask", mask)
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "rate", rate)
        object.__setattr__(self, "first_frame", int(self.first_frame))
        object.__setattr__(self, "metadata", dict(self.metadata))

    @property
    def n_frames(self) -> int:
        return self.xyz.shape[0]

    @property
    def n_markers(self) -> int:
        return self.xyz.shape[1]

    def frame_numbers(self) -> np.ndarray:
        """``(F,)`` int64: ``first_frame, first_frame + 1, ...``."""
        return self.first_frame + np.arange(self.n_frames, dtype=np.int64)

    def frame_times(self) -> np.ndarray:
        """``(F,)`` float64 seconds after the first frame: ``arange(F) / rate``."""
        return np.arange(self.n_frames) / self.rate

    def valid(self) -> np.ndarray:
        """``(F, K)`` bool: True where the marker has a position."""
        return ~np.isnan(self.xyz[..., 0])

    def select_markers(self, labels) -> Take:
        """The take restricted to ``labels`` (in that order); unknown labels are an error."""
        labels = [str(label) for label in labels]
        unknown = [label for label in labels if label not in self.labels]
        if unknown:
            raise InputError(f"the take has no markers {unknown}; its labels are {self.labels}")
        where = {label: i for i, label in enumerate(self.labels)}
        index = np.array([where[label] for label in labels], dtype=np.int64)
        return replace(
            self,
            xyz=self.xyz[:, index],
            labels=labels,
            residual=self.residual[:, index],
            cameras=self.cameras[:, index],
            camera_mask=None if self.camera_mask is None else self.camera_mask[:, index],
        )

    def marker_labels(self) -> list[str]:
        """Labels that are markers: all but ``metadata["non_marker_labels"]`` (model outputs)."""
        skip = set(self.metadata.get("non_marker_labels", ()))
        return [label for label in self.labels if label not in skip]


def _per_sample(values, dtype, name: str, shape: tuple[int, int]) -> np.ndarray:
    a = np.asarray(values)
    if a.shape != shape:
        raise InputError(f"{name} must have shape {shape} (frames, markers); got {a.shape}")
    if dtype is not np.float64 and a.size and not np.issubdtype(a.dtype, np.integer):
        finite = np.nan_to_num(a.astype(np.float64), nan=0.0)
        if np.any(finite != np.round(finite)):
            raise InputError(f"{name} must hold integers; got dtype {a.dtype}")
        a = finite
    return np.array(a, dtype=dtype)


def unique_labels(labels, *, empty: str = "M{:03d}") -> list[str]:
    """Labels made unique and non-empty, keeping the first of each name as it is.

    Parameters
    ----------
    labels : sequence of str
    empty : str
        Format for an empty label, given the 1-based marker number (``M007``).

    Returns
    -------
    list of str
        Repeats get ``_2``, ``_3``, ... (``RKNE``, ``RKNE_2``); a generated name never
        collides with another label.
    """
    labels = [str(label).strip() for label in labels]
    taken = set(labels)
    out: list[str] = []
    seen: set[str] = set()
    for i, label in enumerate(labels):
        base = label or empty.format(i + 1)
        name, n = base, 1
        while name in seen or (name != label and name in taken):
            n += 1
            name = f"{base}_{n}"
        seen.add(name)
        out.append(name)
    return out


_AXES = {"+X": (0, 1), "-X": (0, -1), "+Y": (1, 1), "-Y": (1, -1), "+Z": (2, 1), "-Z": (2, -1)}


def up_axis_rotation(metadata) -> np.ndarray:
    """Rotation ``(3, 3)`` taking a file's vertical axis to +Z (Blender's up).

    Apply as ``xyz_blender = xyz @ R.T``.

    Parameters
    ----------
    metadata : dict or str
        A take's metadata (its ``"up_axis"``, else a C3D ``"y_screen"``; missing means +Z)
        or the axis itself: one of ``+X -X +Y -Y +Z -Z``.

    Returns
    -------
    (3, 3) float64
        The smallest proper rotation (determinant +1) mapping the vertical to +Z:
        identity for +Z; +90° about X for +Y (OpenSim's Y-up: ``(x, y, z) → (x, -z, y)``);
        -90° about X for -Y; -90° about Y for +X (``(x, y, z) → (-z, y, x)``); +90° about Y
        for -X; 180° about X for -Z. The horizontal axes follow; the heading is not changed
        beyond what that rotation implies.

    Notes
    -----
    In C3D, ``POINT:Y_SCREEN`` is the axis that points up on the screen, i.e. the vertical
    (Vicon: ``+Z``; many Motion Analysis and OpenSim-derived files: ``+Y``).
    """
    if isinstance(metadata, str):
        axis = metadata
    else:
        axis = metadata.get("up_axis") or metadata.get("y_screen") or "+Z"
    axis = str(axis).strip().upper()
    if axis in ("X", "Y", "Z"):
        axis = "+" + axis
    if axis not in _AXES:
        raise InputError(f"the up axis must be one of {', '.join(_AXES)}; got {axis!r}")
    index, sign = _AXES[axis]
    rotation = np.eye(3)
    if index == 2:
        if sign < 0:
            rotation = np.diag([1.0, -1.0, -1.0])
    elif index == 1:
        rotation = np.array([[1.0, 0, 0], [0, 0, -sign], [0, sign, 0]])
    else:
        rotation = np.array([[0, 0, -sign], [0, 1.0, 0], [sign, 0, 0]])
    return rotation
