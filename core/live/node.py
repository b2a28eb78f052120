"""A camera node: read frames from a source, reduce them to marker centres, send one
packet per frame to the host (paper section 3: the processing is done per camera).

Sources (:func:`open_source`)
-----------------------------
* an integer: a ``cv2.VideoCapture`` device; ``rtsp://`` or ``http(s)://`` URL: a stream.
  These are *live*: frames are numbered by the host's time window
  (:func:`core.live.protocol.frame_slot` of the host-clock capture time).
* a video file, or a folder of images (sorted by name): *indexed* by frame number.
* ``replay:FILE.csv``: precomputed centres, ``frame,x,y`` (:func:`read_replay`), indexed by
  the file's frame numbers.

Indexed sources are paced: frame ``k`` (the ``k``-th of the source) is sent at
``epoch + k / fps`` on the host clock, so nodes started at different times, or restarted,
send the same frame numbers at the same moments (a restarted node resumes at the current
frame, not at 0). A node falling behind by more than ``max_behind`` frames (default 5;
a second's worth for video files and replays, where skipping saves no work) skips ahead;
less behind, it sends the late frames at once.

Each image goes through :func:`core.detect.detect_markers`; the packet
(:func:`core.live.packing.pack_markers`, with quality bytes) is stamped with the host-clock
capture time (:data:`core.live.packing.FRAME_HOST_CLOCK`) once the node has joined the host;
without an answer to its HELLO it runs on its own clock.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FileFormatError, InputError, PrimasError, ProtocolError
from ..formats.files import read_text
from .packing import FRAME_HOST_CLOCK, FRAME_TRUNCATED, MAX_MARKERS, pack_frame
from .protocol import (
    BYE,
    HELLO,
    SYNC,
    SYNC_REPLY,
    WELCOME,
    ClockSync,
    Control,
    clock_us,
    frame_slot,
    pack_control,
    slot_time,
    unpack_control,
)

__all__ = ["read_replay", "open_source", "ReplaySource", "VideoSource", "FolderSource",
           "LiveSource", "NodeStats", "join", "run_node"]

_IMAGE_SUFFIXES = {".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp", ".pgm", ".ppm"}


def read_replay(path):
    """Frame numbers ``(F,)`` and the ``(N_f, 2)`` centres of each, from a ``frame,x,y`` CSV.

    The frames run from 0 to the last frame in the file: a frame without rows is a frame
    without markers, so replays of different cameras stay aligned on frame numbers.

    Raises
    ------
    InputError
        The file does not exist or cannot be read (see :mod:`core.formats.files`).
    FileFormatError
        The header is not ``frame,x,y``, there are no rows, or a row is not a frame
        (integer >= 0) and two finite numbers; the message gives the line.
    """
    path = Path(path)
    lines = read_text(path, "replay file",
                      hint="write one with core.synth.live.write_replay").split("\n")
    head = lines[0].strip().replace(" ", "")
    if head != "frame,x,y":
        raise FileFormatError(f"replay file {path}, line 1: it must start with the header "
                              f"'frame,x,y'; got {head[:40]!r}")
    rows = [line for line in lines[1:] if line.split("#")[0].strip()]
    if not rows:
        raise FileFormatError(f"replay file {path} has no rows after its header; give one "
                              "row frame,x,y per marker centre")
    try:
        table = np.loadtxt(rows, delimiter=",", ndmin=2)
    except ValueError:
        table = None
    if table is None or table.shape[1] != 3 or not np.isfinite(table).all() or \
            np.any(table[:, 0] < 0) or np.any(table[:, 0] != np.round(table[:, 0])):
        n = _bad_replay_line(lines)
        raise FileFormatError(f"replay file {path}, line {n}: rows must be frame (integer >= "
                              f"0), x, y, all finite; got {lines[n - 1][:60]!r}")
    frame = table[:, 0].astype(np.int64)
    order = np.argsort(frame, kind="stable")
    frame, xy = frame[order], table[order, 1:]
    first, last = 0, int(frame[-1])
    bounds = np.searchsorted(frame, np.arange(first, last + 2))
    return np.arange(first, last + 1), [xy[bounds[i]:bounds[i + 1]]
                                        for i in range(last - first + 1)]


def _bad_replay_line(lines) -> int:
    """Line number of the first row of a replay that is not frame (integer >= 0), x, y."""
    for n, line in enumerate(lines[1:], start=2):
        body = line.split("#")[0].strip()
        if not body:
            continue
        try:
            values = [float(v) for v in body.split(",")]
        except ValueError:
            return n
        if len(values) != 3 or not np.isfinite(values).all() or values[0] < 0 or \
                values[0] != round(values[0]):
            return n
    return 2


class ReplaySource:
    """Indexed source of precomputed centres (``replay:FILE.csv``).

    A replay stands for a camera whose frames are captured whatever the node does; sending
    a late frame costs no more than skipping it, so a node that was not scheduled for a
    while catches up (a second behind at most, as a video) instead of losing frames
    (``cheap_skip`` False).
    """

    indexed, images, cheap_skip = True, False, False

    def __init__(self, path):
        self.frames, self.points = read_replay(path)
        self.n_frames, self.fps = len(self.frames), None

    def get(self, k: int):
        return int(self.frames[k]), self.points[k]

    def close(self):
        pass


class VideoSource:
    """Indexed source: a video file read with ``cv2.VideoCapture``.

    Skipping frames saves no decoding (a decoder reads on or seeks to a key frame), so a
    node streaming a video skips only when a second behind (``cheap_skip`` False).
    """

    indexed, images, cheap_skip = True, True, False

    def __init__(self, path):
        import cv2

        self._cv2 = cv2
        self.capture = cv2.VideoCapture(str(path))
        if not self.capture.isOpened():
            raise InputError(f"OpenCV cannot open the video {path}; give a file it reads "
                             "(e.g. .avi, .mp4)")
        self.n_frames = int(self.capture.get(cv2.CAP_PROP_FRAME_COUNT)) or None
        self.fps = self.capture.get(cv2.CAP_PROP_FPS) or None
        self._next = 0

    def get(self, k: int):
        if k != self._next:
            self.capture.set(self._cv2.CAP_PROP_POS_FRAMES, k)
        ok, image = self.capture.read()
        self._next = k + 1
        if not ok:
            return k, None
        if image.ndim == 3:  # decoders hand back BGR even for grey video
            image = self._cv2.cvtColor(image, self._cv2.COLOR_BGR2GRAY)
        return k, image

    def close(self):
        self.capture.release()


class FolderSource:
    """Indexed source: the images of a folder, sorted by file name."""

    indexed, images, cheap_skip = True, True, True

    def __init__(self, path):
        self.files = sorted(p for p in Path(path).iterdir()
                            if p.suffix.lower() in _IMAGE_SUFFIXES)
        if not self.files:
            raise InputError(f"folder {path} has no images ({', '.join(sorted(_IMAGE_SUFFIXES))})")
        self.n_frames, self.fps = len(self.files), None

    def get(self, k: int):
        from ..detect.image import read_image

        return k, read_image(self.files[k])

    def close(self):
        pass


class LiveSource:
    """Live source: a ``cv2.VideoCapture`` device index or stream URL."""

    indexed, images = False, True

    def __init__(self, spec):
        import cv2

        self.capture = cv2.VideoCapture(spec)
        if not self.capture.isOpened():
            raise InputError(f"OpenCV cannot open the camera or stream {spec!r}; check the "
                             "device index or URL")
        self.n_frames, self.fps = None, self.capture.get(cv2.CAP_PROP_FPS) or None

    def read(self):
        ok, image = self.capture.read()
        return image if ok else None

    def close(self):
        self.capture.release()


def open_source(spec: str):
    """The source named by ``spec`` (see the module docstring)."""
    spec = str(spec)
    if spec.startswith("replay:"):
        return ReplaySource(spec[len("replay:"):])
    if spec.lstrip("-").isdigit():
        return LiveSource(int(spec))
    if spec.split("://")[0].lower() in ("rtsp", "http", "https") and "://" in spec:
        return LiveSource(spec)
    path = Path(spec)
    if path.is_dir():
        return FolderSource(path)
    if path.is_file():
        return VideoSource(path)
    raise InputError(f"source {spec!r} is not a device index, URL, replay:FILE.csv, folder or "
                     "existing video file")


@dataclass
class NodeStats:
    sent: int = 0
    skipped: int = 0
    dropped: int = 0
    errors: int = 0
    markers: int = 0
    busy_s: float = 0.0
    synced: bool = False
    seconds: float = 0.0
    cpu_s: float = 0.0

    def line(self) -> str:
        """``sent=N skipped=N dropped=N errors=N markers=N synced=0|1 seconds=S cpu=S``:
        ``seconds`` and ``cpu`` (process time) cover the streaming loop only."""
        return (f"sent={self.sent} skipped={self.skipped} dropped={self.dropped} "
                f"errors={self.errors} markers={self.markers} synced={int(self.synced)} "
                f"seconds={self.seconds:.3f} cpu={self.cpu_s:.3f}")


def join(sock, address, camera: int, session: int, *, tries: int = 10, wait: float = 0.2,
         syncs: int = 4) -> ClockSync:
    """HELLO the host (up to ``tries`` times) and refine the clock with ``syncs`` SYNCs.

    Returns an unsynchronised :class:`ClockSync` when the host does not answer.
    """
    clock = ClockSync()
    seq = 0
    for kind, count in ((HELLO, tries), (SYNC, syncs)):
        if kind == SYNC and not clock.synced:
            break
        for _ in range(count):
            seq += 1
            sock.sendto(pack_control(Control(kind, camera, seq, session, clock_us())), address)
            if _await_reply(sock, clock, session, seq, wait) and kind == HELLO:
                break
    return clock


def _await_reply(sock, clock: ClockSync, session: int, seq: int, wait: float) -> bool:
    deadline = time.monotonic() + wait
    while (left := deadline - time.monotonic()) > 0:
        sock.settimeout(max(left, 1e-3))
        try:
            data, _ = sock.recvfrom(2048)
        except (TimeoutError, socket.timeout):
            return False
        except OSError:  # e.g. ICMP port unreachable while the host starts
            time.sleep(min(left, wait / 4))
            return False
        try:
            reply = unpack_control(data)
        except ProtocolError:
            continue
        if reply.kind in (WELCOME, SYNC_REPLY) and reply.session == session and \
                reply.seq == seq:
            clock.add(reply, clock_us())
            return True
    return False


def _take_replies(sock, clock: ClockSync, session: int, *, max_rtt_us: int = 2_000) -> None:
    """Take the SYNC replies waiting on the socket (never blocks); replies that took longer
    than ``max_rtt_us`` are ignored (they say little about the offset: a reply read only
    after the node slept is as late as the sleep)."""
    sock.setblocking(False)
    try:
        while True:
            try:
                data = sock.recv(2048)
            except OSError:  # nothing waiting (BlockingIOError) or an ICMP error
                break
            try:
                reply = unpack_control(data)
            except ProtocolError:
                continue
            t_back = clock_us()
            if reply.kind == SYNC_REPLY and reply.session == session and \
                    0 <= t_back - reply.t_node <= max_rtt_us:
                clock.add(reply, t_back)
    finally:
        sock.setblocking(True)


def _markers(image, detect):
    """Centres ``(N, 2)`` and quality of one image, cut to what one packet holds."""
    if image is None:
        return np.zeros((0, 2)), None, 0
    found = detect(image)
    xy, quality = found.xy, {k: found.quality[k] for k in ("area", "radius", "border")
                             if k in found.quality}
    if "circularity" in found.quality:
        quality["circularity"] = found.quality["circularity"]
    flags = 0
    if len(xy) > MAX_MARKERS:
        keep = np.argsort(-np.asarray(quality["area"]))[:MAX_MARKERS]
        xy, quality = xy[keep], {k: np.asarray(v)[keep] for k, v in quality.items()}
        flags = FRAME_TRUNCATED
    return xy, quality, flags


def run_node(source, camera: int, address, *, fps: float | None = None,
             frames: int | None = None, duration: float | None = None, loss: float = 0.0,
             seed: int | None = None, stop=None, detect=None, log=None,
             join_tries: int = 50, skip_late: bool = True, max_behind: int = 5,
             resync: float = 2.0, sync_wait: float = 0.003) -> NodeStats:
    """Stream ``source`` to the host at ``address`` as camera ``camera``.

    Parameters
    ----------
    source : str or source object
        See :func:`open_source`.
    fps : float, optional
        Rate of indexed sources (default: the host's announced rate, else the video's own,
        else 100 Hz).
    frames, duration : optional
        Stop after this many frames sent or seconds.
    loss : float
        Fraction of packets deliberately not sent (simulated network loss, for tests).
    stop : threading.Event, optional
        Set it to stop (SIGINT/SIGTERM in ``primas node``); a BYE is sent on the way out.
    detect : callable, optional
        ``image -> MarkerImages`` (default :func:`core.detect.detect_markers`).
    log : callable, optional
        Gets one status line per second.
    join_tries : int
        HELLOs (0.2 s apart) before running unsynchronised on the node's own clock.
    resync : float
        Seconds between clock re-synchronisations while streaming (so the estimate
        follows clock drift): a SYNC sent after a frame and its reply awaited for up to
        ``sync_wait`` seconds; a reply later than that is not used (its round trip would
        include the node's own sleep).
    skip_late : bool
        An indexed source more than ``max_behind`` frames behind its schedule skips to the
        current frame (live behaviour); less behind, it catches up by sending at once. It
        also starts at the host's current frame, and a file's frames before it count as
        skipped. False sends every frame from the first, late ones as fast as it can.
    """
    from ..detect.processor import detect_markers

    source = open_source(source) if isinstance(source, (str, os.PathLike)) else source
    detect = detect or detect_markers
    stop = stop or threading.Event()
    if not 0.0 <= loss < 1.0:
        raise InputError(f"loss must be a fraction in [0, 1); got {loss}")
    rng = np.random.default_rng(seed)
    session = int(rng.integers(1, 2**32 - 1))
    stats = NodeStats()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.connect(address)  # only the host's datagrams reach this socket
        clock = join(sock, address, camera, session, tries=join_tries)
        stats.synced = clock.synced
        rate = float(fps or (clock.rate if clock.synced and clock.rate else None)
                     or source.fps or 100.0)
        epoch = clock.epoch if clock.synced else clock_us()
        flags_base = FRAME_HOST_CLOCK if clock.synced else 0
        start, sent_limit = time.monotonic(), frames
        cpu0 = time.process_time()
        next_log = start + 1.0
        next_sync, seq = start + resync, 1000
        # an indexed source starts at the host's current frame (live behaviour), unless
        # every frame is to be sent
        k = max(0, frame_slot(clock.host_now(), epoch, rate)) if (
            source.indexed and skip_late) else 0
        if source.n_frames is not None:  # a file's frames before the host's current one
            stats.skipped = min(k, source.n_frames)
            k = stats.skipped
        last_frame = -1
        while not stop.is_set():
            if sent_limit is not None and stats.sent + stats.dropped >= sent_limit:
                break
            if duration is not None and time.monotonic() - start >= duration:
                break
            if source.indexed:
                if source.n_frames is not None and k >= source.n_frames:
                    break
                due = slot_time(k, epoch, rate)
                wait = (due - clock.host_now()) / 1e6
                if wait > 0:
                    stop.wait(min(wait, 0.5))
                    if wait > 0.5:
                        continue
                late = frame_slot(clock.host_now(), epoch, rate) - k
                allowed = max_behind if source.cheap_skip else max(max_behind, int(rate))
                if late > allowed and skip_late:
                    if source.n_frames is not None:
                        late = min(late, source.n_frames - k)
                    stats.skipped += late
                    k += late
                    continue
                stamp = clock.host_now()
                t0 = time.perf_counter()
                number, data = source.get(k)
                k += 1
            else:
                image = source.read()
                if image is None:
                    break
                stamp = clock.host_now()
                t0 = time.perf_counter()
                number = frame_slot(stamp, epoch, clock.rate or rate) if clock.synced \
                    else last_frame + 1
                if number <= last_frame:
                    stats.skipped += 1
                    continue
                data = image
            last_frame = number
            try:
                if source.images:
                    xy, quality, extra = _markers(data, detect)
                else:
                    xy, quality, extra = np.asarray(data), None, 0
                packet = pack_frame(xy, camera=camera, frame=number, timestamp_us=stamp,
                                    quality=quality, flags=flags_base | extra)
            except PrimasError:
                stats.errors += 1
                continue
            stats.busy_s += time.perf_counter() - t0
            if loss and rng.random() < loss:
                stats.dropped += 1
                continue
            try:
                sock.send(packet)
            except OSError:  # host not there (yet): datagrams are fire-and-forget
                stats.errors += 1
                continue
            stats.sent += 1
            stats.markers += len(xy)
            if clock.synced:
                _take_replies(sock, clock, session)
                if time.monotonic() >= next_sync:
                    seq += 1
                    try:
                        sock.send(pack_control(Control(SYNC, camera, seq, session,
                                                       clock_us())))
                        # wait for the reply (the frame is out; the next is a period
                        # away): one read later its round trip would be a frame period
                        # long and the offset off by half of that
                        _await_reply(sock, clock, session, seq, sync_wait)
                    except OSError:
                        stats.errors += 1
                    finally:
                        sock.settimeout(None)
                    next_sync = time.monotonic() + resync
            if log is not None and time.monotonic() >= next_log:
                log(f"camera={camera} frame={number} {stats.line()}")
                next_log += 1.0
        stats.seconds = time.monotonic() - start
        stats.cpu_s = time.process_time() - cpu0
    finally:
        try:
            sock.send(pack_control(Control(BYE, camera, 0, session, clock_us())))
        except OSError:
            pass
        sock.close()
        source.close()
    return stats
