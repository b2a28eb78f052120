"""Analog channels and force platforms of C3D files: the data layout, reading and writing.

Used by :mod:`core.formats.c3d`. Every frame of the data section holds the points, then
``samples per frame × ANALOG:USED`` analog values (sample by sample, all channels of a sample
together), int16 in integer files (uint16 when ``ANALOG:FORMAT`` is ``UNSIGNED``), floats in
float files. A value is ``(stored - OFFSET) × SCALE × GEN_SCALE`` (``SCALE``, ``OFFSET`` per
channel; ``SCALE2``, ``OFFSET2``, ``LABELS2``, ... beyond 255 channels).

**Samples per frame.** The header stores it (word 10, and word 3 = channels × samples per
frame); ``ANALOG:RATE / POINT:RATE`` should agree. They do not always: the Motion Analysis
EVaRT file of the shared data says ANALOG:RATE 1000 Hz at 60 Hz (16.67 a frame) while its
header says 17 and 476 = 28 × 17 values a frame. Its data hold 17: read with 17, every
trajectory is smooth and the file ends in the last block; read with 16 (ezc3d 1.7 takes
``floor(ANALOG:RATE / POINT:RATE)`` and ignores the header), frame 2 starts with analog values
read as coordinates, and 27 blocks stay unread. So the header's count is tried first (when its
two words agree), then ``round`` and ``floor`` of the rate ratio, and the first layout whose
frames fit the file is taken; the analog rate is then ``samples per frame × POINT:RATE`` (1020
Hz for that file), with a warning naming ANALOG:RATE when it differs.

**Force platforms** (``FORCE_PLATFORM``): ``USED``, ``TYPE``, ``CORNERS (3, 4, USED)`` and
``ORIGIN (3, USED)`` in POINT:UNITS, ``CHANNEL (k, USED)`` 1-based analog channels (0 = none),
``CAL_MATRIX (r, c, USED)`` for types 3 and 4.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..take import Analog, ForcePlatform, Take, unique_labels
from .c3d_parameters import numbers, split_255, strings, text, uint

__all__ = [
    "analog_layout",
    "read_analog",
    "read_force_platforms",
    "analog_words",
    "force_platform_parameters",
]


# --- reading ----------------------------------------------------------------------------------


def analog_layout(groups, header, rate, n_frames, point_words, word, available, warnings):
    """``(channels, samples per frame)`` of the analog block of every frame (see the module)."""
    analog = groups.get("ANALOG", {})
    per_header, total = header["analog_per_frame"], header["analog"]
    if np.size(analog.get("USED", [])):
        used = uint(analog["USED"], 0)
    else:  # no ANALOG group (Optotrak): the header alone
        used = total // per_header if per_header and total % per_header == 0 else 0
    if used == 0:
        return 0, 0
    candidates = []
    if per_header and total == used * per_header:
        candidates.append(per_header)
    analog_rate = _first(analog.get("RATE"), 0.0)
    if analog_rate > 0:
        candidates += [int(round(analog_rate / rate)), int(np.floor(analog_rate / rate + 1e-9))]
    if total and total % used == 0:
        candidates.append(total // used)
    candidates = [c for i, c in enumerate(candidates) if c > 0 and c not in candidates[:i]]
    if not candidates:
        warnings.append(
            f"ANALOG:USED is {used} but neither ANALOG:RATE nor the header gives the samples "
            "per frame; read as 1"
        )
        candidates = [1]
    fits = [c for c in candidates if n_frames * (point_words + used * c) * word <= available]
    per_frame = fits[0] if fits else candidates[0]
    if analog_rate > 0 and abs(per_frame * rate - analog_rate) > 1e-6 * analog_rate:
        warnings.append(
            f"ANALOG:RATE says {analog_rate:g} Hz, but the file stores {per_frame} analog samples "
            f"per frame at {rate:g} Hz; the analog channels are read at {per_frame * rate:g} Hz"
        )
    return used, per_frame


def read_analog(raw, groups, used, per_frame, rate, integer, warnings, metadata):
    """The :class:`Analog` of the frames' analog words ``raw (F, used × per_frame)``."""
    analog = groups.get("ANALOG", {})
    unsigned = integer and text(analog.get("FORMAT"), "SIGNED").strip().upper() == "UNSIGNED"
    if unsigned:
        raw = np.asarray(raw).astype(np.int16).view(np.uint16)
    values = np.asarray(raw, dtype=np.float64).reshape(-1, used)
    scales, n_scales = numbers(analog, "SCALE", used, 1.0)
    offsets, _ = numbers(analog, "OFFSET", used, 0.0)
    if unsigned:
        offsets = offsets.astype(np.int64) & 0xFFFF
    if n_scales < used:
        warnings.append(
            f"ANALOG:SCALE gives {n_scales} scales for {used} channels; the others are read "
            "with scale 1"
        )
    gen_scale = _first(analog.get("GEN_SCALE"), 1.0)
    raw_labels = strings(analog, "LABELS", used)
    metadata["original_analog_labels"] = raw_labels
    samples = (values - offsets) * (scales * gen_scale)
    if np.any(offsets != np.round(offsets)) or np.any(np.abs(offsets) > 65535):
        warnings.append("ANALOG:OFFSET holds values that are not 16-bit integers; applied as given")
        offsets = np.clip(np.round(offsets), -65535, 65535)
    return Analog(
        samples=samples,
        labels=unique_labels(raw_labels, empty="A{:03d}"),
        rate=per_frame * rate,
        units=strings(analog, "UNITS", used),
        descriptions=strings(analog, "DESCRIPTIONS", used),
        scales=scales,
        offsets=offsets,
        gen_scale=gen_scale,
    )


