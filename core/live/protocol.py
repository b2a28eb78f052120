"""The live-capture packet layer: frame packets, control messages, clocks and sequences.

Nodes send the host one frame packet per camera frame (:mod:`core.live.packing`: magic ``b"PM"``,
version, camera index, frame number, capture timestamp, the 6-byte centres, CRC-32). On top
of that this module defines the *control messages* that let a node join, find the host's
clock and rejoin after a restart, and the bookkeeping of each camera's frame sequence.

Control message layout (little-endian, :data:`CONTROL_SIZE` = 48 bytes)
------------------------------------------------------------------------
=======  =====  ===========================================================================
offset   type   field
=======  =====  ===========================================================================
0        2s     magic ``b"PC"``
2        u8     version (:data:`CONTROL_VERSION`)
3        u8     kind: :data:`HELLO`, :data:`WELCOME`, :data:`SYNC`, :data:`SYNC_REPLY`,
                :data:`BYE`
4        u16    camera index
6        u16    reserved, 0
8        u32    sequence number (the node's counter; echoed in replies)
12       u32    session: a random id a node draws at start (a restarted node has a new one)
16       u64    ``t_node``: the node's clock when it sent the request (µs; echoed)
24       u64    ``t_host``: the host's clock when it answered (µs; 0 in requests)
32       u64    ``epoch``: host-clock time of capture frame 0 (µs; 0 in requests)
40       f32    capture rate (Hz) announced by the host (0 in requests)
44       u32    CRC-32 (zlib) of the message with this field zero
=======  =====  ===========================================================================

Clock distribution
------------------
A node sends HELLO (then SYNC) with ``t_node`` = its clock; the host answers WELCOME
(SYNC_REPLY) with its own clock ``t_host``. On receipt at node time ``t_back`` the node's
estimate of the host clock offset is ``t_host − (t_node + t_back)/2``, good to half the
round trip; :class:`ClockSync` keeps the sample of the shortest round trip (the NTP
rule). Live devices stamp frames on the host clock (:data:`core.live.packing.FRAME_HOST_CLOCK`)
and number them by the host's time window ``round((t − epoch) · rate)``, so cameras started
at different times, or restarted, land in the same frame numbers.
"""

from __future__ import annotations

import collections
import struct
import time
import zlib
from dataclasses import dataclass

import numpy as np

from ..errors import ProtocolError
from .packing import MAGIC as FRAME_MAGIC
from .packing import unpack_frame

__all__ = [
    "CONTROL_MAGIC", "CONTROL_VERSION", "CONTROL_SIZE", "HELLO", "WELCOME", "SYNC",
    "SYNC_REPLY", "BYE", "Control", "pack_control", "unpack_control", "decode_packet",
    "clock_us", "ClockSync", "frame_slot", "slot_time", "Sequence",
]

CONTROL_MAGIC = b"PC"
CONTROL_VERSION = 1
HELLO, WELCOME, SYNC, SYNC_REPLY, BYE = 1, 2, 3, 4, 5
_KINDS = {HELLO: "hello", WELCOME: "welcome", SYNC: "sync", SYNC_REPLY: "sync-reply",
          BYE: "bye"}
_CONTROL = struct.Struct("<2sBBHHIIQQQfI")
CONTROL_SIZE = _CONTROL.size  # 48
_MAX_RATE = 100_000.0


@dataclass(frozen=True)
class Control:
    """One control message (see the module docstring for the fields)."""

    kind: int
    camera: int = 0
    seq: int = 0
    session: int = 0
    t_node: int = 0
    t_host: int = 0
    epoch: int = 0
    rate: float = 0.0

    @property
    def name(self) -> str:
        return _KINDS[self.kind]


def _fields(msg: Control):
    return (CONTROL_MAGIC, CONTROL_VERSION, msg.kind, msg.camera, 0, msg.seq, msg.session,
            msg.t_node, msg.t_host, msg.epoch, msg.rate)


def pack_control(msg: Control) -> bytes:
    """Encode a :class:`Control` message (48 bytes).

    Raises
    ------
    ProtocolError
        Unknown kind, integers out of range, a rate that is not finite or out of
        ``[0, 100000]`` Hz.
    """
    if msg.kind not in _KINDS:
        raise ProtocolError(f"unknown control kind {msg.kind}; use HELLO, WELCOME, SYNC, "
                            "SYNC_REPLY or BYE")
    if not (np.isfinite(msg.rate) and 0.0 <= msg.rate <= _MAX_RATE):
        raise ProtocolError(f"rate must be finite and within [0, {_MAX_RATE:g}] Hz; got "
                            f"{msg.rate}")
    try:
        body = _CONTROL.pack(*_fields(msg), 0)
    except struct.error as exc:
        raise ProtocolError(f"control message field out of range ({exc}): {msg}") from None
    return body[:-4] + struct.pack("<I", zlib.crc32(body))


