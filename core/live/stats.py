"""Counters and latency figures of the live host (:class:`core.live.host.Host`)."""

from __future__ import annotations

import collections
from dataclasses import dataclass, field

import numpy as np

__all__ = ["CameraStats", "HostStats", "percentiles"]


@dataclass
class CameraStats:
    """Per-camera reception figures (``rate`` and ``markers`` over the last second)."""

    packets: int = 0
    markers: int = 0
    rate: float = 0.0
    lost: int = 0
    late: int = 0
    restarts: int = 0
    last_us: int | None = None
    window: int = 0


@dataclass
class HostStats:
    received: int = 0
    malformed: int = 0
    frames: int = 0
    incomplete: int = 0
    lost: int = 0
    late: int = 0
    duplicate: int = 0
    control: int = 0
    errors: int = 0
    shed: int = 0
    socket_drops: int = 0
    last_error: str = ""
    reasons: collections.Counter = field(default_factory=collections.Counter)

    def line(self) -> str:
        """``received=N malformed=N frames=N incomplete=N lost=N``."""
        return (f"received={self.received} malformed={self.malformed} frames={self.frames} "
                f"incomplete={self.incomplete} lost={self.lost}")


def percentiles(values) -> tuple[float, float]:
    """``(p50, p99)`` of ``values`` (NaN for none)."""
    if len(values) == 0:
        return float("nan"), float("nan")
    p50, p99 = np.percentile(np.asarray(values, np.float64), [50, 99])
    return float(p50), float(p99)