def _first(value, default: float) -> float:
    """The first number of a parameter (``default`` when it is missing, empty or text)."""
    if value is None or isinstance(value, (str, list)) or np.size(value) == 0:
        return default
    return float(np.asarray(value, dtype=np.float64).ravel()[0])


def read_force_platforms(groups, unit: float, n_channels: int, warnings) -> tuple:
    """The platforms of ``FORCE_PLATFORM``, corners and origins in metres (``unit`` = metres
    per POINT:UNITS); unreadable geometry is left out with a warning, never an error."""
    fp = groups.get("FORCE_PLATFORM", {})
    n = uint(fp.get("USED"), 0)
    if n == 0:
        return ()
    corners = _block(fp, "CORNERS", (3, 4))
    origins = _block(fp, "ORIGIN", (3,))
    if corners is None:
        warnings.append(
            f"FORCE_PLATFORM:USED is {n} but CORNERS is missing or not (3, 4, n); the force "
            "platforms are not read"
        )
        return ()
    n_given = corners.shape[-1] if origins is None else min(corners.shape[-1], origins.shape[-1])
    if n_given < n:
        warnings.append(
            f"FORCE_PLATFORM:USED is {n} but the geometry covers {n_given}; read {n_given}"
        )
    types = np.asarray(fp.get("TYPE", []), dtype=np.int64).ravel()
    channels = _block(fp, "CHANNEL", 2)
    calibration = _block(fp, "CAL_MATRIX", 3)
    out = []
    for p in range(min(n, n_given)):
        wanted = [] if channels is None or channels.shape[-1] <= p else channels[..., p].ravel()
        kept = [int(c) - 1 for c in wanted if 1 <= c <= n_channels]
        if len(kept) < len([c for c in wanted if c != 0]):
            warnings.append(
                f"force platform {p + 1}: CHANNEL {[int(c) for c in wanted]} names channels "
                f"beyond the {n_channels} analog channels; those are left out"
            )
        cal = None
        if calibration is not None and calibration.shape[-1] > p and calibration[..., p].any():
            cal = calibration[:, :, p]  # all zero: none (the writer's filler for such plates)
        out.append(
            ForcePlatform(
                type=int(types[p]) if types.size > p else 0,
                corners=corners[:, :, p].T * unit,
                origin=np.zeros(3) if origins is None else origins[:, p] * unit,
                channels=kept,
                calibration=cal,
            )
        )
    return tuple(out)


