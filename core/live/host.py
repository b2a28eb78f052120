"""The live host: receive the nodes' packets, group them by frame, reconstruct, track,
label and publish each 3-D frame (paper sections 2.1, 3 and 6).

:class:`Host` is a library object; ``primas host`` (:mod:`core.cli.host`) and the Blender
add-on drive it. One thread owns it: :meth:`Host.serve` receives datagrams on a UDP socket
and calls :meth:`Host.handle` for each and :meth:`Host.poll` between them; tests and other
drivers may call those two directly.

Grouping
--------
Packets are grouped by frame number (nodes number frames from their source, or by the
host's time window when they stamp with the host clock, :mod:`core.live.protocol`). A frame
is published as soon as every *live* camera — one that sent a frame packet within
``camera_timeout`` seconds, or joined (HELLO) and the capture has not been running that long
— has delivered it, or at its deadline, ``deadline`` seconds
after its first packet arrived, with whatever cameras it has: a late or dead camera never
stalls the others. Frames are published in order: when a newer frame is ready, older pending
ones go out first; a packet for an already published frame is *late* and dropped. A frame
without all calibrated cameras counts as *incomplete* (its latency is kept apart); frame
numbers skipped between published frames count as *lost*, and so do frames dropped
unprocessed because the host fell more than ``max_lag`` behind (*shed*).

Processing
----------
Each published frame is reconstructed with the tracker's predictions
(:func:`core.live.guided.guided_reconstruct`: the tracked markers found by projecting their
predicted positions, only the image points left over matched as :func:`core.reconstruct_frame`
would), then tracked and labelled. The receive loop (:meth:`Host.serve`) takes everything the
socket holds before it judges deadlines, so a host that was not scheduled for a while
completes the frames whose packets arrived meanwhile (late, with that latency) instead of
publishing them incomplete.

Validation
----------
Every datagram is decoded with :func:`core.live.protocol.decode_packet` (size, magic,
version, counts, flags, CRC) and checked against the calibration: camera index in range,
every centre inside that camera's image, frame number within ``max_ahead`` frames of the
newest published one. Anything else is counted as malformed (by reason) and dropped.

Latency is ``published − capture stamp`` of the frame's earliest camera when the nodes stamp
with the host clock, else ``published − arrival`` of its first packet (microseconds). For
complete frames it is also kept in two parts: *gather*, from that start to the arrival of
the frame's last packet at the socket (the nodes, their scheduling and the network; the
kernel's receive time where it gives one, Linux), and *process*, from there to the
publication (the host: waiting for its turn, then the work).
"""

from __future__ import annotations

import collections
import re
import threading
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError, PrimasError, ProtocolError
from ..reconstruct.frame import reconstruct_frame
from ..reconstruct.geometry import prepare_cameras
from ..track.labelling import Labeller
from ..track.tracking import Tracker
from .guided import guided_reconstruct
from .packing import FRAME_HOST_CLOCK
from .protocol import (
    BYE,
    HELLO,
    SYNC,
    SYNC_REPLY,
    WELCOME,
    Control,
    Sequence,
    clock_us,
    decode_packet,
    pack_control,
)
from .stats import CameraStats, HostStats, percentiles
from .udp import bind_udp, parse_address, receiver

__all__ = ["LiveFrame", "Host", "HostStats", "CameraStats", "bind_udp", "parse_address"]

#: Datagrams taken from the socket at most before the deadlines are judged again.
_DRAIN = 1000


