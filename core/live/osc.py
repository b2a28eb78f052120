"""OSC 1.0 messages and bundles (encode and decode), for publishing live 3-D frames.

A small implementation of the binary format of the Open Sound Control 1.0 specification
(no dependency on python-osc): an OSC *message* is an address pattern (an OSC-string:
ASCII, NUL-terminated, padded with NULs to a multiple of 4 bytes), a type-tag string
(``","`` followed by one tag per argument, also an OSC-string) and the arguments,
big-endian: ``i`` int32, ``f`` float32, ``d`` float64, ``h`` int64, ``s`` OSC-string. A
*bundle* is the OSC-string ``"#bundle"``, a 64-bit NTP time tag (seconds since 1900 in the
upper 32 bits, the fraction in the lower 32; ``1`` means "immediately") and its elements,
each preceded by its size as an int32.

The live host sends one bundle per 3-D frame (see :func:`frame_bundle`), like the real-time
streams of Vicon Shogun and Qualisys QTM: ``/primas/frame`` with the frame number, the
capture timestamp and the number of markers, then ``/primas/marker/<label> x y z`` (metres,
float32) for each labelled marker, then ``/primas/point <track id> x y z`` for tracked points
without a label.
"""

from __future__ import annotations

import struct
import time

import numpy as np

from ..errors import ProtocolError

__all__ = ["message", "bundle", "parse", "frame_bundle", "ntp_timetag", "IMMEDIATELY",
           "OscPublisher"]

IMMEDIATELY = 1
_NTP_UNIX = 2_208_988_800  # seconds from 1900 to 1970
_ARG = {"i": ">i", "f": ">f", "d": ">d", "h": ">q"}


def _string(text: str) -> bytes:
    raw = text.encode("ascii")
    if b"\0" in raw:
        raise ProtocolError(f"OSC strings cannot contain NUL; got {text!r}")
    return raw + b"\0" * (4 - len(raw) % 4)


def _read_string(data: bytes, pos: int) -> tuple[str, int]:
    end = data.find(b"\0", pos)
    if end < 0:
        raise ProtocolError(f"OSC string at byte {pos} is not NUL-terminated")
    text = data[pos:end].decode("ascii", errors="strict")
    return text, pos + (end - pos) // 4 * 4 + 4


def message(address: str, *args, types: str | None = None) -> bytes:
    """An OSC message. ``types`` gives the tags (default: ``i`` for ints, ``f`` for floats,
    ``s`` for strings)."""
    if not address.startswith("/"):
        raise ProtocolError(f"OSC address patterns start with '/'; got {address!r}")
    if types is None:
        types = "".join("s" if isinstance(a, str) else
                        "i" if isinstance(a, (int, np.integer)) else "f" for a in args)
    if len(types) != len(args):
        raise ProtocolError(f"{len(args)} OSC arguments need {len(args)} type tags; got "
                            f"{types!r}")
    parts = [_string(address), _string("," + types)]
    for tag, value in zip(types, args, strict=True):
        if tag == "s":
            parts.append(_string(str(value)))
        elif tag in _ARG:
            parts.append(struct.pack(_ARG[tag], value))
        else:
            raise ProtocolError(f"OSC type tag {tag!r} is not supported; use i, f, d, h, s")
    return b"".join(parts)


def ntp_timetag(unix_seconds: float | None = None) -> int:
    """NTP time tag (64-bit fixed point, seconds since 1900) of a Unix time (default now)."""
    t = time.time() if unix_seconds is None else float(unix_seconds)
    seconds = int(t) + _NTP_UNIX
    return (seconds << 32) | int((t - int(t)) * 2**32)


def bundle(elements, *, timetag: int = IMMEDIATELY) -> bytes:
    """An OSC bundle of encoded messages (or bundles) with a 64-bit NTP ``timetag``."""
    parts = [_string("#bundle"), struct.pack(">Q", timetag)]
    for element in elements:
        parts += [struct.pack(">i", len(element)), element]
    return b"".join(parts)


