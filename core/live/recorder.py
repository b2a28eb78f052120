"""Recording a live take: an append-only journal flushed every second, C3D on stop.

A :class:`Recorder` subscribes to the host (:meth:`core.live.host.Host.subscribe`) and
appends every published frame to ``TAKE.primasrec`` beside the target ``TAKE.c3d``.
Frames are buffered in memory and written, flushed and ``fsync``-ed at most ``flush_every``
seconds apart, so a crash (power cut, ``kill -9``) loses at most that last second. On
:meth:`Recorder.close` the journal becomes ``TAKE.c3d`` (via
:func:`core.formats.markers3d.write_markers`) and is removed. Opening a recorder for a take
whose journal is still there — the previous run crashed — first converts that journal
(everything up to its last flush: a torn last record is recognised by its length and CRC and
dropped) and then records the new take under the next free name, ``TAKE-2.c3d``, ...

Journal layout
--------------
A line ``PRIMASREC 1``, a line of JSON (``rate``, ``labels``, ``cameras``, ``metadata``),
then records: ``u32`` payload length, ``u32`` CRC-32 of the payload, and the payload — frame
number ``u32``, timestamp ``u64`` µs, point count ``u32``, then per point ``label i4``
(marker index, -1 unlabelled), ``track i8``, ``xyz 3 f8`` (metres), ``residual f4``,
``ncam u2``, ``mask u2`` (bit i: camera i saw it, first 16 cameras).
"""

from __future__ import annotations

import json
import os
import struct
import threading
import time
import zlib
from pathlib import Path

import numpy as np

from ..errors import FileFormatError, InputError
from ..formats.files import read_bytes
from ..formats.markers3d import write_markers
from ..take import Take
from ..track.takes import unlabelled_names

__all__ = ["Recorder", "journal_path", "read_journal", "journal_to_take", "recover"]

_MAGIC = b"PRIMASREC 1\n"
_RECORD = struct.Struct("<II")
_FRAME = struct.Struct("<IQI")
_POINT = np.dtype([("label", "<i4"), ("track", "<i8"), ("xyz", "<f8", (3,)),
                   ("residual", "<f4"), ("ncam", "<u2"), ("mask", "<u2")])


def _target(path) -> Path:
    p = Path(path)
    return p if p.suffix.lower() == ".c3d" else p.with_name(p.name + ".c3d")


def journal_path(path) -> Path:
    """The journal of take ``path`` (``walk.c3d`` or ``walk`` → ``walk.primasrec``)."""
    return _target(path).with_suffix(".primasrec")


def read_journal(path):
    """Header dict and the list of ``(frame, timestamp_us, points)`` records of a journal,
    up to the last complete record.

    Raises
    ------
    InputError
        The file does not exist or cannot be read (see :mod:`core.formats.files`).
    FileFormatError
        It does not start with the journal's first line, or its header (line 2) is cut
        short or not a JSON object.
    """
    raw = read_bytes(path, "journal file")
    if not raw.startswith(_MAGIC):
        raise FileFormatError(f"{path}, line 1: not a PRIMAS recording journal (it must start "
                              f"with {_MAGIC!r}); give a .primasrec file written by a Recorder")
    end = raw.find(b"\n", len(_MAGIC))
    if end < 0:
        raise FileFormatError(f"{path} ends inside its header; nothing was recorded")
    try:
        header = json.loads(raw[len(_MAGIC):end])
    except ValueError as exc:
        raise FileFormatError(f"{path}, line 2: corrupt header ({exc})") from None
    if not isinstance(header, dict):
        raise FileFormatError(f"{path}, line 2: corrupt header (not a JSON object)")
    pos, records = end + 1, []
    while pos + _RECORD.size <= len(raw):
        length, crc = _RECORD.unpack_from(raw, pos)
        payload = raw[pos + _RECORD.size:pos + _RECORD.size + length]
        if len(payload) < length or zlib.crc32(payload) != crc or length < _FRAME.size:
            break  # torn tail after a crash
        frame, stamp, n = _FRAME.unpack_from(payload)
        if _FRAME.size + n * _POINT.itemsize != length:
            break
        records.append((frame, stamp, np.frombuffer(payload, _POINT, n, _FRAME.size)))
        pos += _RECORD.size + length
    return header, records


