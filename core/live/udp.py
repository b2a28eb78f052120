"""UDP sockets of the live host: binding, addresses, and receiving with the kernel's count
of dropped datagrams."""

from __future__ import annotations

import socket
import time

from ..errors import InputError
from .packing import MAX_PACKET
from .protocol import clock_us

__all__ = ["bind_udp", "parse_address", "receiver"]

#: ``SO_RXQ_OVFL`` (Linux): the kernel attaches its count of dropped datagrams to each one.
_SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)
#: ``SO_TIMESTAMPNS`` (Linux): ... and its arrival time (``CLOCK_REALTIME`` timespec).
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)


def receiver(sock, stats):
    """``receive(timeout) -> (data, address, arrival_us)`` or ``(None, None, None)`` when
    nothing arrived within ``timeout`` seconds (0: only what is queued).

    Keeps ``stats.socket_drops``; ``arrival_us`` is when the datagram reached the socket,
    on the host clock (:func:`core.live.protocol.clock_us`), where the kernel says
    (Linux), else None.
    """
    space = 0
    try:
        sock.setsockopt(socket.SOL_SOCKET, _SO_RXQ_OVFL, 1)
        space += socket.CMSG_SPACE(4)
        sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        space += socket.CMSG_SPACE(16)
    except (OSError, AttributeError):
        pass

    def receive(timeout):
        sock.settimeout(timeout if timeout > 0 else 0.0)
        try:
            if not space:
                data, addr = sock.recvfrom(MAX_PACKET + 1)
                return data, addr, None
            data, ancillary, _flags, addr = sock.recvmsg(MAX_PACKET + 1, space)
        except (TimeoutError, socket.timeout, BlockingIOError):
            return None, None, None
        arrival = None
        for level, kind, value in ancillary:
            if level != socket.SOL_SOCKET:
                continue
            if kind == _SO_RXQ_OVFL and len(value) >= 4:
                stats.socket_drops = int.from_bytes(value[:4], "little")
            elif kind == _SO_TIMESTAMPNS and len(value) >= 16:
                sec = int.from_bytes(value[:8], "little", signed=True)
                nsec = int.from_bytes(value[8:16], "little", signed=True)
                age_us = (time.time_ns() - (sec * 1_000_000_000 + nsec)) // 1000
                arrival = clock_us() - max(age_us, 0)
        return data, addr, arrival

    return receive


def parse_address(text: str, *, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """``"HOST:PORT"`` or ``"PORT"`` → ``(host, port)``."""
    host, _, port = str(text).rpartition(":")
    try:
        number = int(port)
    except ValueError:
        raise InputError(f"address {text!r} must be HOST:PORT (e.g. 127.0.0.1:9000)") from None
    if not 0 <= number <= 65535:
        raise InputError(f"port {number} in {text!r} must be between 0 and 65535")
    return host or default_host, number


def bind_udp(host: str = "127.0.0.1", port: int = 0, *, buffer: int = 4 << 20):
    """A UDP socket bound to ``host:port`` (port 0: any free one) with a large receive
    buffer."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, buffer)
    except OSError:
        pass
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise InputError(f"cannot listen on {host}:{port} ({exc.strerror}); choose a free "
                         "port") from None
    return sock
