"""Live capture: camera nodes stream marker centres to a host that reconstructs, tracks,
labels, publishes (callbacks, OSC) and records each 3-D frame (paper sections 2.1, 3, 6).

* :mod:`.protocol` — frame packets (:mod:`core.live.packing`), control messages, clock sync.
* :mod:`.node` — sources (devices, video files, image folders, streams, replays) → packets.
* :mod:`.host` — :class:`Host`: grouping with deadlines, reconstruction, statistics.
* :mod:`.guided` — reconstruction of a frame from the tracker's predictions.
* :mod:`.stats` — the host's counters and latency figures.
* :mod:`.udp` — the host's socket: binding, addresses, receiving with the kernel's drops.
* :mod:`.recorder` — crash-safe recording to C3D.
* :mod:`.osc` — OSC 1.0 bundles, one per frame.
"""

from .host import Host, LiveFrame, bind_udp, parse_address
from .node import open_source, read_replay, run_node
from .osc import OscPublisher
from .recorder import Recorder, recover

__all__ = ["Host", "LiveFrame", "bind_udp", "parse_address", "open_source", "read_replay",
           "run_node", "OscPublisher", "Recorder", "recover"]