def unpack_control(data) -> Control:
    """Decode and validate a control message (size, magic, version, kind, rate, CRC)."""
    raw = bytes(data)
    if len(raw) != CONTROL_SIZE:
        raise ProtocolError(f"control message has {len(raw)} bytes; expected {CONTROL_SIZE}")
    (magic, version, kind, camera, reserved, seq, session, t_node, t_host, epoch, rate,
     crc) = _CONTROL.unpack(raw)
    if magic != CONTROL_MAGIC:
        raise ProtocolError(f"control message does not start with {CONTROL_MAGIC!r} "
                            f"(got {magic!r})")
    if version != CONTROL_VERSION:
        raise ProtocolError(f"control message version {version} is not supported (this is "
                            f"version {CONTROL_VERSION}); run the same PRIMAS on node and host")
    if zlib.crc32(raw[:-4] + b"\0\0\0\0") != crc:
        raise ProtocolError("control message checksum does not match: it is corrupted")
    if kind not in _KINDS or reserved != 0:
        raise ProtocolError(f"control message has unknown kind {kind} or reserved bits "
                            f"{reserved:#x}")
    if not (np.isfinite(rate) and 0.0 <= rate <= _MAX_RATE):
        raise ProtocolError(f"control message rate {rate} is not a finite rate in "
                            f"[0, {_MAX_RATE:g}] Hz")
    return Control(kind, camera, seq, session, t_node, t_host, epoch, float(rate))


def decode_packet(data):
    """Decode a datagram: ``("frame", (header, xy, quality))`` or ``("control", Control)``.

    Raises
    ------
    ProtocolError
        Anything that is not a valid frame packet or control message.
    """
    raw = bytes(data)
    head = raw[:2]
    if head == FRAME_MAGIC:
        return "frame", unpack_frame(raw)
    if head == CONTROL_MAGIC:
        return "control", unpack_control(raw)
    raise ProtocolError(f"datagram of {len(raw)} bytes starts with {head!r}: neither a "
                        f"frame packet ({FRAME_MAGIC!r}) nor a control message "
                        f"({CONTROL_MAGIC!r})")


def clock_us() -> int:
    """This machine's monotonic clock in microseconds (the host clock, on the host)."""
    return time.monotonic_ns() // 1000


class ClockSync:
    """Estimate of the host clock from request/reply pairs: of the last ``window``
    samples, the one with the shortest round trip wins (so the estimate follows a slow
    drift between the machines' clocks).

    ``offset`` is ``host − local`` in microseconds; :meth:`host_now` applies it.
    """

    def __init__(self, *, window: int = 8):
        self.offset: int | None = None
        self.rtt: int | None = None
        self.epoch: int | None = None
        self.rate: float | None = None
        self._samples: collections.deque = collections.deque(maxlen=int(window))

    def add(self, reply: Control, t_back: int) -> None:
        """Take a WELCOME or SYNC_REPLY received at local time ``t_back`` (µs)."""
        rtt = int(t_back) - int(reply.t_node)
        if rtt < 0:
            raise ProtocolError(f"reply echoes a send time {reply.t_node} µs after its "
                                f"arrival {t_back} µs: not an answer to this node")
        offset = int(reply.t_host) - (int(reply.t_node) + int(t_back)) // 2
        self._samples.append((rtt, offset))
        self.rtt, self.offset = min(self._samples)
        self.epoch, self.rate = int(reply.epoch), float(reply.rate)

    @property
    def synced(self) -> bool:
        return self.offset is not None

    def host_now(self) -> int:
        """Host-clock time now (µs); the local clock when not synchronised."""
        return clock_us() + (self.offset or 0)


def frame_slot(t_us, epoch_us: int, rate: float) -> int:
    """Frame number of host-clock time ``t_us``: ``round((t − epoch) · rate)``, >= 0."""
    return max(0, int(round((int(t_us) - int(epoch_us)) * float(rate) / 1e6)))


def slot_time(slot: int, epoch_us: int, rate: float) -> int:
    """Host-clock time (µs) of frame ``slot``: ``epoch + slot / rate``."""
    return int(epoch_us) + int(round(int(slot) * 1e6 / float(rate)))


class Sequence:
    """The frame numbers of one camera's stream: gaps, repeats and restarts.

    :meth:`observe` classifies each new frame number against the newest one seen:
    ``"first"``, ``"next"`` (one more), ``"gap"`` (later, with ``lost`` packets
    skipped), ``"old"`` (earlier or repeated: a late or duplicated packet) or ``"restart"``
    (more than ``restart_after`` frames back, or a new session: the node was restarted).
    """

    def __init__(self, *, restart_after: int = 200):
        self.restart_after = int(restart_after)
        self.last: int | None = None
        self.session: int | None = None
        self.lost = 0
        self.old = 0
        self.restarts = 0

    def new_session(self, session: int) -> bool:
        """Note a node's session id (from HELLO); True when it changed (a rejoin)."""
        changed = self.session is not None and session != self.session
        self.session = session
        if changed:
            self.restarts += 1
            self.last = None
        return changed

    def observe(self, frame: int) -> str:
        frame = int(frame)
        if self.last is None:
            self.last = frame
            return "first"
        step = frame - self.last
        if step == 1:
            self.last = frame
            return "next"
        if step > 1:
            self.lost += step - 1
            self.last = frame
            return "gap"
        if step < -self.restart_after:
            self.restarts += 1
            self.last = frame
            return "restart"
        self.old += 1
        return "old"
