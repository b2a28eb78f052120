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
* Analog channels (:class:`Analog`, force-plate and EMG signals) run at their own rate:
  sample ``j`` is ``j / analog.rate`` seconds after the first frame (C3D stores a whole number
  of samples per frame, so ``analog.rate`` is a whole multiple of ``rate`` in a C3D file).
* Events (:class:`Event`) carry C3D's time: seconds from frame number 1 (time 0), so an event
  falls on frame number ``1 + time * rate`` (:meth:`Take.event_frames`).
* Force platforms (:class:`ForcePlatform`) are in metres in the take's axes, like ``xyz``;
  their channels index ``analog.labels``.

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

__all__ = ["Take", "Analog", "ForcePlatform", "Event", "up_axis_rotation", "unique_labels"]


@dataclass(frozen=True, eq=False, kw_only=True)
class Analog:
    """Analog channels sampled together at one rate, in physical units.

    Parameters
    ----------
    samples : (N, A) float64
        Value of every channel at every sample, in its ``units`` (C3D: ``(stored - offset)
        × scale × gen_scale``).
    labels : sequence of str, length A
        Unique, non-empty channel labels.
    rate : float
        Samples per second (> 0).
    units : sequence of str, length A, optional
        Units of every channel (``"N"``, ``"Nmm"``, ``"V"``, ...); default ``""``.
    descriptions : sequence of str, length A, optional
    scales : (A,) float64, optional
        C3D ``ANALOG:SCALE``: physical units per stored unit (with ``gen_scale``; 0 in some
        files for unused channels). None: not known (a writer chooses); the readers always
        give them, so a file read and written again keeps its stored values.
    offsets : (A,) int64, optional
        C3D ``ANALOG:OFFSET``, subtracted from the stored value; default 0.
    gen_scale : float
        C3D ``ANALOG:GEN_SCALE``, common to every channel; default 1.
    """

    samples: np.ndarray
    labels: list[str]
    rate: float
    units: list[str] | None = None
    descriptions: list[str] | None = None
    scales: np.ndarray | None = None
    offsets: np.ndarray | None = None
    gen_scale: float = 1.0

    def __post_init__(self):
        samples = np.array(self.samples, dtype=np.float64)
        if samples.ndim != 2:
            raise InputError(
                f"analog samples must have shape (N, A) (samples, channels); got {samples.shape}"
            )
        n = samples.shape[1]
        labels = _labels(self.labels, n, "analog channel")
        rate = float(self.rate)
        if not np.isfinite(rate) or rate <= 0:
            raise InputError(f"the analog rate must be a positive number of Hz; got {self.rate!r}")
        texts = {}
        for name in ("units", "descriptions"):
            values = (
                [""] * n if getattr(self, name) is None else [str(v) for v in getattr(self, name)]
            )
            if len(values) != n:
                raise InputError(
                    f"analog {name} must have one entry per channel ({n}); got {len(values)}"
                )
            texts[name] = values
        scales = None
        if self.scales is not None:
            scales = _channel_numbers(self.scales, n, "scales")
            if not np.all(np.isfinite(scales)):
                raise InputError(f"analog scales must be finite; got {scales}")
        offsets = (
            np.zeros(n) if self.offsets is None else _channel_numbers(self.offsets, n, "offsets")
        )
        if np.any(offsets != np.round(offsets)) or np.any(np.abs(offsets) > 65535):
            raise InputError(
                f"analog offsets must be whole numbers of stored units (C3D stores them as "
                f"16-bit integers); got {offsets}"
            )
        gen_scale = float(self.gen_scale)
        if not np.isfinite(gen_scale):
            raise InputError(f"gen_scale must be a finite number; got {self.gen_scale!r}")
        for name, value in (
            ("samples", samples),
            ("labels", labels),
            ("rate", rate),
            ("scales", scales),
            ("offsets", offsets.astype(np.int64)),
            ("gen_scale", gen_scale),
            *texts.items(),
        ):
            object.__setattr__(self, name, value)

    @property
    def n_samples(self) -> int:
        return self.samples.shape[0]

    @property
    def n_channels(self) -> int:
        return self.samples.shape[1]

    def times(self) -> np.ndarray:
        """``(N,)`` float64 seconds after the take's first frame: ``arange(N) / rate``."""
        return np.arange(self.n_samples) / self.rate


@dataclass(frozen=True, eq=False, kw_only=True)
class ForcePlatform:
    """One force platform: where it lies and which analog channels it drives.

    Parameters
    ----------
    type : int
        C3D ``FORCE_PLATFORM:TYPE`` (1-4: 6 channels Fx Fy Fz Mx My Mz for 2 and 4, 8 for 3).
    corners : (4, 3) float64
        The four corners in metres in the take's axes (C3D order: the +x +y quadrant first).
    origin : (3,) float64
        C3D ``ORIGIN`` in metres: the sensor origin relative to the plate's centre, in the
        plate's own axes.
    channels : sequence of int
        Indices (0-based) into the take's ``analog.labels``.
    calibration : (R, C) float64, optional
        C3D ``CAL_MATRIX`` of this plate (types 3 and 4), element ``[i, j]`` as stored.
    """

    type: int
    corners: np.ndarray
    origin: np.ndarray
    channels: tuple[int, ...] = ()
    calibration: np.ndarray | None = None

    def __post_init__(self):
        corners = np.array(self.corners, dtype=np.float64)
        origin = np.array(self.origin, dtype=np.float64).ravel()
        if corners.shape != (4, 3) or origin.shape != (3,):
            raise InputError(
                f"a force platform needs corners of shape (4, 3) and an origin of 3 values; got "
                f"{corners.shape} and {origin.shape}"
            )
        channels = tuple(int(c) for c in self.channels)
        if any(c < 0 for c in channels):
            raise InputError(f"force platform channels are 0-based indices; got {channels}")
        calibration = None
        if self.calibration is not None:
            calibration = np.array(self.calibration, dtype=np.float64)
            if calibration.ndim != 2:
                raise InputError(f"a calibration matrix must be 2-D; got {calibration.shape}")
        object.__setattr__(self, "type", int(self.type))
        for name, value in (
            ("corners", corners),
            ("origin", origin),
            ("channels", channels),
            ("calibration", calibration),
        ):
            object.__setattr__(self, name, value)