def journal_to_take(header: dict, records) -> Take:
    """The :class:`~core.take.Take` of a journal, holding every recorded point: one column
    per marker-set label, then one per unlabelled trajectory (``*1``, ``*2`` …, numbered by
    their first frame, :func:`core.track.takes.unlabelled_names`): a track id's unlabelled
    points, or one point that has no track id; NaN where not seen."""
    names = list(header.get("labels", []))
    rate = float(header["rate"])
    if not records:
        return Take(xyz=np.zeros((0, len(names), 3)), labels=names, rate=rate,
                    metadata=dict(header.get("metadata", {})))
    frames = np.array([r[0] for r in records], np.int64)
    first = int(frames.min())
    order = np.argsort(frames, kind="stable")
    keys: dict = {}  # unlabelled trajectory key (track id, or a lone point) → column
    columns = []
    for i in order:
        pts = records[i][2]
        loose = pts["label"] < 0
        col = pts["label"].astype(np.int64)
        for j in np.flatnonzero(loose):
            t = int(pts["track"][j])
            key = ("track", t) if t >= 0 else ("point", int(i), int(j))
            if key not in keys:
                keys[key] = len(names) + len(keys)
            col[j] = keys[key]
        columns.append((i, col))
    labels = names + unlabelled_names(len(keys))
    F, K = int(frames.max()) - first + 1, len(labels)
    xyz = np.full((F, K, 3), np.nan)
    residual = np.full((F, K), np.nan)
    ncam = np.zeros((F, K), np.int64)
    mask = np.zeros((F, K), np.uint8)
    for i, col in columns:
        frame, _, pts = records[i]
        f = frame - first
        on = (col >= 0) & (col < K)
        xyz[f, col[on]] = pts["xyz"][on]
        residual[f, col[on]] = pts["residual"][on]
        ncam[f, col[on]] = pts["ncam"][on]
        mask[f, col[on]] = (pts["mask"][on] & 0x7F).astype(np.uint8)
    metadata = dict(header.get("metadata", {}))
    metadata.setdefault("cameras", header.get("cameras", []))
    return Take(xyz=xyz, labels=labels, rate=rate, first_frame=first + 1, residual=residual,
                cameras=ncam, camera_mask=mask, metadata=metadata)


def recover(path) -> Path | None:
    """Convert a left-over journal of take ``path`` to its C3D; returns the C3D path, or
    None when there is no journal or it holds no frame or no marker (then it is just
    removed)."""
    journal = journal_path(path)
    if not journal.exists():
        return None
    header, records = read_journal(journal)
    target = _target(path)
    take = journal_to_take(header, records)
    written = take.n_frames > 0 and take.n_markers > 0  # a C3D needs both
    if written:
        write_markers(target, take)
    journal.unlink()
    return target if written else None


def _next_free(target: Path) -> Path:
    for i in range(2, 10_000):
        candidate = target.with_name(f"{target.stem}-{i}{target.suffix}")
        if not candidate.exists() and not journal_path(candidate).exists():
            return candidate
    raise InputError(f"no free take name next to {target}; move old takes away")


class Recorder:
    """Append published frames to a journal; write the C3D on :meth:`close`.

    Parameters
    ----------
    path : str or Path
        The take (``walk`` or ``walk.c3d``).
    rate : float
    labels : sequence of str
        The marker set's labels (column order of the C3D).
    cameras : sequence of str
        Camera names (metadata).
    flush_every : float
        Seconds between flushes to disk.

    Attributes
    ----------
    path : Path
        The C3D written on close (the next free name if a crashed take was recovered).
    recovered : Path or None
        The C3D recovered from a previous run's journal.
    """

    def __init__(self, path, *, rate: float, labels=(), cameras=(), metadata=None,
                 flush_every: float = 1.0, clock=time.monotonic):
        target = _target(path)
        target.parent.mkdir(parents=True, exist_ok=True)
        self.recovered = recover(target)
        self.path = _next_free(target) if self.recovered is not None else target
        self.journal = journal_path(self.path)
        self.flush_every, self.clock = float(flush_every), clock
        self._buffer: list[bytes] = []
        self._lock = threading.Lock()
        self._last_flush = clock()
        self.frames = 0
        header = dict(rate=float(rate), labels=list(labels), cameras=list(cameras),
                      metadata=dict(metadata or {}))
        self._file = open(self.journal, "xb")  # noqa: SIM115 - kept open while recording
        self._file.write(_MAGIC + json.dumps(header).encode() + b"\n")
        self._sync()

    def _sync(self) -> None:
        self._file.flush()
        os.fsync(self._file.fileno())
        self._last_flush = self.clock()

    def __call__(self, frame) -> None:
        """Append one :class:`~core.live.host.LiveFrame` (the host's subscriber call)."""
        n = len(frame.xyz)
        pts = np.zeros(n, _POINT)
        ids = frame.track_ids if frame.trajectory_ids is None else frame.trajectory_ids
        pts["label"], pts["track"], pts["xyz"] = frame.labels, ids, frame.xyz
        pts["residual"] = frame.residual
        cams = np.asarray(frame.cameras, bool).reshape(n, -1)
        pts["ncam"] = cams.sum(axis=1)
        bits = (1 << np.arange(min(cams.shape[1], 16))).astype(np.uint16)
        pts["mask"] = (cams[:, :16] * bits).sum(axis=1) if n else 0
        payload = _FRAME.pack(frame.frame, frame.timestamp_us, n) + pts.tobytes()
        with self._lock:
            if self._file is None:
                return
            self._buffer.append(_RECORD.pack(len(payload), zlib.crc32(payload)) + payload)
            self.frames += 1
            if self.clock() - self._last_flush >= self.flush_every:
                self.flush()

    def flush(self) -> None:
        """Write the buffered frames and ``fsync`` (also done every ``flush_every`` s)."""
        if self._file is None:
            return
        if self._buffer:
            self._file.write(b"".join(self._buffer))
            self._buffer = []
        self._sync()

    def close(self) -> Path | None:
        """Flush, convert the journal to the C3D, remove the journal; returns the C3D (None
        when no frame was recorded)."""
        with self._lock:
            if self._file is not None:
                self.flush()
                self._file.close()
                self._file = None
        return recover(self.path)