@dataclass(eq=False)
class LiveFrame:
    """One published 3-D frame.

    Attributes
    ----------
    frame : int
        Frame number.
    timestamp_us : int
        Capture stamp of the earliest camera (µs; host clock if ``host_clock``).
    published_us : int
        Host clock when published.
    latency_us : int
        See the module docstring.
    xyz : (M, 3) float64
        Reconstructed points (metres, world).
    residual : (M,) float64
        RMS reprojection error (px).
    cameras : (M, C) bool
        Cameras that saw each point.
    track_ids : (M,) int64
        Track id per point (-1: not on a confirmed track).
    labels : (M,) int64
        Marker index into ``names`` per point (-1: unlabelled).
    names : tuple of str
        The marker set's labels (empty without a marker set).
    present : (C,) bool
        Cameras whose packet is in the frame.
    counts : (C,) int64
        Markers each camera sent (0 for absent cameras).
    notes : list of str
    trajectory_ids : (M,) int64, optional
        Track id per point, tentative tracks included (every point has one): what the
        recorder keeps, so that a take holds every point (default: ``track_ids``).
    """

    frame: int
    timestamp_us: int
    published_us: int
    latency_us: int
    xyz: np.ndarray
    residual: np.ndarray
    cameras: np.ndarray
    track_ids: np.ndarray
    labels: np.ndarray
    names: tuple
    present: np.ndarray
    counts: np.ndarray
    host_clock: bool = True
    notes: list = field(default_factory=list)
    trajectory_ids: np.ndarray | None = None

    @property
    def complete(self) -> bool:
        return bool(self.present.all())

    def labelled(self) -> np.ndarray:
        """``(K, 3)`` positions of the ``K = len(names)`` markers, NaN where not seen."""
        out = np.full((len(self.names), 3), np.nan)
        on = self.labels >= 0
        out[self.labels[on]] = self.xyz[on]
        return out


class _Pending:
    __slots__ = ("frame", "first_us", "last_us", "points", "stamps", "host_clock")

    def __init__(self, frame, n_cameras, now):
        self.frame, self.first_us, self.last_us = frame, now, now
        self.points = [None] * n_cameras
        self.stamps = np.full(n_cameras, -1, np.int64)
        self.host_clock = True


def _reason(exc) -> str:
    """A short category of a ProtocolError's message (numbers and quoted bytes removed)."""
    text = re.sub(r"b'.*?'|b\".*?\"|\(.*?\)|[0-9]+", "N", str(exc).split(";")[0])
    return text[:48]


