"""Compact binary packing of one camera frame's marker centres (paper section 3).

The PRIMAS camera sends only marker coordinates: 30 markers × 4 bytes × 100 Hz = 12 kB/s.
Here each marker takes 6 bytes (x and y as 24-bit fixed point), optionally followed by 4
quality bytes, and each frame starts with a 24-byte header. The live protocol (node →
host, one UDP datagram per frame) is this layout.

Coordinates
-----------
``x`` and ``y`` (pixel-centre convention: the centre of the top-left pixel is (0, 0)) are
stored as unsigned 24-bit integers ``q = round((v + 1/2) · 2048)``: steps of
1/2048 px (largest rounding error 1/4096 px) over ``v ∈ [−1/2, 8192 − 1/2 − 1/2048]``, i.e.
every point of an image up to 8192 × 8192 pixels, pixel edges included. Values outside
that range or not finite raise :class:`~core.errors.ProtocolError`.

Frame layout (little-endian)
----------------------------
=======  =====  ==========================================================================
offset   type   field
=======  =====  ==========================================================================
0        2s     magic ``b"PM"``
2        u8     version (:data:`VERSION`)
3        u8     frame flags: bit 0 quality bytes present (:data:`FRAME_QUALITY`),
                bit 1 marker list truncated by the sender (:data:`FRAME_TRUNCATED`),
                bit 2 timestamp from the host-distributed clock (:data:`FRAME_HOST_CLOCK`)
4        u16    camera index (calibration order)
6        u16    marker count N
8        u32    frame number
12       u64    capture timestamp, microseconds
20       u32    CRC-32 (zlib) of the whole packet computed with this field zero
24       6 N    x, y of each marker: two 24-bit unsigned integers
24 + 6N  4 N    quality (if flagged), per marker: area, radius, circularity, flags
=======  =====  ==========================================================================

Quality bytes
-------------
``area``: pixels above threshold, saturating at 255; ``radius``: ``round(16 r)``,
saturating at 255 (15.94 px; steps of 1/16 px); ``circularity``: ``round(255 c)`` for
``c ∈ [0, 1]`` (clipped), 0 when unknown; ``flags``: bit 0 the blob touches the image
border, bit 1 area saturated, bit 2 radius saturated, bit 3 circularity unknown.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np

from ..errors import ProtocolError

__all__ = [
    "FrameHeader",
    "pack_frame",
    "pack_markers",
    "unpack_frame",
    "frame_size",
    "data_rate",
    "MAGIC",
    "VERSION",
    "HEADER_SIZE",
    "MARKER_SIZE",
    "QUALITY_SIZE",
    "MAX_PACKET",
    "MAX_MARKERS",
    "FRAME_QUALITY",
    "FRAME_TRUNCATED",
    "FRAME_HOST_CLOCK",
    "MARKER_BORDER",
    "MARKER_AREA_SATURATED",
    "MARKER_RADIUS_SATURATED",
    "MARKER_NO_CIRCULARITY",
    "STEP",
    "COORD_MIN",
    "COORD_MAX",
]

MAGIC = b"PM"
VERSION = 1
_HEADER = struct.Struct("<2sBBHHIQI")
HEADER_SIZE = _HEADER.size  # 24
MARKER_SIZE = 6
QUALITY_SIZE = 4
#: Largest UDP payload over IPv4; packets never exceed it.
MAX_PACKET = 65507
#: Most markers one packet holds (with quality bytes).
MAX_MARKERS = (MAX_PACKET - HEADER_SIZE) // (MARKER_SIZE + QUALITY_SIZE)

FRAME_QUALITY = 1
FRAME_TRUNCATED = 2
FRAME_HOST_CLOCK = 4
_FRAME_FLAGS = FRAME_QUALITY | FRAME_TRUNCATED | FRAME_HOST_CLOCK

MARKER_BORDER = 1
MARKER_AREA_SATURATED = 2
MARKER_RADIUS_SATURATED = 4
MARKER_NO_CIRCULARITY = 8
_MARKER_FLAGS = MARKER_BORDER | MARKER_AREA_SATURATED | MARKER_RADIUS_SATURATED | MARKER_NO_CIRCULARITY

_SCALE = 2048.0
_OFFSET = 0.5
_QMAX = 2**24 - 1
#: Coordinate step in pixels.
STEP = 1.0 / _SCALE
#: Smallest and largest coordinate that can be packed (pixels).
COORD_MIN = -_OFFSET
COORD_MAX = _QMAX / _SCALE - _OFFSET


@dataclass(frozen=True)
class FrameHeader:
    """The header of one frame packet.

    Attributes
    ----------
    camera : int
        Camera index in calibration order (0–65535).
    frame : int
        Frame number (0 to 2**32 − 1).
    timestamp_us : int
        Capture time in microseconds (0 to 2**64 − 1), on the source's or the host's clock
        (see ``flags``).
    count : int
        Number of markers.
    flags : int
        Frame flags (``FRAME_*``).
    version : int
    """

    camera: int
    frame: int
    timestamp_us: int
    count: int
    flags: int = 0
    version: int = VERSION

    @property
    def has_quality(self) -> bool:
        return bool(self.flags & FRAME_QUALITY)


def frame_size(n_markers: int, *, quality: bool = False) -> int:
    """Bytes of a packet holding ``n_markers`` markers."""
    return HEADER_SIZE + n_markers * (MARKER_SIZE + (QUALITY_SIZE if quality else 0))


def data_rate(n_markers: int, rate_hz: float, *, quality: bool = False) -> float:
    """Bytes per second for ``n_markers`` markers at ``rate_hz`` frames per second."""
    return frame_size(n_markers, quality=quality) * float(rate_hz)


def _check_int(name, value, bits):
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ProtocolError(f"{name} must be an integer; got {value!r}")
    if not 0 <= int(value) < 2**bits:
        raise ProtocolError(f"{name} must be between 0 and {2**bits - 1}; got {value}")
    return int(value)


def _encode_xy(xy) -> bytes:
    xy = np.asarray(xy, dtype=np.float64)
    if xy.size == 0:
        xy = xy.reshape(0, 2)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ProtocolError(f"marker centres must have shape (N, 2); got shape {xy.shape}")
    if not np.all(np.isfinite(xy)):
        raise ProtocolError(
            f"{int(np.count_nonzero(~np.isfinite(xy).all(axis=1)))} marker centre(s) are NaN "
            "or infinite; drop them before packing"
        )
    if xy.size and (xy.min() < COORD_MIN or xy.max() > COORD_MAX):
        raise ProtocolError(
            f"marker centres must lie in [{COORD_MIN}, {COORD_MAX:.4f}] px to be packed; got "
            f"values from {xy.min():.4f} to {xy.max():.4f}"
        )
    q = np.rint((xy + _OFFSET) * _SCALE).astype("<u4")
    return q.view(np.uint8).reshape(-1, 2, 4)[:, :, :3].tobytes()


def _decode_xy(raw: bytes, n: int) -> np.ndarray:
    b = np.frombuffer(raw, dtype=np.uint8).reshape(n, 2, 3).astype(np.uint32)
    q = b[:, :, 0] | (b[:, :, 1] << 8) | (b[:, :, 2] << 16)
    return q / _SCALE - _OFFSET


def _encode_quality(quality: dict, n: int) -> bytes:
    def field(name, required):
        if name not in quality or quality[name] is None:
            if required:
                raise ProtocolError(
                    f"quality needs {name!r} (per marker); got keys {sorted(quality)}"
                )
            return None
        v = np.asarray(quality[name], dtype=np.float64).reshape(-1)
        if v.shape != (n,):
            raise ProtocolError(f"quality {name!r} must have shape ({n},); got {v.shape}")
        return v

    area, radius = field("area", True), field("radius", True)
    circ, border = field("circularity", False), field("border", False)
    for name, v in (("area", area), ("radius", radius)):
        if not np.all(np.isfinite(v)) or np.any(v < 0):
            raise ProtocolError(f"quality {name!r} must be finite and non-negative")
    out = np.zeros((n, QUALITY_SIZE), dtype=np.uint8)
    flags = np.zeros(n, dtype=np.uint8)
    a = np.rint(area)
    out[:, 0] = np.minimum(a, 255)
    flags[a > 255] |= MARKER_AREA_SATURATED
    r = np.rint(radius * 16)
    out[:, 1] = np.minimum(r, 255)
    flags[r > 255] |= MARKER_RADIUS_SATURATED
    if circ is None:
        flags |= MARKER_NO_CIRCULARITY
    else:
        known = np.isfinite(circ)
        out[known, 2] = np.rint(np.clip(circ[known], 0.0, 1.0) * 255)
        flags[~known] |= MARKER_NO_CIRCULARITY
    if border is not None:
        flags[border != 0] |= MARKER_BORDER
    out[:, 3] = flags
    return out.tobytes()


def _decode_quality(raw: bytes, n: int) -> dict:
    q = np.frombuffer(raw, dtype=np.uint8).reshape(n, QUALITY_SIZE)
    flags = q[:, 3].copy()
    if np.any(flags & ~np.uint8(_MARKER_FLAGS)):
        raise ProtocolError("packet has marker quality flags this version does not define")
    circ = q[:, 2] / 255.0
    circ[(flags & MARKER_NO_CIRCULARITY) != 0] = np.nan
    return {
        "area": q[:, 0].astype(np.int64),
        "radius": q[:, 1] / 16.0,
        "circularity": circ,
        "border": (flags & MARKER_BORDER) != 0,
        "flags": flags,
    }


def pack_frame(
    xy,
    *,
    camera: int,
    frame: int,
    timestamp_us: int,
    quality: dict | None = None,
    flags: int = 0,
) -> bytes:
    """Pack one frame's marker centres (and optionally quality) into a packet.

    Parameters
    ----------
    xy : (N, 2) array_like
        Marker centres in pixels, finite, within [:data:`COORD_MIN`, :data:`COORD_MAX`].
    camera : int
        Camera index (0–65535).
    frame : int
        Frame number (0 to 2**32 − 1).
    timestamp_us : int
        Capture timestamp in microseconds (0 to 2**64 − 1).
    quality : dict, optional
        Per-marker ``(N,)`` arrays: ``area`` and ``radius`` (required), ``circularity``
        and ``border`` (optional; NaN circularity = unknown). Sets :data:`FRAME_QUALITY`.
    flags : int
        Extra frame flags (:data:`FRAME_TRUNCATED`, :data:`FRAME_HOST_CLOCK`).

    Returns
    -------
    bytes
        ``frame_size(N, quality=quality is not None)`` bytes.

    Raises
    ------
    ProtocolError
        Non-finite or out-of-range values, wrong shapes, too many markers, unknown flags.
    """
    camera = _check_int("camera index", camera, 16)
    frame = _check_int("frame number", frame, 32)
    timestamp_us = _check_int("timestamp (µs)", timestamp_us, 64)
    flags = _check_int("frame flags", flags, 8)
    if flags & ~_FRAME_FLAGS:
        raise ProtocolError(f"unknown frame flags {flags:#x}; use the FRAME_* constants")
    body = _encode_xy(xy)
    n = len(body) // MARKER_SIZE
    limit = (MAX_PACKET - HEADER_SIZE) // (MARKER_SIZE + (QUALITY_SIZE if quality is not None else 0))
    if n > limit:
        raise ProtocolError(
            f"{n} markers do not fit one packet (at most {limit}); raise the threshold or "
            "send fewer markers with FRAME_TRUNCATED"
        )
    flags &= ~FRAME_QUALITY
    if quality is not None:
        body += _encode_quality(quality, n)
        flags |= FRAME_QUALITY
    head = _HEADER.pack(MAGIC, VERSION, flags, camera, n, frame, timestamp_us, 0)
    crc = zlib.crc32(body, zlib.crc32(head))
    return _HEADER.pack(MAGIC, VERSION, flags, camera, n, frame, timestamp_us, crc) + body


def pack_markers(markers, *, camera: int, frame: int, timestamp_us: int, quality: bool = True,
                 flags: int = 0) -> bytes:
    """Pack a :class:`~core.detect.MarkerImages` (its ``xy`` and, optionally, quality)."""
    return pack_frame(
        markers.xy, camera=camera, frame=frame, timestamp_us=timestamp_us,
        quality=dict(markers.quality) if quality else None, flags=flags,
    )


def unpack_frame(data) -> tuple[FrameHeader, np.ndarray, dict | None]:
    """Decode and validate a packet made by :func:`pack_frame`.

    Parameters
    ----------
    data : bytes-like

    Returns
    -------
    header : FrameHeader
    xy : (N, 2) float64
        Marker centres in pixels (multiples of :data:`STEP`).
    quality : dict or None
        ``area`` (int64, saturated at 255), ``radius`` (float64, steps of 1/16 px),
        ``circularity`` (float64, NaN = unknown), ``border`` (bool), ``flags`` (uint8):
        ``(N,)`` arrays, or None when the packet has no quality bytes.

    Raises
    ------
    ProtocolError
        Wrong magic, version, size, counts, flags or checksum.
    """
    try:
        raw = bytes(data)
    except TypeError:
        raise ProtocolError(f"packet must be bytes; got {type(data).__name__}") from None
    if len(raw) < HEADER_SIZE:
        raise ProtocolError(f"packet has {len(raw)} bytes, shorter than the {HEADER_SIZE}-byte header")
    if len(raw) > MAX_PACKET:
        raise ProtocolError(f"packet has {len(raw)} bytes, more than the maximum {MAX_PACKET}")
    magic, version, flags, camera, n, frame, stamp, crc = _HEADER.unpack_from(raw)
    if magic != MAGIC:
        raise ProtocolError(f"packet does not start with {MAGIC!r} (got {magic!r}): not a PRIMAS frame")
    if version != VERSION:
        raise ProtocolError(f"packet version {version} is not supported (this is version {VERSION})")
    if flags & ~_FRAME_FLAGS:
        raise ProtocolError(f"packet has unknown frame flags {flags:#x}")
    quality = bool(flags & FRAME_QUALITY)
    expected = frame_size(n, quality=quality)
    if len(raw) != expected:
        raise ProtocolError(
            f"packet has {len(raw)} bytes but its header announces {n} markers"
            f"{' with quality' if quality else ''} ({expected} bytes)"
        )
    head = _HEADER.pack(magic, version, flags, camera, n, frame, stamp, 0)
    if zlib.crc32(raw[HEADER_SIZE:], zlib.crc32(head)) != crc:
        raise ProtocolError("packet checksum does not match: the packet is corrupted")
    end_xy = HEADER_SIZE + n * MARKER_SIZE
    xy = _decode_xy(raw[HEADER_SIZE:end_xy], n)
    q = _decode_quality(raw[end_xy:], n) if quality else None
    return FrameHeader(camera, frame, stamp, n, flags, version), xy, q