@dataclass(frozen=True, eq=False, kw_only=True)
class Event:
    """One labelled instant (a foot strike, a toe off, ...).

    Parameters
    ----------
    label : str
        What happened (C3D ``EVENT:LABELS``: ``"Foot Strike"``, ``"RHS"``, ...).
    time : float
        Seconds from frame number 1 (C3D ``EVENT:TIMES``): frame ``1 + time * rate``.
    context : str
        C3D ``EVENT:CONTEXTS`` (``"Left"``, ``"Right"``, ``"General"``, ...).
    subject, description : str
    """

    label: str
    time: float
    context: str = ""
    subject: str = ""
    description: str = ""

    def __post_init__(self):
        time = float(self.time)
        if not np.isfinite(time):
            raise InputError(f"an event time must be a finite number of seconds; got {self.time!r}")
        object.__setattr__(self, "time", time)
        for name in ("label", "context", "subject", "description"):
            object.__setattr__(self, name, str(getattr(self, name)).strip())

    @property
    def name(self) -> str:
        """Context and label, e.g. ``"Left Foot Strike"`` (``"event"`` when both are empty)."""
        return " ".join(part for part in (self.context, self.label) if part) or "event"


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
    analog : Analog, optional
        Analog channels recorded with the take (force plates, EMG, ...).
    force_platforms : sequence of ForcePlatform
        Their channels index ``analog.labels``.
    events : sequence of Event
    """

    xyz: np.ndarray
    labels: list[str]
    rate: float
    first_frame: int = 1
    residual: np.ndarray | None = None
    cameras: np.ndarray | None = None
    camera_mask: np.ndarray | None = None
    metadata: dict = field(default_factory=dict)
    analog: Analog | None = None
    force_platforms: tuple[ForcePlatform, ...] = ()
    events: tuple[Event, ...] = ()

    def __post_init__(self):
        xyz = np.array(self.xyz, dtype=np.float64)
        if xyz.ndim != 3 or xyz.shape[2] != 3:
            raise InputError(f"xyz must have shape (F, K, 3); got shape {xyz.shape}")
        n_frames, n_markers = xyz.shape[:2]
        labels = _labels(self.labels, n_markers, f"marker (from xyz of shape {xyz.shape})")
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
        self._set_channels()

    def _set_channels(self) -> None:
        if self.analog is not None and not isinstance(self.analog, Analog):
            raise InputError(f"analog must be a core.take.Analog; got {type(self.analog).__name__}")
        n_channels = 0 if self.analog is None else self.analog.n_channels
        platforms = tuple(self.force_platforms)
        for i, platform in enumerate(platforms):
            if not isinstance(platform, ForcePlatform):
                kind = type(platform).__name__
                raise InputError(f"force_platforms must hold core.take.ForcePlatform; got {kind}")
            if any(c >= n_channels for c in platform.channels):
                raise InputError(
                    f"force platform {i + 1} uses analog channels {list(platform.channels)} "
                    f"(0-based), but the take has {n_channels} analog channels; give the take "
                    "its analog data or fix the channel indices"
                )
        events = tuple(self.events)
        if not all(isinstance(event, Event) for event in events):
            raise InputError("events must hold core.take.Event")
        object.__setattr__(self, "force_platforms", platforms)
        object.__setattr__(self, "events", tuple(sorted(events, key=lambda e: e.time)))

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

    def event_frames(self) -> np.ndarray:
        """``(E,)`` float64 frame numbers of the events: ``1 + time * rate`` (C3D's time 0 is
        frame number 1, whatever ``first_frame`` is)."""
        return 1.0 + np.array([event.time for event in self.events], dtype=np.float64) * self.rate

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


def _labels(values, n: int, what: str) -> list[str]:
    labels = [str(label) for label in values]
    if len(labels) != n:
        raise InputError(f"labels must have one entry per {what}: {n}; got {len(labels)}")
    if "" in labels or len(set(labels)) != len(labels):
        dupes = sorted({lab for lab in labels if labels.count(lab) > 1})
        raise InputError(
            f"labels must be unique and non-empty; got repeated {dupes}"
            + (" and an empty label" if "" in labels else "")
            + "; make them unique with core.take.unique_labels"
        )
    return labels


def _channel_numbers(values, n: int, name: str) -> np.ndarray:
    a = np.array(values, dtype=np.float64).ravel()
    if a.shape != (n,):
        raise InputError(f"analog {name} must have one value per channel ({n}); got {a.shape}")
    return a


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
        Repeats get ``_2``, ``_3``, ... (``RKNE``, ``RKNE_2``): the lowest suffix that is
        neither a label of the input nor a name given before, so a generated name never
        collides with another label, the same input always gives the same names, and labels
        that are already unique come back unchanged. No ``.001`` suffixes: those are
        Blender's, which adds them when an object of the name exists already.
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