class Host:
    """Live reconstruction host.

    Parameters
    ----------
    cameras : CameraSet
        The calibration; packets name cameras by their index in it.
    markerset : MarkerSet, optional
        Labels the tracked points (:class:`core.track.labelling.Labeller`).
    figure : Figure, optional
        For the labeller's hinge markers.
    rate : float
        Capture rate announced to the nodes (Hz); also the tracker's rate.
    deadline : float, optional
        Seconds after a frame's first packet at which it is published regardless
        (default one frame period).
    camera_timeout : float
        A camera silent for longer is not waited for.
    lead : float
        Seconds from the first node's HELLO to frame 0 of the capture (time for the other
        nodes to join), unless :meth:`start_capture` set the epoch.
    max_ahead : int
        Frame packets more than this many frames ahead of the newest published frame are
        rejected (a garbled or foreign stream cannot push the host's window away).
    matcher : str
        Passed to :func:`core.reconstruct_frame`, with ``reconstruct_options``.
    defer_search : bool
        Publish each frame with the labels carried and checked, and run the labeller's
        search for unlabelled tracks (:meth:`core.track.labelling.Labeller.step` with ``defer``)
        after publishing: labels it finds count from the next frame, and the frames it
        runs on (every 16th while a track stays unlabelled) are not held back by it.
    guided : bool
        Reconstruct with the tracker's predictions (:func:`core.live.guided.
        guided_reconstruct`: the tracked markers found by projection, only the other image
        points matched); False: :func:`core.reconstruct_frame` on every frame.
    tracker_options, labeller_options : dict, optional
    max_lag : float or None
        Load shedding, a last resort: a frame whose earliest host-clock stamp is more than
        ``max_lag`` seconds old when its turn comes (the host has fallen that far behind the
        nodes and its socket holds a backlog) is dropped unprocessed, counted in
        ``stats.shed`` and ``stats.lost``. A frame less late is processed late (its latency
        says so): the default, 2 s, sheds only on a host that cannot keep up at all. None
        or 0: never drop.
    clock : callable
        Host clock in µs (default :func:`core.live.protocol.clock_us`).
    """

    def __init__(self, cameras, *, markerset=None, figure=None, rate: float = 100.0,
                 deadline: float | None = None, camera_timeout: float = 0.5,
                 lead: float = 1.0, max_ahead: int = 10_000, matcher: str = "plane",
                 reconstruct_options=None, tracker_options=None, labeller_options=None,
                 max_lag: float | None = 2.0, guided: bool = True,
                 defer_search: bool = True, clock=clock_us,
                 history: int = 100_000):
        if not (np.isfinite(rate) and 0 < rate <= 10_000):
            raise InputError(f"rate must be a positive number of Hz up to 10000; got {rate}")
        self.cameras = cameras
        self.prepared = prepare_cameras(cameras)
        self.n_cameras = len(self.prepared)
        self.rate = float(rate)
        self.deadline_us = int(round(1e6 * (1.0 / rate if deadline is None else deadline)))
        if self.deadline_us <= 0:
            raise InputError(f"deadline must be positive seconds; got {deadline}")
        self.timeout_us = int(camera_timeout * 1e6)
        self.lead_us = int(lead * 1e6)
        self.max_ahead = int(max_ahead)
        self.max_lag_us = int((max_lag or 0.0) * 1e6)
        self.matcher, self.reconstruct_options = matcher, dict(reconstruct_options or {})
        self.guided, self.defer_search = bool(guided), bool(defer_search)
        self.tracker = Tracker(rate=self.rate, **(tracker_options or {}))
        self.markerset = markerset
        self.labeller = (Labeller(markerset, figure, **(labeller_options or {}))
                         if markerset is not None else None)
        self.names = tuple(markerset.names) if markerset is not None else ()
        self.clock = clock
        self.epoch_us: int | None = None
        self.stats = HostStats()
        self.camera_stats = [CameraStats() for _ in range(self.n_cameras)]
        self._sequences = [Sequence() for _ in range(self.n_cameras)]
        self._sizes = np.array([cam.size for cam in self.prepared.cameras], np.float64)
        self._pending: dict[int, _Pending] = {}
        self._last_published: int | None = None
        self._subscribers: list = []
        self._lock = threading.Lock()
        self.latency_complete = collections.deque(maxlen=history)
        # complete frames' latency in two parts: the last packet's arrival after the
        # earliest stamp (the nodes and the network), the publication after that (the host)
        self.gather_complete = collections.deque(maxlen=history)
        self.process_complete = collections.deque(maxlen=history)
        self.latency_incomplete = collections.deque(maxlen=history)
        self._window_complete: list[int] = []
        self._window_incomplete: list[int] = []
        self._points = [0, 0]  # reconstructed points over incomplete, complete frames

    # ---------------------------------------------------------------- subscribers
    def subscribe(self, callback):
        """Call ``callback(frame: LiveFrame)`` for every published frame; returns it.

        Callbacks run on the host's thread; an exception in one is counted in
        ``stats.errors`` and does not stop the host.
        """
        with self._lock:
            self._subscribers.append(callback)
        return callback

    def unsubscribe(self, callback) -> None:
        with self._lock:
            if callback in self._subscribers:
                self._subscribers.remove(callback)

    # ---------------------------------------------------------------- capture clock
    def start_capture(self, now_us: int | None = None) -> int:
        """Set frame 0 of the capture at host time ``now_us`` (default now); returns it."""
        self.epoch_us = int(self.clock() if now_us is None else now_us)
        return self.epoch_us

    def _reply(self, msg: Control, kind: int, now: int) -> bytes:
        return pack_control(Control(kind, msg.camera, msg.seq, msg.session, msg.t_node, now,
                                    self.epoch_us or 0, self.rate))

    def _control(self, msg: Control, now: int):
        self.stats.control += 1
        if msg.kind not in (HELLO, SYNC, BYE):
            self._malformed("control message a host does not accept")
            return None
        if msg.camera >= self.n_cameras:
            self._malformed("camera index out of range")
            return None
        if msg.kind == BYE:
            self.camera_stats[msg.camera].last_us = None  # stop waiting for it
            return None
        if msg.kind == HELLO:
            if self._sequences[msg.camera].new_session(msg.session):
                self.camera_stats[msg.camera].restarts += 1
            if self.epoch_us is None:
                self.epoch_us = now + self.lead_us
            # expect its frames from now on (until it has been silent for camera_timeout
            # after the capture starts)
            self.camera_stats[msg.camera].last_us = max(now, self.epoch_us)
            return self._reply(msg, WELCOME, now)
        return self._reply(msg, SYNC_REPLY, now)

    # ---------------------------------------------------------------- packets
    def _malformed(self, reason: str) -> None:
        self.stats.malformed += 1
        reasons = self.stats.reasons
        reasons[reason if reason in reasons or len(reasons) < 32 else "other"] += 1

    def handle(self, data, now_us: int | None = None, *, arrival_us: int | None = None):
        """Validate and take one datagram; returns the reply to send back, or None.

        ``arrival_us``: when it reached the socket (default ``now_us``), for the latency's
        split into gather and process. Never raises for bad input: malformed datagrams are
        counted and dropped.
        """
        now = self.clock() if now_us is None else int(now_us)
        self.stats.received += 1
        try:
            kind, content = decode_packet(data)
        except ProtocolError as exc:
            self._malformed(_reason(exc))
            return None
        if kind == "control":
            return self._control(content, now)
        header, xy, _quality = content
        c = header.camera
        if c >= self.n_cameras:
            self._malformed("camera index out of range")
            return None
        if len(xy) and (xy.min() < -0.5 or np.any(xy.max(axis=0) > self._sizes[c] - 0.5)):
            self._malformed("centre outside the camera image")
            return None
        last = self._last_published
        if last is not None and header.frame > last + self.max_ahead:
            self._malformed("frame number too far ahead")
            return None
        cs = self.camera_stats[c]
        seq = self._sequences[c]
        before = seq.lost
        seq.observe(header.frame)
        cs.lost += seq.lost - before
        cs.packets += 1
        cs.window += 1
        cs.markers = len(xy)
        cs.last_us = now
        if last is not None and header.frame <= last:
            self.stats.late += 1
            cs.late += 1
            return None
        pending = self._pending.get(header.frame)
        if pending is None:
            pending = self._pending[header.frame] = _Pending(header.frame, self.n_cameras, now)
        if pending.points[c] is not None:
            self.stats.duplicate += 1
            return None
        pending.points[c] = xy
        pending.last_us = now if arrival_us is None else min(int(arrival_us), now)
        pending.stamps[c] = header.timestamp_us
        pending.host_clock &= bool(header.flags & FRAME_HOST_CLOCK)
        if self._ready(pending, now):
            self._publish_through(header.frame, now)
        return None

    def _ready(self, pending: _Pending, now: int) -> bool:
        """Every live camera has delivered (plain Python: six cameras, once per packet)."""
        timeout = self.timeout_us
        for xy, cs in zip(pending.points, self.camera_stats, strict=True):
            if xy is None and cs.last_us is not None and now - cs.last_us <= timeout:
                return False
        return True

    def _publish_through(self, frame: int, now: int) -> None:
        for f in sorted(k for k in self._pending if k <= frame):
            self._publish(self._pending.pop(f), now)

    def next_deadline_us(self) -> int | None:
        """Host time of the earliest pending frame's deadline (None when nothing waits)."""
        if not self._pending:
            return None
        return min(p.first_us for p in self._pending.values()) + self.deadline_us

    def poll(self, now_us: int | None = None) -> int:
        """Publish the frames whose deadline has passed (and those before them); returns
        how many were published."""
        now = self.clock() if now_us is None else int(now_us)
        due = [f for f, p in self._pending.items() if now >= p.first_us + self.deadline_us]
        if not due:
            return 0
        n = len(self._pending)
        self._publish_through(max(due), now)
        return n - len(self._pending)

    # ---------------------------------------------------------------- processing
    def _advance_tracker(self, frame: int) -> None:
        if self._last_published is None:
            return
        gap = frame - self._last_published - 1
        self.stats.lost += max(gap, 0)
        for _ in range(min(max(gap, 0), self.tracker.max_gap + 2)):
            self.tracker.step(np.zeros((0, 3)))

    def _publish(self, pending: _Pending, now: int) -> None:
        present = pending.stamps >= 0
        self._advance_tracker(pending.frame)
        self._last_published = pending.frame
        if self.max_lag_us and pending.host_clock and \
                self.clock() - int(pending.stamps[present].min()) > self.max_lag_us:
            # the host is behind (its socket holds a backlog): drop the stale frame
            self.stats.shed += 1
            self.stats.lost += 1
            self.tracker.step(np.zeros((0, 3)))
            return
        notes = []
        try:
            if self.guided:
                points = guided_reconstruct(self.prepared, pending.points,
                                            self.tracker.predict()[1], matcher=self.matcher,
                                            **self.reconstruct_options)
            else:
                points = reconstruct_frame(self.prepared, pending.points,
                                           matcher=self.matcher, **self.reconstruct_options)
            xyz, residual, cams = points.xyz, points.residual, points.cameras
            notes = points.notes
            ids = self.tracker.step(xyz, residual, cams)
            every_id = self.tracker.last_ids
            labels = (self.labeller.step(ids, xyz, defer=self.defer_search)
                      if self.labeller is not None else np.full(len(xyz), -1, np.int64))
        except PrimasError as exc:
            self.stats.errors += 1
            self.stats.last_error = f"frame {pending.frame}: {exc}"
            xyz, residual = np.zeros((0, 3)), np.zeros(0)
            cams = np.zeros((0, self.n_cameras), bool)
            ids = labels = every_id = np.zeros(0, np.int64)
            notes = [str(exc)]
        published = self.clock()
        stamp = int(pending.stamps[present].min())
        start = stamp if pending.host_clock else pending.first_us
        latency = published - start
        counts = np.array([0 if p is None else len(p) for p in pending.points], np.int64)
        live = LiveFrame(pending.frame, stamp, published, latency, xyz, residual, cams, ids,
                         labels, self.names, present, counts, pending.host_clock, notes,
                         every_id)
        self.stats.frames += 1
        self._points[int(live.complete)] += len(xyz)
        if live.complete:
            self.latency_complete.append(latency)
            self.gather_complete.append(pending.last_us - start)
            self.process_complete.append(published - pending.last_us)
            self._window_complete.append(latency)
        else:
            self.stats.incomplete += 1
            self.latency_incomplete.append(latency)
            self._window_incomplete.append(latency)
        with self._lock:
            subscribers = list(self._subscribers)
        for callback in subscribers:
            try:
                callback(live)
            except Exception as exc:  # noqa: BLE001 - a subscriber must never stop the host
                self.stats.errors += 1
                self.stats.last_error = f"subscriber {callback!r}: {exc!r}"
        if self.labeller is not None:
            try:
                self.labeller.finish()  # the deferred label search, after publishing
            except PrimasError as exc:
                self.stats.errors += 1
                self.stats.last_error = f"frame {pending.frame}: {exc}"

    # ---------------------------------------------------------------- reports
    def summary(self) -> dict:
        """Counters, latency p50/p99 (ms) and mean points of complete and incomplete frames,
        per-camera figures."""
        # list() copies a deque atomically: another thread (Blender's panel) may call this
        # while the host's thread appends
        c50, c99 = percentiles(list(self.latency_complete))
        i50, i99 = percentiles(list(self.latency_incomplete))
        complete = np.asarray(list(self.latency_complete), np.float64) / 1e3
        tail = (np.percentile(complete, [90, 95, 99.9, 100]) if len(complete)
                else np.full(4, np.nan))
        g50, g99 = percentiles(list(self.gather_complete))
        p50, p99 = percentiles(list(self.process_complete))
        s = self.stats
        return dict(received=s.received, malformed=s.malformed, frames=s.frames,
                    incomplete=s.incomplete, lost=s.lost, late=s.late, duplicate=s.duplicate,
                    shed=s.shed, socket_drops=s.socket_drops,
                    errors=s.errors, last_error=s.last_error, complete_p50_ms=c50 / 1e3, complete_p99_ms=c99 / 1e3,
                    incomplete_p50_ms=i50 / 1e3, incomplete_p99_ms=i99 / 1e3,
                    complete_tail_ms=dict(zip(("p90", "p95", "p99.9", "max"),
                                              tail.tolist(), strict=True)),
                    complete_under_5ms=float(np.mean(complete < 5.0)) if len(complete)
                    else float("nan"),
                    gather_p50_ms=g50 / 1e3, gather_p99_ms=g99 / 1e3,
                    process_p50_ms=p50 / 1e3, process_p99_ms=p99 / 1e3,
                    reasons=dict(s.reasons),
                    points_complete=self._points[1] / max(s.frames - s.incomplete, 1),
                    points_incomplete=self._points[0] / max(s.incomplete, 1),
                    cameras=[dict(packets=cs.packets, rate=cs.rate, markers=cs.markers,
                                  lost=cs.lost, late=cs.late, restarts=cs.restarts)
                             for cs in self.camera_stats])

    def second_report(self, elapsed: float) -> str:
        """One line of figures for the last ``elapsed`` seconds (and resets that window)."""
        for cs in self.camera_stats:
            cs.rate, cs.window = cs.window / max(elapsed, 1e-9), 0
        c50, c99 = percentiles(self._window_complete)
        i50, i99 = percentiles(self._window_incomplete)
        self._window_complete, self._window_incomplete = [], []
        rates = " ".join(f"{cs.rate:.0f}" for cs in self.camera_stats)
        counts = " ".join(str(cs.markers) for cs in self.camera_stats)
        return (f"{self.stats.line()} late={self.stats.late} shed={self.stats.shed} "
                f"socket_drops={self.stats.socket_drops} "
                f"latency_ms complete p50={c50 / 1e3:.2f} p99={c99 / 1e3:.2f} incomplete "
                f"p50={i50 / 1e3:.2f} p99={i99 / 1e3:.2f} rate_hz=[{rates}] "
                f"markers=[{counts}]")

    # ---------------------------------------------------------------- the loop
    def serve(self, sock, *, stop=None, duration: float | None = None, report=None,
              report_every: float = 1.0, max_packets: int | None = None) -> HostStats:
        """Receive on ``sock`` until ``stop`` is set, ``duration`` seconds passed or
        ``max_packets`` datagrams arrived; ``report(line)`` every ``report_every`` s.

        Whatever the socket holds is taken before deadlines are judged, so a host that was
        not scheduled for a while processes the packets that arrived meanwhile late instead
        of publishing their frames as incomplete. Datagrams the kernel dropped for a full
        receive buffer are counted in ``stats.socket_drops`` (Linux, ``SO_RXQ_OVFL``).
        Pending frames are published before returning.
        """
        stop = stop if stop is not None else threading.Event()
        receive = receiver(sock, self.stats)
        start = self.clock()
        end = None if duration is None else start + int(duration * 1e6)
        next_report = start + int(report_every * 1e6)
        last_report = start
        count, closed = 0, False
        while not (stop.is_set() or closed) and (max_packets is None or count < max_packets):
            now = self.clock()
            if end is not None and now >= end:
                break
            wake = min(x for x in (self.next_deadline_us(), next_report, end, now + 100_000)
                       if x is not None)
            timeout = max(wake - now, 50) / 1e6
            for _ in range(_DRAIN):
                if max_packets is not None and count >= max_packets:
                    break
                try:
                    data, addr, arrival = receive(timeout)
                except OSError as exc:
                    if stop.is_set() or sock.fileno() < 0:
                        closed = True  # closed under us: the owner is shutting down
                        break
                    self.stats.errors += 1  # e.g. an ICMP error reported on the socket
                    self.stats.last_error = f"receive: {exc}"
                    break
                if data is None:
                    break
                count += 1
                reply = self.handle(data, self.clock(), arrival_us=arrival)
                if reply is not None:
                    try:
                        sock.sendto(reply, addr)
                    except OSError:
                        self.stats.errors += 1
                timeout = 0.0  # drain what is queued, then judge the deadlines
            now = self.clock()
            self.poll(now)
            if now >= next_report:
                line = self.second_report((now - last_report) / 1e6)
                if report is not None:
                    report(line)
                last_report, next_report = now, now + int(report_every * 1e6)
        self._publish_through(max(self._pending, default=-1), self.clock())
        return self.stats