def _parse_message(data: bytes):
    address, pos = _read_string(data, 0)
    tags, pos = _read_string(data, pos)
    if not tags.startswith(","):
        raise ProtocolError(f"OSC type tag string must start with ','; got {tags!r}")
    args = []
    for tag in tags[1:]:
        if tag == "s":
            value, pos = _read_string(data, pos)
        elif tag in _ARG:
            size = struct.calcsize(_ARG[tag])
            if pos + size > len(data):
                raise ProtocolError(f"OSC message {address} ends inside its arguments")
            (value,) = struct.unpack_from(_ARG[tag], data, pos)
            pos += size
        else:
            raise ProtocolError(f"OSC type tag {tag!r} is not supported")
        args.append(value)
    return address, args


def parse(data: bytes):
    """Decode an OSC packet: ``(address, args)`` for a message, or
    ``("#bundle", timetag, [elements...])`` for a bundle (elements parsed recursively)."""
    data = bytes(data)
    if data.startswith(b"#bundle\0"):
        if len(data) < 16:
            raise ProtocolError("OSC bundle shorter than its 16-byte header")
        (timetag,) = struct.unpack_from(">Q", data, 8)
        pos, out = 16, []
        while pos < len(data):
            if pos + 4 > len(data):
                raise ProtocolError(f"OSC bundle element size at byte {pos} is truncated")
            (size,) = struct.unpack_from(">i", data, pos)
            if size < 0 or pos + 4 + size > len(data):
                raise ProtocolError(f"OSC bundle element at byte {pos} has bad size {size}")
            out.append(parse(data[pos + 4:pos + 4 + size]))
            pos += 4 + size
        return "#bundle", timetag, out
    return _parse_message(data)


def frame_bundle(frame: int, timestamp_us: int, xyz, labels, track_ids, names, *,
                 prefix: str = "/primas", timetag: int = IMMEDIATELY) -> bytes:
    """The bundle of one 3-D frame.

    Parameters
    ----------
    frame, timestamp_us : int
    xyz : (M, 3) array_like
        Marker positions (metres).
    labels : (M,) int
        Index into ``names`` of each point, -1 where unlabelled.
    track_ids : (M,) int
        Track id of each point, -1 where untracked (such points are not sent).
    names : sequence of str
        Marker labels.
    """
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    labels = np.asarray(labels, np.int64).reshape(-1)
    track_ids = np.asarray(track_ids, np.int64).reshape(-1)
    if not len(labels) == len(track_ids) == len(xyz):
        raise ProtocolError(f"labels {labels.shape} and track ids {track_ids.shape} must have "
                            f"one entry per point of xyz {xyz.shape}")
    elements = [message(f"{prefix}/frame", int(frame), int(timestamp_us), len(xyz),
                        types="ihi")]
    for p, lab, tid in zip(xyz.tolist(), labels.tolist(), track_ids.tolist(), strict=True):
        if lab >= 0:
            elements.append(message(f"{prefix}/marker/{names[lab]}", *p, types="fff"))
        elif tid >= 0:
            elements.append(message(f"{prefix}/point", tid, *p, types="ifff"))
    return bundle(elements, timetag=timetag)


class OscPublisher:
    """A host subscriber sending each :class:`~core.live.host.LiveFrame` as one OSC bundle
    over UDP to ``address`` ``(host, port)``."""

    def __init__(self, address, *, prefix: str = "/primas"):
        import socket

        self.address, self.prefix = tuple(address), prefix
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sent = self.failed = 0

    def __call__(self, frame) -> None:
        data = frame_bundle(frame.frame, frame.timestamp_us, frame.xyz, frame.labels,
                            frame.track_ids, frame.names, prefix=self.prefix)
        try:
            self.sock.sendto(data, self.address)
            self.sent += 1
        except OSError:  # nobody listening: OSC over UDP is fire-and-forget
            self.failed += 1

    def close(self) -> None:
        self.sock.close()
