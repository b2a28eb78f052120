"""C3D files: a pure-numpy reader and writer of 3-D points, analog channels, force platforms
and events (no ezc3d needed).

The reader handles every processor format of the C3D specification (https://www.c3d.org):
Intel (processor byte 84: little-endian integers, IEEE floats), DEC (85: little-endian
integers, VAX F floats) and SGI/MIPS (86: big-endian integers and IEEE floats); integer
storage (coordinates scaled by ``POINT:SCALE``) and float storage (negative ``POINT:SCALE``).
Analog channels, force platforms and events are read into the take's ``analog``,
``force_platforms`` and ``events`` and written back (:mod:`core.formats.c3d_analog`,
:mod:`core.formats.c3d_events`); rotations (the ROTATION group) are ignored.

Layout of a C3D file (512-byte blocks; 16-bit "words", counted from 1)::

    block 1        header: word 1 = parameter block | 0x50, 2 = points, 3 = analog values
                   per frame, 4/5 = first/last frame, 7-8 = scale (float), 9 = data start
                   block, 10 = analog samples per frame, 11-12 = rate (float)
    block 2..      parameters: 4 bytes (-, 0x50, number of blocks, processor), then records
                   (name length (negative = locked), id (negative = group), name, 16-bit
                   offset to the next record, and for a parameter: type (-1 char, 1 byte,
                   2 int16, 4 float), dimensions, data in Fortran order, description)
    DATA_START..   per frame: (x, y, z, w) per point, then the analog values (samples per
                   frame × ANALOG:USED, sample by sample)

The 4th word ``w`` of a point packs the sample's state: negative = missing; otherwise the high
byte is the camera mask (bit ``i`` = camera ``i + 1`` of the first seven saw it) and the low
byte the residual in units of ``|POINT:SCALE|`` (0 = interpolated or filtered). In float
files ``w`` is a float holding that integer. This follows c3d.org, whose example word
0x3E10 (cameras 2-6, residual 16 × 0.0833 = 1.333) is the first sample of the c3d.org file
Eb015pi.c3d; py-c3d reads it so too (``residual = w & 0xFF``, ``cameras = (w & 0x7F00) >> 8``).
ezc3d 1.7 takes the two bytes the other way round (its "residual" is the high byte) and
misreads them in float files (https://github.com/pyomeca/ezc3d/issues/386). In the Motion
Analysis EVaRT file of the shared data, frame 1's first word is 0x3914: residual 0x14 = 20 ×
0.0681 = 1.36 mm here, 0x39 = 57 × 0.0681 = 3.88 for ezc3d (cameras 1, 4, 5, 6 here).

A file cut short (an Optotrak export whose header says 1149 frames with 29 in the file) is
read to its last complete frame, with a warning in ``metadata["warnings"]`` giving both counts
and ``metadata["frames_promised"]``; only a file without one complete frame is refused.

DEC floats are VAX F floats (see :mod:`core.formats.c3d_parameters`).

Frame count: ``POINT:FRAMES`` (int16 read as unsigned, or a float as c3d.org recommends
beyond 65535), else the header; ``TRIAL:ACTUAL_START_FIELD``/``ACTUAL_END_FIELD`` (two
16-bit words each, low word first) or ``POINT:LONG_FRAMES`` when they give more. The writer
stores FRAMES as a 16-bit integer (65535 for longer takes, whose count is in TRIAL), since
ezc3d refuses a float FRAMES.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import FileFormatError, InputError
from ..take import Take, unique_labels
from .c3d_analog import (
    analog_layout,
    analog_words,
    force_platform_parameters,
    read_analog,
    read_force_platforms,
)
from .c3d_events import event_parameters, read_events
from .c3d_parameters import (
    Codec,
    ieee_to_vax,
    parameter_bytes,
    parse_parameters,
    split_255,
    strings,
    text,
    uint,
    vax_to_ieee,
)
from .files import atomic_write, read_bytes

__all__ = ["read_c3d", "write_c3d", "vax_to_ieee", "ieee_to_vax", "PROCESSORS", "UNITS"]

PROCESSORS = {84: "Intel", 85: "DEC", 86: "SGI"}
UNITS = {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "m": 1.0, "in": 0.0254, "ft": 0.3048}
NON_MARKER_KINDS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")
BLOCK = 512


# --- reading ----------------------------------------------------------------------------------


def read_c3d(path) -> Take:
    """Read a C3D file into a :class:`~core.take.Take` (metres): points, analog channels,
    force platforms and events.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    Take
        ``xyz (F, P, 3)`` in metres in the file's axes (converted from ``POINT:UNITS``),
        NaN where the residual word is negative; ``residual`` = low byte × ``|POINT:SCALE|``
        (in the file's residual units — px for files this project writes); ``camera_mask``
        the high byte; ``cameras`` its bit count; labels made unique (the file's in
        ``metadata["original_labels"]``). ``analog``: every channel after offset and scale, at
        samples per frame × POINT:RATE (labels made unique, the file's in
        ``metadata["original_analog_labels"]``); ``force_platforms`` in metres; ``events``.
        Metadata: ``source_units``, ``x_screen``, ``y_screen``, ``up_axis``, ``processor``,
        ``point_scale``, ``storage`` (``"integer"``/``"float"``), ``descriptions``,
        ``point_kinds``, ``non_marker_labels``, ``processing`` (from files this project
        wrote), ``c3d_parameters``, ``warnings`` (when something was odd: a file cut short,
        disagreeing rates, ...), ``frames_promised`` (of a file cut short).

    Raises
    ------
    InputError
        The file does not exist or cannot be read (see :mod:`core.formats.files`); the
        message names it.
    FileFormatError
        Not a C3D file, bad processor byte, malformed parameter section, no points or no
        frames, no complete frame in the data section; the message names the file and the
        place.
    """
    path = Path(path)
    where = str(path)
    data = read_bytes(path, "C3D file")
    codec = _check_start(data, where)
    groups, info = parse_parameters(data, (data[0] - 1) * BLOCK, codec, where)
    header = _header(data, codec)
    point = groups.get("POINT", {})
    warnings: list[str] = []
    metadata = {"source_file": where, "source_format": "c3d", "warnings": warnings}

    n_points = uint(point.get("USED"), header["points"])
    scale = float(np.asarray(point.get("SCALE", header["scale"])).ravel()[0])
    rate = float(np.asarray(point.get("RATE", header["rate"])).ravel()[0])
    data_start = uint(point.get("DATA_START"), header["data_start"])
    first_frame, n_frames = _frame_range(groups, header)
    if n_points == 0:
        raise FileFormatError(f"{where}: the file holds no 3-D points (POINT:USED = 0)")
    if n_frames <= 0:
        raise FileFormatError(f"{where}: the file holds no frames (POINT:FRAMES = {n_frames})")
    if not rate > 0:
        raise FileFormatError(f"{where}: POINT:RATE is {rate}; it must be a positive rate")
    integer = scale >= 0
    word = 2 if integer else 4
    start = (data_start - 1) * BLOCK
    available = len(data) - start
    channels, per_frame = analog_layout(
        groups, header, rate, n_frames, 4 * n_points, word, available, warnings
    )
    frame_words = 4 * n_points + channels * per_frame
    complete = max(available, 0) // (frame_words * word)
    if start < BLOCK or complete == 0:
        raise FileFormatError(
            f"{where}: {n_frames} frames of {n_points} points and {channels * per_frame} analog "
            f"values need {n_frames * frame_words * word} bytes from block {data_start}, but the "
            f"file has {max(available, 0)}, not one complete frame; the file is truncated"
        )
    if complete < n_frames:
        warnings.append(
            f"the file is cut short: the header promises {n_frames} frames but only {complete} "
            f"are complete ({max(available, 0)} bytes from block {data_start}, "
            f"{frame_words * word} bytes a frame); read {complete} frames"
        )
        metadata["frames_promised"] = n_frames
        n_frames = complete
    raw = data[start : start + n_frames * frame_words * word]
    if integer:
        words = np.frombuffer(raw, dtype=codec.i2).reshape(n_frames, frame_words)
        points = words[:, : 4 * n_points].reshape(n_frames, n_points, 4)
        xyz = points[..., :3] * abs(scale)
        state = points[..., 3].astype(np.int32)
    else:
        words = codec.floats(raw).reshape(n_frames, frame_words)
        points = words[:, : 4 * n_points].reshape(n_frames, n_points, 4)
        xyz = points[..., :3].astype(np.float64)
        w = points[..., 3]
        state = np.where(~(w >= 0), -1, np.trunc(np.minimum(w, 32767))).astype(np.int32)
    missing = state < 0
    residual = np.where(missing, np.nan, (state & 0xFF) * abs(scale))
    mask = np.where(missing, 0, (state >> 8) & 0x7F).astype(np.uint8)
    units = text(point.get("UNITS"), "mm").strip().lower() or "mm"
    metadata["source_units"] = units
    if units not in UNITS:
        warnings.append(f"unknown POINT:UNITS {units!r}; read as millimetres")
    xyz = xyz * UNITS.get(units, 1e-3)
    xyz[missing] = np.nan

    analog = None
    if channels:
        block = words[:, 4 * n_points :]
        analog = read_analog(block, groups, channels, per_frame, rate, integer, warnings, metadata)
    platforms = read_force_platforms(groups, UNITS.get(units, 1e-3), channels, warnings)
    events = read_events(groups, data[:BLOCK], codec, warnings)
    labels = _point_metadata(metadata, groups, point, n_points, scale, integer, codec=codec)
    metadata.update(c3d_parameters=groups, c3d_parameter_info=info)
    if not warnings:
        del metadata["warnings"]
    return Take(
        xyz=xyz,
        labels=labels,
        rate=rate,
        first_frame=first_frame,
        residual=residual,
        cameras=_popcount7(mask),
        camera_mask=mask,
        metadata=metadata,
        analog=analog,
        force_platforms=platforms,
        events=events,
    )


def _check_start(data: bytes, where: str) -> Codec:
    """The processor format, after checking the header's first bytes."""
    if len(data) < BLOCK:
        raise FileFormatError(
            f"{where}: {len(data)} bytes, shorter than the 512-byte C3D header; "
            "the file is truncated or not a C3D file"
        )
    if data[1] != 0x50:
        raise FileFormatError(
            f"{where}: byte 2 is {data[1]}, not 80 (0x50) as in every C3D header; not a C3D file"
        )
    param_start = (data[0] - 1) * BLOCK
    if data[0] < 2 or param_start + 4 > len(data):
        raise FileFormatError(
            f"{where}: the header puts the parameter section at block {data[0]}, "
            f"outside the file of {len(data)} bytes; the file is truncated or corrupt"
        )
    processor = data[param_start + 3]
    if processor not in PROCESSORS:
        raise FileFormatError(
            f"{where}: unknown processor byte {processor} in the parameter section "
            "(84 Intel, 85 DEC, 86 SGI/MIPS); the file is corrupt"
        )
    return Codec(processor)


def _point_metadata(metadata, groups, point, n_points, scale, integer, *, codec) -> list:
    """Fill the points' metadata (labels, kinds, axes, ...); return the unique labels."""
    raw_labels = strings(point, "LABELS", n_points)
    labels = unique_labels(raw_labels)
    kinds = {}
    for kind in NON_MARKER_KINDS:
        names = set(strings(point, kind, 0)) - {""}
        chosen = [lab for lab, raw_lab in zip(labels, raw_labels, strict=True) if raw_lab in names]
        if chosen:
            kinds[kind.lower()] = chosen
    x_screen = text(point.get("X_SCREEN"), "+X").strip().upper() or "+X"
    y_screen = text(point.get("Y_SCREEN"), "+Z").strip().upper() or "+Z"
    up_axis = y_screen if y_screen in ("+X", "-X", "+Y", "-Y", "+Z", "-Z") else "+Z"
    if up_axis != y_screen:
        metadata["warnings"].append(f"POINT:Y_SCREEN {y_screen!r} is not an axis; taken as +Z")
    metadata.update(
        original_labels=raw_labels,
        descriptions=strings(point, "DESCRIPTIONS", n_points),
        x_screen=x_screen,
        y_screen=y_screen,
        up_axis=up_axis,
        processor=PROCESSORS[codec.processor],
        point_scale=scale,
        storage="integer" if integer else "float",
        point_kinds=kinds,
        non_marker_labels=[lab for kind in kinds.values() for lab in kind],
    )
    processing = strings(groups.get("PRIMAS", {}), "PROCESSING", 0)
    if processing:
        metadata["processing"] = _decode_processing(processing)
    return labels


def _header(data: bytes, codec: Codec) -> dict:
    w = np.frombuffer(data[:BLOCK], dtype=codec.u2)
    return dict(
        points=int(w[1]),
        analog=int(w[2]),
        first=int(w[3]),
        last=int(w[4]),
        scale=float(codec.floats(data[12:16])[0]),
        data_start=int(w[8]),
        analog_per_frame=int(w[9]),
        rate=float(codec.floats(data[20:24])[0]),
    )


def _frame_range(groups: dict, header: dict) -> tuple[int, int]:
    point, trial = groups.get("POINT", {}), groups.get("TRIAL", {})
    first = header["first"]
    n = header["last"] - header["first"] + 1
    if point.get("FRAMES") is not None and np.size(point["FRAMES"]):
        n = uint(point["FRAMES"], n)
    if np.size(point.get("LONG_FRAMES", [])):
        n = max(n, int(np.asarray(point["LONG_FRAMES"]).ravel()[0]))
    fields = [
        np.asarray(trial.get(k, [])).ravel() for k in ("ACTUAL_START_FIELD", "ACTUAL_END_FIELD")
    ]
    if all(f.size == 2 and np.issubdtype(f.dtype, np.integer) for f in fields):
        start, end = (int(f[0] & 0xFFFF) + 65536 * int(f[1] & 0xFFFF) for f in fields)
        count = end - start + 1
        if start >= 1 and (count == n or (count > n >= 65535)):
            first, n = start, count  # the 32-bit range where the 16-bit counts overflow
    return first, n


def _popcount7(mask: np.ndarray) -> np.ndarray:
    bits = np.unpackbits(mask[..., None], axis=-1)
    return bits.sum(axis=-1, dtype=np.int64)


def _decode_processing(entries: list[str]) -> dict:
    out = {}
    for entry in entries:
        key, _, value = entry.partition("=")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


# --- writing ----------------------------------------------------------------------------------


def write_c3d(
    path,
    take: Take,
    *,
    storage: str = "float",
    scale: float | None = None,
    processor: str = "Intel",
) -> None:
    """Write ``take`` as a C3D file in millimetres, atomically.

    Parameters
    ----------
    path : str or os.PathLike
    take : Take
    storage : {'float', 'integer'}
        Float (``POINT:SCALE`` negative) keeps coordinates to float32 precision; integer
        stores ``round(mm / scale)`` in 16 bits.
    scale : float, optional
        ``|POINT:SCALE|``: the residual step (px per unit of the residual byte) and, for
        integer storage, the coordinate step in mm. Default: float storage 0.01 (residuals
        to 0.01 px up to 2.55 px, or coarser if larger residuals need it); integer storage
        the smallest step that fits every coordinate in 16 bits (and every residual in 255
        steps).
    processor : {'Intel', 'DEC', 'SGI'}
        Number formats; Intel unless a tool needs the others.

    Notes
    -----
    Residuals are stored as ``round(residual / scale)``, at least 1 for a positive
    residual so a measured sample never reads back as "interpolated" (0), at most 255;
    an unknown residual (NaN) of a valid sample is stored as 0. Camera masks come from
    ``take.camera_mask`` (only the first seven cameras fit; 0 where it is None). The camera
    count ``take.cameras`` has no place in C3D: the reader derives it from the mask, so it
    reads back only when the mask is given and no more than seven cameras exist. The residual
    is in px, where C3D nominally means POINT:UNITS. Written parameters: POINT
    (USED, FRAMES, DATA_START, SCALE, RATE, UNITS = "mm", LABELS/LABELS2…, DESCRIPTIONS,
    X_SCREEN, Y_SCREEN from the take's axes), ANALOG (USED = 0 without ``take.analog``),
    TRIAL (ACTUAL_START_FIELD, ACTUAL_END_FIELD), MANUFACTURER (COMPANY, SOFTWARE,
    VERSION_LABEL), PRIMAS:PROCESSING (``metadata["processing"]`` as ``key=json`` strings)
    and POINT:ANGLES, FORCES, ... from ``metadata["point_kinds"]``.

    ``take.analog`` is written after the points of every frame (``analog.rate / rate``
    samples a frame, which must be a whole number) with ANALOG USED, RATE, LABELS,
    DESCRIPTIONS, UNITS, SCALE, OFFSET, GEN_SCALE, FORMAT, BITS: the take's own scales and
    offsets (so a file read and written again stores the same values), or, when it has none,
    scale 1 (float storage) or the smallest per-channel scale fitting 16 bits (integer
    storage); analog values are stored as float32 (float storage) or 16-bit integers.
    ``take.force_platforms`` go to FORCE_PLATFORM (mm, 1-based CHANNEL), ``take.events`` to
    EVENT (TIMES as minutes and seconds).
    """
    if not isinstance(take, Take):
        raise InputError(f"write_c3d needs a Take; got {type(take).__name__}")
    codes = {name.upper(): code for code, name in PROCESSORS.items()}
    if processor.upper() not in codes:
        raise InputError(
            f"processor must be one of {', '.join(PROCESSORS.values())}; got {processor!r}"
        )
    if storage not in ("float", "integer"):
        raise InputError(f"storage must be 'float' or 'integer'; got {storage!r}")
    codec = Codec(codes[processor.upper()])
    n_frames, n_points = take.xyz.shape[:2]
    if n_frames == 0 or n_points == 0:
        raise InputError(
            f"a C3D file needs at least one frame and one marker; got xyz of shape {take.xyz.shape}"
        )
    valid = take.valid()
    mm = np.where(valid[..., None], take.xyz * 1000.0, 0.0)
    residual = np.where(valid, np.nan_to_num(take.residual, nan=0.0), 0.0)
    scale = _choose_scale(storage, scale, mm, residual)
    steps = np.clip(np.round(residual / scale), 0, 255)
    steps[(residual > 0) & (steps == 0)] = 1
    mask = np.zeros_like(valid, np.int32) if take.camera_mask is None else take.camera_mask & 0x7F
    state = np.where(valid, (mask.astype(np.int32) << 8) | steps.astype(np.int32), -1)

    per_frame, analog, analog_group = analog_words(take, storage)
    params = _parameters(take, n_frames, n_points, scale if storage == "integer" else -scale)
    params["ANALOG"] = analog_group
    for name, group in (
        ("FORCE_PLATFORM", force_platform_parameters(take.force_platforms)),
        ("EVENT", event_parameters(take.events)),
    ):
        if group:
            params[name] = group
    n_param_blocks = -(-(4 + len(parameter_bytes(params, codec))) // BLOCK)
    if n_param_blocks > 255:
        raise InputError(
            f"the parameters need {n_param_blocks} blocks of 512 bytes, more than the 255 a "
            "C3D file can hold; write fewer labels, events or channels"
        )
    data_start = 2 + n_param_blocks
    params["POINT"]["DATA_START"] = (np.int16(data_start), "first block of the 3-D data")
    body = parameter_bytes(params, codec)
    param_section = bytes([1, 0x50, n_param_blocks, codec.processor]) + body
    param_section += bytes(n_param_blocks * BLOCK - len(param_section))

    n_channels = 0 if analog is None else take.analog.n_channels
    header = np.zeros(256, dtype=codec.u2)
    last = take.first_frame + n_frames - 1
    header[1:7] = [
        n_points,
        n_channels * per_frame,
        min(max(take.first_frame, 1), 65535),
        min(last, 65535),
        0,
        0,
    ]
    header[8:10] = [data_start, per_frame]
    header[149] = 12345  # the header's event table holds four-character labels (none here)
    header_bytes = bytearray(header.tobytes())
    header_bytes[0:2] = bytes([2, 0x50])
    header_bytes[12:16] = codec.float_bytes([scale if storage == "integer" else -scale])
    header_bytes[20:24] = codec.float_bytes([take.rate])

    if storage == "integer":
        coords = np.round(mm / scale)
        frame = np.concatenate([coords, state[..., None]], axis=2).reshape(n_frames, -1)
        if analog is not None:
            frame = np.concatenate([frame, analog], axis=1)
        data = frame.astype(codec.i2).tobytes()
    else:
        frame = np.concatenate([mm, state[..., None]], axis=2).reshape(n_frames, -1)
        if analog is not None:
            frame = np.concatenate([frame, analog], axis=1)
        data = codec.float_bytes(frame.ravel())
    pad = bytes(-len(data) % BLOCK)
    with atomic_write(path, "wb") as f:
        f.write(bytes(header_bytes))
        f.write(param_section)
        f.write(data)
        f.write(pad)


def _choose_scale(storage, scale, mm, residual) -> float:
    max_residual = float(residual.max(initial=0.0))
    if scale is not None:
        scale = abs(float(scale))
        if not np.isfinite(scale) or scale == 0:
            raise InputError(f"scale must be a non-zero number; got {scale}")
        if storage == "integer" and np.abs(mm).max(initial=0.0) / scale > 32767:
            raise InputError(
                f"coordinates up to {np.abs(mm).max():.1f} mm do not fit 16 bits with scale "
                f"{scale}; use a larger scale (at least {np.abs(mm).max() / 32767:.4g}) or "
                "float storage"
            )
        return scale
    if storage == "float":
        return float(np.float32(max(0.01, max_residual / 255)))
    return float(np.float32(max(np.abs(mm).max(initial=0.0) / 32000, max_residual / 255, 1e-4)))


def _parameters(take: Take, n_frames: int, n_points: int, signed_scale: float) -> dict:
    from .. import __version__

    meta = take.metadata
    y_screen = str(meta.get("y_screen") or meta.get("up_axis") or "+Z")
    x_screen = str(meta.get("x_screen") or ("+X" if y_screen[-1] != "X" else "+Y"))
    labels = list(take.labels)
    descriptions = [str(d) for d in meta.get("descriptions", [])]
    descriptions = (
        (descriptions + [""] * n_points)[:n_points]
        if len(descriptions) == n_points
        else [""] * n_points
    )
    point = {
        "USED": (np.int16(n_points), "number of 3-D points"),
        "FRAMES": (  # 16 bits read unsigned; 0xFFFF and the TRIAL range beyond (as ezc3d)
            np.array(min(n_frames, 65535), np.uint16).view(np.int16),
            "number of frames",
        ),
        "DATA_START": (np.int16(0), "first block of the 3-D data"),
        "SCALE": (np.float32(signed_scale), "residual step (px); negative: float storage"),
        "RATE": (np.float32(take.rate), "frame rate (Hz)"),
        "UNITS": ("mm", "units of the coordinates"),
        "X_SCREEN": (x_screen, "axis pointing right on screen"),
        "Y_SCREEN": (y_screen, "axis pointing up on screen (the vertical)"),
    }
    for kind, names in (meta.get("point_kinds") or {}).items():
        names = [name for name in names if name in labels]
        if kind.upper() in NON_MARKER_KINDS and names:
            point[kind.upper()] = (names, f"labels of the {kind.lower()} (not markers)")
    point.update(split_255("LABELS", labels, "marker labels"))
    point.update(split_255("DESCRIPTIONS", descriptions, "marker descriptions"))
    start, end = take.first_frame, take.first_frame + n_frames - 1
    groups = {
        "POINT": point,
        "ANALOG": {},  # filled by write_c3d
        "TRIAL": {
            "ACTUAL_START_FIELD": (_two_words(start), "first frame (low word, high word)"),
            "ACTUAL_END_FIELD": (_two_words(end), "last frame (low word, high word)"),
        },
        "MANUFACTURER": {
            "COMPANY": ("PRIMAS for Blender", "the software that wrote this file"),
            "SOFTWARE": ("primas", "program name"),
            "VERSION_LABEL": (__version__, "program version"),
        },
    }
    processing = meta.get("processing") or {}
    if processing:
        entries = [
            f"{key}={json.dumps(value, default=str)}"[:255] for key, value in processing.items()
        ]
        groups["PRIMAS"] = {"PROCESSING": (entries, "processing applied: key=json")}
    return groups


def _two_words(frame: int) -> np.ndarray:
    frame = max(int(frame), 0)
    return np.array([frame & 0xFFFF, frame >> 16], dtype=np.uint16).view(np.int16)