def _block(group: dict, name: str, shape):
    """``group[name]`` as float64 of shape ``shape + (n,)``; ``shape`` an int: any shape of
    that many dimensions, the last one the platforms'. None where it does not fit."""
    value = group.get(name)
    if value is None or isinstance(value, (str, list)):
        return None
    a = np.asarray(value, dtype=np.float64)
    ndim = shape if isinstance(shape, int) else len(shape) + 1
    if a.ndim == ndim - 1:  # one platform: no last dimension
        a = a[..., None]
    if a.ndim != ndim or (not isinstance(shape, int) and a.shape[:-1] != tuple(shape)):
        return None
    return a


# --- writing ----------------------------------------------------------------------------------


def analog_words(take: Take, storage: str):
    """``(per_frame, words (F, A × per_frame), group)``: the analog block of every frame and
    the ANALOG parameters (``(0, None, group)`` when the take has none).

    Raises
    ------
    InputError
        The analog rate is not a whole multiple of the frame rate, the sample count is not
        ``frames × samples per frame``, or (integer storage) values do not fit 16 bits.
    """
    analog = take.analog
    if analog is None or analog.n_channels == 0:
        return (
            0,
            None,
            {
                "USED": (np.int16(0), "no analog channels"),
                "RATE": (np.float32(take.rate), "analog rate (Hz)"),
            },
        )
    ratio = analog.rate / take.rate
    per_frame = int(round(ratio))
    if per_frame < 1 or abs(ratio - per_frame) > 1e-6 * ratio:
        raise InputError(
            f"the analog rate {analog.rate:g} Hz is not a whole multiple of the frame rate "
            f"{take.rate:g} Hz; C3D stores a whole number of analog samples per frame, so "
            "resample the analog channels (e.g. to "
            f"{max(int(np.ceil(ratio)), 1) * take.rate:g} Hz)"
        )
    if analog.n_samples != take.n_frames * per_frame:
        raise InputError(
            f"{analog.n_samples} analog samples do not fill {take.n_frames} frames of "
            f"{per_frame} samples ({take.n_frames * per_frame}); trim or pad the analog data"
        )
    if per_frame * analog.n_channels > 65535:
        raise InputError(
            f"{analog.n_channels} channels × {per_frame} samples per frame exceed the 65535 "
            "analog values a C3D frame can hold; lower the analog rate or split the channels"
        )
    scales, offsets, gen_scale = _scaling(analog, storage)
    raw = analog.samples / (scales * gen_scale) + offsets
    fmt = "SIGNED"
    if storage == "integer":
        raw = np.round(raw)
        low, high = raw.min(initial=0.0), raw.max(initial=0.0)
        if low >= -32768 and high <= 32767:
            pass
        elif low >= 0 and high <= 65535:
            fmt, raw = "UNSIGNED", raw.astype(np.uint16).view(np.int16)
        else:
            worst = int(np.argmax(np.abs(raw).max(axis=0)))
            raise InputError(
                f"analog channel {analog.labels[worst]!r} does not fit 16 bits with scale "
                f"{scales[worst] * gen_scale:g}; give it a larger scale or use float storage"
            )
    words = raw.reshape(take.n_frames, per_frame * analog.n_channels)
    offsets_i16 = np.asarray(offsets, dtype=np.int64)
    offsets_i16 = np.where(offsets_i16 > 32767, offsets_i16 - 65536, offsets_i16).astype(np.int16)
    group = {
        "USED": (np.int16(analog.n_channels), "number of analog channels"),
        "RATE": (np.float32(per_frame * take.rate), "analog rate (Hz)"),
        "GEN_SCALE": (np.float32(gen_scale), "scale common to every channel"),
        "FORMAT": (fmt, "integer analog values: SIGNED or UNSIGNED"),
        "BITS": (np.int16(16), "bits of the analog converter"),
    }
    for name, values, description in (
        ("LABELS", analog.labels, "channel labels"),
        ("DESCRIPTIONS", analog.descriptions, "channel descriptions"),
        ("UNITS", analog.units, "channel units"),
        ("SCALE", np.asarray(scales, dtype=np.float32), "units per stored value"),
        ("OFFSET", offsets_i16, "stored value of zero"),
    ):
        group.update(split_255(name, values, description))
    return per_frame, words, group


