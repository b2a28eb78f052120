"""Camera nodes: replay files, a real video file (cv2.VideoWriter → cv2.VideoCapture), an
image folder and a stream-like live source, streamed to a host over 127.0.0.1."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from core.errors import FileFormatError, InputError
from core.live.host import Host, bind_udp
from core.live.node import LiveSource, open_source, read_replay, run_node
from core.live.packing import FRAME_HOST_CLOCK
from core.live.protocol import HELLO, decode_packet
from core.session.live import stream_camera
from core.synth.disks import render_disks
from core.synth.live import write_marker_video, write_replay
from core.synth.rigs import ring_rig

ROOT = Path(__file__).resolve().parents[1]


def _truth(n_frames, n_markers=12, seed=0):
    """Marker centres moving smoothly in a 640 x 480 image, >= 20 px apart."""
    rng = np.random.default_rng(seed)
    grid = np.stack(np.meshgrid(np.arange(4), np.arange(3)), -1).reshape(-1, 2)[:n_markers]
    base = 80 + grid * [150, 140] + rng.uniform(-10, 10, (n_markers, 2))
    t = np.arange(n_frames)[:, None, None]
    return base[None] + 12 * np.sin(0.05 * t + rng.uniform(0, 6, (1, n_markers, 2)))


def test_replay_round_trip_and_errors(tmp_path):
    pts = [np.array([[1.0, 2.0], [3.5, 4.25]]), np.zeros((0, 2)), np.array([[7.0, 8.0]])]
    path = write_replay(tmp_path / "c.csv", [5, 6, 7], pts)
    frames, got = read_replay(path)
    # frames run from 0 so that every camera's replay is aligned on frame numbers
    assert frames.tolist() == list(range(8)) and [len(g) for g in got] == [0] * 5 + [2, 0, 1]
    np.testing.assert_allclose(np.vstack(got), np.vstack(pts))
    bad = tmp_path / "bad.csv"
    bad.write_text("frame,x,y\n0,1,nan\n")
    with pytest.raises(FileFormatError, match="line 2: .*finite"):
        read_replay(bad)
    bad.write_text("x,y\n1,2\n")
    with pytest.raises(FileFormatError, match="line 1: .*header"):
        read_replay(bad)
    with pytest.raises(InputError, match="not a device"):
        open_source(str(tmp_path / "missing.avi"))


class _Capture:
    """A host on a real socket collecting the decoded frame packets it receives."""

    def __init__(self, n_cameras=1):
        self.host = Host(_cameras(n_cameras), rate=100.0, lead=0.1)
        self.packets, self.arrivals = [], []
        inner = self.host.handle

        def handle(data, now_us=None, **options):
            if data[:2] == b"PM":
                self.packets.append(decode_packet(data)[1])
                self.arrivals.append(options.get("arrival_us") or now_us)
            return inner(data, now_us, **options)

        self.host.handle = handle
        self.sock = bind_udp("127.0.0.1", 0)
        self.address = self.sock.getsockname()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.host.serve, args=(self.sock,),
                                       kwargs=dict(stop=self.stop, duration=60))
        self.thread.start()

    def close(self):
        self.stop.set()
        self.thread.join(10)
        self.sock.close()


def _cameras(n):
    from core.camera.model import CameraSet

    rig = ring_rig(max(n, 2), seed=0)
    return CameraSet([c.replace(size=(640, 480)) for c in rig])


def _stream(source, **options):
    capture = _Capture()
    try:
        stats = run_node(source, 0, capture.address, **options)
    finally:
        capture.close()
    stats.host = capture.host
    return stats, capture.packets


def _check_centres(packets, truth, tol=0.05):
    for header, xy, quality in packets:
        want = truth[header.frame]
        d = np.linalg.norm(xy[:, None] - want[None], axis=2)
        assert len(xy) == len(want) and d.min(axis=1).max() < tol
        assert quality is not None and (quality["area"] > 10).all()


def test_node_streams_a_real_video_file(tmp_path):
    truth = _truth(40)
    path = write_marker_video(tmp_path / "cam.avi", truth, fps=100.0)
    capture = cv2.VideoCapture(str(path))  # what the node reads is really a video
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == 40
    capture.release()
    stats, packets = _stream(str(path), fps=400.0, skip_late=False, resync=0.02)
    assert stats.synced and stats.errors == 0
    # HELLO, 4 SYNCs at the start, then re-synchronisation while streaming (~0.1 s)
    assert stats.host.stats.control >= 1 + 4 + 2
    assert stats.sent == 40 and stats.skipped == 0 and len(packets) == 40
    frames = [h.frame for h, _, _ in packets]
    assert frames == sorted(frames) and len(set(frames)) == len(frames)
    assert all(h.flags & FRAME_HOST_CLOCK and h.camera == 0 for h, _, _ in packets)
    _check_centres(packets, truth)


def test_node_streams_an_image_folder(tmp_path):
    truth = _truth(12, seed=1)
    folder = tmp_path / "frames"
    folder.mkdir()
    for f, xy in enumerate(truth):
        cv2.imwrite(str(folder / f"f{f:04d}.png"), render_disks((480, 640), xy, 3.0))
    (folder / "notes.txt").write_text("not an image")
    stats, packets = _stream(str(folder), fps=200.0, skip_late=False)
    assert stats.sent == 12 and stats.skipped == 0 and stats.errors == 0
    _check_centres(packets, truth)
    # live behaviour: from the host's current frame, skipping when behind; every frame
    # is sent or counted as skipped (all of them when joining 60 ms late on a busy machine)
    stats, packets = _stream(str(folder), fps=200.0)
    assert stats.sent + stats.skipped == 12 and stats.errors == 0
    _check_centres(packets, truth)


def test_live_sources_are_numbered_by_the_host_clock(tmp_path):
    truth = _truth(20, seed=2)
    path = write_marker_video(tmp_path / "stream.avi", truth)
    stats, packets = _stream(LiveSource(str(path)))  # read like a device: as fast as it goes
    frames = np.array([h.frame for h, _, _ in packets])
    assert stats.sent == len(packets) >= 1
    assert np.all(np.diff(frames) > 0)  # host-clock slots: increasing, gaps allowed
    assert all(h.flags & FRAME_HOST_CLOCK for h, _, _ in packets)


def test_unanswered_node_runs_on_its_own_clock(tmp_path):
    pts = [np.array([[10.0 + f, 20.0]]) for f in range(5)]
    path = write_replay(tmp_path / "r.csv", np.arange(5), pts)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
        sink.bind(("127.0.0.1", 0))
        sink.settimeout(2.0)
        stats = run_node(f"replay:{path}", 3, sink.getsockname(), fps=500.0, join_tries=1)
        got = []
        sink.settimeout(0.2)
        for _ in range(20):
            try:
                got.append(sink.recv(65535))
            except TimeoutError:
                break
    assert not stats.synced and stats.sent + stats.skipped == 5
    frames = [decode_packet(d) for d in got]
    kinds = [k for k, _ in frames]
    assert kinds[0] == "control" and kinds[-1] == "control"  # HELLO ... BYE
    assert kinds.count("frame") == stats.sent
    data = [c for k, c in frames if k == "frame"]
    assert all(not h.flags & FRAME_HOST_CLOCK and h.camera == 3 for h, _, _ in data)
    for h, xy, _ in data:
        np.testing.assert_allclose(xy, pts[h.frame], atol=1 / 2048)


def test_node_command_reports_a_bad_source(tmp_path):
    result = subprocess.run([sys.executable, "-m", "core.cli", "node", "--source",
                             str(tmp_path / "nope"), "--camera", "0", "--to",
                             "127.0.0.1:9"], cwd=ROOT, capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 1 and "not a device index" in result.stderr


def test_resynchronised_stamps_stay_on_the_host_clock(tmp_path):
    # node and host share this machine's clock, so a stamp must be just before its packet
    # reaches the host; many re-syncs (the join's samples long out of the window) must
    # not shift the stamps (a reply read a frame period late made them half of it early)
    frames = np.arange(120)
    path = write_replay(tmp_path / "cam.csv", frames, [np.array([[10.0 + f % 7, 20.0]])
                                                       for f in frames])
    capture = _Capture()
    try:
        stats = run_node(f"replay:{path}", 0, capture.address, fps=100.0, resync=0.05)
    finally:
        capture.close()
    assert stats.synced and stats.sent == 120
    later = [(a - h.timestamp_us) / 1e3 for (h, _, _), a in
             zip(capture.packets, capture.arrivals, strict=True)][60:]  # after ~12 re-syncs
    assert -0.5 < np.median(later) < 1.5  # ms from the stamp to the socket


def test_stream_camera_detects_with_its_options_and_waits_the_join_timeout(tmp_path):
    """``primas node``'s detector options reach the centre detection, and the join timeout
    in seconds is that many HELLOs 0.2 s apart before the node runs on its own clock."""
    truth = _truth(4, seed=3)
    folder = tmp_path / "frames"
    folder.mkdir()
    for f, xy in enumerate(truth):
        cv2.imwrite(str(folder / f"f{f:04d}.png"), render_disks((480, 640), xy, 3.0))

    def stream(**options):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:  # nobody answers
            sink.bind(("127.0.0.1", 0))
            host, port = sink.getsockname()
            stats = stream_camera(str(folder), 2, f"{host}:{port}", fps=500.0,
                                  skip_late=False, **options)
            got = []
            sink.settimeout(0.2)
            while True:
                try:
                    got.append(decode_packet(sink.recv(65535)))
                except TimeoutError:
                    break
        hellos = [c for k, c in got if k == "control" and c.kind == HELLO]
        return stats, len(hellos), [c for k, c in got if k == "frame"]

    stats, hellos, frames = stream(join_timeout=0.6)
    assert not stats.synced and hellos == 3 and stats.sent == len(frames) == 4
    _check_centres(frames, truth)
    assert all(h.camera == 2 for h, _, _ in frames)
    stats, hellos, frames = stream(join_timeout=0.2, min_area=10_000)  # every blob is smaller
    assert hellos == 1 and stats.sent == len(frames) == 4
    assert all(len(xy) == 0 for _, xy, _ in frames)