def _scaling(analog: Analog, storage: str):
    """``(scales, offsets, gen_scale)`` to store with (float32 values, as written).

    A channel keeps the take's scale and offset where it has them (non-zero) and, for integer
    storage, where they make every stored value a whole number (a file read and written
    again); otherwise it gets scale 1 (float storage) or ``peak / 32000`` (integer storage)
    and offset 0.
    """
    n = analog.n_channels
    peak = np.abs(analog.samples).max(axis=0, initial=0.0)
    chosen = np.where(peak > 0, peak / 32000.0, 1.0) if storage == "integer" else np.ones(n)
    if analog.scales is None:
        return np.float32(chosen).astype(np.float64), np.zeros(n), 1.0
    gen_scale = float(np.float32(analog.gen_scale)) or 1.0
    scales = np.float32(analog.scales).astype(np.float64)
    offsets = analog.offsets.astype(np.float64)
    own = (scales != 0) & (np.float32(analog.gen_scale) != 0)
    if storage == "integer" and own.any():
        raw = analog.samples[:, own] / (scales[own] * gen_scale) + offsets[own]
        whole = np.all(np.abs(raw - np.round(raw)) <= 1e-6 * np.maximum(1.0, np.abs(raw)), axis=0)
        own[np.flatnonzero(own)[~whole]] = False
    scales = np.where(own, scales, np.float32(chosen / gen_scale))
    return scales, np.where(own, offsets, 0.0), gen_scale


def force_platform_parameters(platforms) -> dict | None:
    """The FORCE_PLATFORM group (corners and origins in mm), or None without platforms."""
    if not platforms:
        return None
    n = len(platforms)
    width = max([len(p.channels) for p in platforms] + [1])
    channels = np.zeros((width, n), dtype=np.int16)
    for i, platform in enumerate(platforms):
        channels[: len(platform.channels), i] = [c + 1 for c in platform.channels]
    group = {
        "USED": (np.int16(n), "number of force platforms"),
        "TYPE": (np.array([p.type for p in platforms], dtype=np.int16), "platform types"),
        "ZERO": (np.array([0, 0], dtype=np.int16), "baseline frames (none)"),
        "CORNERS": (
            np.stack([p.corners.T * 1000.0 for p in platforms], axis=-1).astype(np.float32),
            "corners (mm)",
        ),
        "ORIGIN": (
            np.stack([p.origin * 1000.0 for p in platforms], axis=-1).astype(np.float32),
            "sensor origin in the plate's axes (mm)",
        ),
        "CHANNEL": (channels, "analog channels (1-based; 0 = none)"),
    }
    matrices = [p.calibration for p in platforms if p.calibration is not None]
    if matrices:
        shape = matrices[0].shape
        if any(m.shape != shape for m in matrices):
            raise InputError(
                f"the force platforms' calibration matrices must share one shape; got "
                f"{[m.shape for m in matrices]}"
            )
        stack = np.zeros(shape + (n,), dtype=np.float32)
        for i, platform in enumerate(platforms):
            if platform.calibration is not None:
                stack[:, :, i] = platform.calibration
        group["CAL_MATRIX"] = (stack, "calibration matrices")
    return group
