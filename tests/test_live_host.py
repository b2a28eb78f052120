"""Live host: grouping with deadlines, validation, reconstruction against the truth, and
the real ``primas host`` / ``primas node`` processes over UDP on 127.0.0.1."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

from core.errors import InputError
from core.formats.markers3d import read_markers
from core.live import osc
from core.live.host import Host, bind_udp
from core.live.node import read_replay
from core.live.packing import FRAME_HOST_CLOCK, pack_frame
from core.live.protocol import HELLO, WELCOME, Control, clock_us, pack_control, unpack_control
from core.live.recorder import read_journal
from core.session.live import LiveCapture
from core.synth.live import live_scene

ROOT = Path(__file__).resolve().parents[1]
PRIMAS = [sys.executable, "-m", "core.cli"]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return live_scene(tmp_path_factory.mktemp("live"), 800, seed=2)


@pytest.fixture(scope="module")
def replays(scene):
    return [read_replay(p)[1] for p in scene.replays]


class Clock:
    def __init__(self):
        self.t = 10_000_000

    def __call__(self):
        return self.t


def _packet(replays, c, f, stamp):
    return pack_frame(replays[c][f], camera=c, frame=f, timestamp_us=stamp,
                      flags=FRAME_HOST_CLOCK)


def _host(scene, **options):
    from core.formats.calibration_toml import load_calibration
    from core.rig.markerset import load_markerset

    clock = Clock()
    options.setdefault("lead", 0.0)
    host = Host(load_calibration(scene.calibration), markerset=load_markerset(scene.markerset),
                rate=scene.rate, clock=clock, **options)
    got = []
    host.subscribe(got.append)
    for c in range(6):  # the nodes join, as real ones do before they send
        host.handle(pack_control(Control(HELLO, c, 1, 100 + c, clock.t)))
    return host, clock, got


def test_complete_frames_are_published_at_once_and_match_the_truth(scene, replays):
    host, clock, got = _host(scene, deadline=0.01)
    for f in range(120):
        stamp = clock.t
        for c in range(6):
            clock.t += 30
            host.handle(_packet(replays, c, f, stamp))
        assert len(got) == f + 1 and got[-1].frame == f  # published with the last camera
        clock.t += 10_000
    s = host.stats
    assert (s.received, s.malformed, s.frames, s.lost) == (726, 0, 120, 0)
    assert s.incomplete == 0 and s.late == 0 and s.control == 6
    last = got[-1]
    assert last.complete and last.latency_us == 180
    truth = scene.truth[119]
    seen = np.isfinite(truth[:, 0])
    d = np.linalg.norm(last.xyz[:, None] - truth[None, seen], axis=2).min(axis=1)
    assert len(last.xyz) == seen.sum() and d.max() < 0.003  # 0.05 px noise, metres
    labelled = last.labelled()
    ok = np.isfinite(labelled[:, 0])
    assert ok.sum() >= 20  # the labeller names most markers after 120 frames
    err = np.linalg.norm(labelled[ok] - truth[ok], axis=1)
    assert err.max() < 0.003  # every given label is the right marker


def test_a_missing_camera_never_stalls_the_others(scene, replays):
    host, clock, got = _host(scene, deadline=0.004, camera_timeout=0.05)
    for f in range(40):
        stamp = clock.t
        cameras = range(6) if f < 10 else range(5)  # camera 5 dies at frame 10
        if f % 7 == 3:
            cameras = [c for c in cameras if c != 2]  # a dropped packet now and then
        for c in cameras:
            host.handle(_packet(replays, c, f, stamp))
        clock.t += 2_000
        host.poll()
        clock.t += 3_000  # past the 4 ms deadline
        host.poll()
        clock.t += 5_000
    assert [g.frame for g in got] == list(range(40))
    for g in got[10:]:
        assert not g.complete and not g.present[5]
    # while camera 5 is still "live" frames wait for the deadline; once it has been silent
    # for 50 ms they go out as soon as the others are in
    waited = [g.latency_us for g in got[10:14]]
    assert min(waited) >= 4_000
    quick = [g.latency_us for g in got[20:] if g.present[2]]
    assert max(quick) == 0
    dropped = [g for g in got if not g.present[2]]
    assert dropped and all(g.latency_us >= 4_000 for g in dropped)
    assert all(len(g.xyz) >= 30 for g in got)  # five or four cameras still reconstruct
    # frame 3 (no camera 2) and frames 10-39 (no camera 5)
    assert host.stats.incomplete == 31 and host.stats.frames == 40
    assert host.summary()["incomplete_p99_ms"] >= 4.0


def test_late_and_out_of_order_packets(scene, replays):
    host, clock, got = _host(scene, deadline=0.004)
    for c in range(6):
        host.handle(_packet(replays, c, 0, clock.t))
    for c in range(5):  # frame 1 waits for camera 5 ...
        host.handle(_packet(replays, c, 1, clock.t))
    for c in range(6):  # ... until frame 2 is complete: frame 1 goes out first
        host.handle(_packet(replays, c, 2, clock.t))
    assert [g.frame for g in got] == [0, 1, 2] and not got[1].complete
    host.handle(_packet(replays, 5, 1, clock.t))  # too late
    host.handle(_packet(replays, 0, 5, clock.t))
    host.handle(_packet(replays, 0, 5, clock.t))  # duplicate
    assert host.stats.late == 1 and host.stats.duplicate == 1
    clock.t += 5_000
    host.poll()
    assert got[-1].frame == 5 and host.stats.lost == 2  # frames 3 and 4 never came


def _malformed(replays, rng):
    good = _packet(replays, 0, 3, 1)
    yield rng.bytes(int(rng.integers(0, 200)))                       # random bytes
    yield good[: int(rng.integers(0, len(good)))]                    # truncated
    bad = bytearray(good)
    bad[2] = 2                                                       # wrong version
    yield bytes(bad)
    bad = bytearray(good)
    bad[6:8] = (60000).to_bytes(2, "little")                         # huge count
    yield bytes(bad)
    yield good[:-1] + bytes([good[-1] ^ 1])                          # bit flip (CRC)
    yield pack_frame(replays[0][3], camera=17, frame=3, timestamp_us=1)   # camera 17 of 6
    yield pack_frame([[5000.0, 10.0]], camera=0, frame=3, timestamp_us=1)  # outside 1280 px
    body = bytearray(pack_control(Control(WELCOME, rate=1.0)))
    body[40:44] = np.float32(np.nan).tobytes()                       # NaN rate, valid CRC
    body[-4:] = b"\0\0\0\0"
    body[-4:] = zlib.crc32(bytes(body)).to_bytes(4, "little")
    yield bytes(body)
    yield pack_control(Control(WELCOME, rate=1.0))                   # a host's message


def test_every_malformed_packet_is_counted_and_dropped(scene, replays):
    host, clock, got = _host(scene)
    rng = np.random.default_rng(0)
    n = 6  # the HELLOs
    for _ in range(30):
        for data in _malformed(replays, rng):
            assert host.handle(data) is None
            n += 1
    assert host.stats.malformed == n - 6 and host.stats.received == n
    assert host.stats.frames == 0 and not got
    reasons = host.summary()["reasons"]
    assert any("camera index" in r for r in reasons)
    assert any("outside" in r for r in reasons)
    assert len(reasons) <= 32
    # a frame far ahead of the stream cannot move the host's window
    for c in range(6):
        host.handle(_packet(replays, c, 0, clock.t))
    host.handle(pack_frame(replays[0][1], camera=0, frame=4_000_000, timestamp_us=1))
    assert host.stats.malformed == n - 6 + 1


def test_hello_gets_the_clock_and_epoch(scene):
    host, clock, _ = _host(scene, lead=0.5)
    host.epoch_us = None
    reply = unpack_control(host.handle(pack_control(Control(HELLO, 2, 1, 99, 12345))))
    assert reply.kind == WELCOME and reply.t_node == 12345 and reply.t_host == clock.t
    assert reply.epoch == clock.t + 500_000 and reply.rate == scene.rate
    assert host.camera_stats[2].restarts == 1  # session 102 of _host, now 99
    host.handle(pack_control(Control(HELLO, 2, 2, 99, 12346)))  # a retried HELLO
    assert host.camera_stats[2].restarts == 1
    host.handle(pack_control(Control(HELLO, 2, 1, 7, 12345)))  # a restarted node
    assert host.camera_stats[2].restarts == 2


def _free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _spawn(args):
    return subprocess.Popen(PRIMAS + args, cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _node(scene, c, port, *extra):
    return _spawn(["node", "--source", f"replay:{scene.replays[c]}", "--camera", str(c),
                   "--to", f"127.0.0.1:{port}", "--quiet", *extra])


def test_host_and_nodes_as_processes(scene, tmp_path):
    port, osc_port = _free_port(), _free_port()
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", osc_port))
    listener.settimeout(0.05)
    take = tmp_path / "take"
    host = _spawn(["host", "--calibration", str(scene.calibration), "--listen",
                   f"127.0.0.1:{port}", "--markerset", str(scene.markerset), "--osc",
                   f"127.0.0.1:{osc_port}", "--record", str(take), "--duration", "25",
                   "--lead", "2.5", "--quiet"])
    nodes = []
    bundles = []
    try:
        time.sleep(0.5)
        nodes = [_node(scene, c, port) for c in range(6)]
        # the replay's 800 frames take 8 s after the lead; restart camera 4 early on
        end = time.monotonic() + 20
        killed = restarted = False
        while time.monotonic() < end and any(n.poll() is None for n in nodes):
            try:
                bundles.append(listener.recvfrom(65535)[0])
            except TimeoutError:
                pass
            if not killed and len(bundles) > 100:
                nodes[4].send_signal(signal.SIGKILL)
                nodes[4].wait(5)
                killed = True
                nodes[4] = _node(scene, 4, port)
                restarted = True
        for n in nodes:
            n.wait(10)
        host.send_signal(signal.SIGTERM)  # stops cleanly before its duration
        out, err = host.communicate(timeout=20)
    finally:
        for p in [host, *nodes]:
            if p.poll() is None:
                p.kill()
        listener.close()
    assert host.returncode == 0, err
    last = out.strip().splitlines()[-1]
    fields = dict(item.split("=") for item in last.split())
    assert list(fields) == ["received", "malformed", "frames", "incomplete", "lost"]
    assert int(fields["malformed"]) == 0 and int(fields["frames"]) > 200
    assert killed and restarted and "restarts=1" in out.split("camera 4")[1].splitlines()[0]
    parsed = [osc.parse(b) for b in bundles]
    assert all(p[0] == "#bundle" and p[2][0][0] == "/primas/frame" for p in parsed)
    markers = [e for p in parsed for e in p[2] if e[0].startswith("/primas/marker/")]
    assert markers
    # the recording holds the published frames, labelled positions near the truth
    recorded = read_markers(take.with_suffix(".c3d"))
    assert recorded.n_frames > 200
    frames = recorded.frame_numbers() - 1
    inside = frames < len(scene.truth)
    checked = 0
    for name in recorded.labels:
        if name in scene.names:
            k = scene.names.index(name)
            xyz = recorded.xyz[inside, recorded.labels.index(name)]
            ok = np.isfinite(xyz[:, 0])
            if ok.sum() < 10:
                continue
            err = np.linalg.norm(xyz[ok] - scene.truth[frames[inside][ok], k], axis=1)
            assert np.percentile(err, 99) < 0.01, name
            checked += 1
    assert checked >= 20
    # camera 4 was gone for a while after the kill, then contributed again
    seen4 = (recorded.camera_mask & (1 << 4)).any(axis=1)
    gone = np.convolve(~seen4, np.ones(20), "valid") == 20  # 20 frames in a row without it
    assert gone.any() and seen4[np.argmax(gone) + 20:].any()


def test_crashed_host_recording_is_recovered_by_the_same_command(scene, tmp_path):
    port = _free_port()
    take = tmp_path / "crash"
    command = ["host", "--calibration", str(scene.calibration), "--listen",
               f"127.0.0.1:{port}", "--record", str(take), "--lead", "0.5", "--quiet"]
    host = _spawn(command + ["--duration", "20"])
    node = None
    try:
        time.sleep(0.5)
        node = _node(scene, 0, port)
        node2 = _node(scene, 1, port)
        journal = take.with_suffix(".primasrec")
        end = time.monotonic() + 40
        while time.monotonic() < end:  # until more than a second's frames are flushed
            time.sleep(0.2)
            if journal.exists() and len(read_journal(journal)[1]) > 120:
                break
        host.send_signal(signal.SIGKILL)
        host.wait(5)
        node.kill()
        node2.kill()
    finally:
        for p in (host, node):
            if p is not None and p.poll() is None:
                p.kill()
    assert take.with_suffix(".primasrec").exists() and not take.with_suffix(".c3d").exists()
    again = _spawn(command + ["--duration", "0.5"])
    out, err = again.communicate(timeout=30)
    assert again.returncode == 0, err
    assert "recovered" in err
    recovered = read_markers(take.with_suffix(".c3d"))
    assert recovered.n_frames >= 100 and not take.with_suffix(".primasrec").exists()


def test_an_overloaded_host_sheds_stale_frames(scene, replays):
    host, clock, got = _host(scene, deadline=0.004, max_lag=0.1)
    for f in range(10):  # a backlog: frames captured 0.3 s before the host gets to them
        for c in range(6):
            host.handle(_packet(replays, c, f, clock.t - 300_000))
    for f in range(10, 14):
        for c in range(6):
            host.handle(_packet(replays, c, f, clock.t))
    assert [g.frame for g in got] == [10, 11, 12, 13]
    assert host.stats.shed == 10 and host.stats.lost == 10 and host.stats.frames == 4


def test_live_capture_builds_the_host_from_files_publishes_and_records(scene, replays,
                                                                       tmp_path):
    """What ``primas host`` and the Capture panel serve: the host from the session's files,
    its socket, an OSC publisher and one recording at a time; closing frees everything."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(2.0)
    capture = LiveCapture(scene.calibration, listen="127.0.0.1:0", markerset=scene.markerset,
                          figure="builtin", osc="%s:%d" % sink.getsockname(),
                          rate=scene.rate, lead=0.0)
    try:
        assert capture.listen == ("127.0.0.1", 0) and capture.address[1] > 0
        assert capture.host.n_cameras == 6 and capture.host.rate == scene.rate
        assert set(scene.names) <= set(capture.host.names)
        assert capture.receive_buffer > 0
        recorder = capture.start_recording(tmp_path / "take", metadata={"source": "test"})
        published = []
        capture.host.subscribe(published.append)
        with pytest.raises(InputError, match="already recording"):
            capture.start_recording(tmp_path / "other")
        for c in range(6):
            capture.host.handle(pack_control(Control(HELLO, c, 1, 100 + c, clock_us())))
        for f in range(20):
            stamp = clock_us()
            for c in range(6):
                capture.host.handle(_packet(replays, c, f, stamp))
        assert recorder.frames == 20 and capture.host.stats.frames == 20
        assert osc.parse(sink.recv(65535))[0] == "#bundle"
    finally:
        path = capture.close()
        sink.close()
    assert capture.sock.fileno() == -1 and capture.recorder is None
    assert capture.stop_recording() is None
    take = read_markers(path)
    assert path.name == "take.c3d" and take.n_frames == 20
    assert set(scene.names) <= set(take.labels)
    # every published point is in the take, also those of the tracks' first, tentative
    # frames (before: dropped as track -1), the unlabelled ones as *1, *2, ...
    assert take.valid().sum() == sum(len(p.xyz) for p in published)
    assert all(lab in scene.names or lab.startswith("*") for lab in take.labels)


def test_live_capture_reports_bad_files_and_addresses_and_leaves_nothing_open(scene):
    with pytest.raises(InputError, match="does not exist"):
        LiveCapture(scene.calibration, listen="127.0.0.1:0", figure="no_such_figure.toml")
    port = _free_port()
    with pytest.raises(InputError, match="HOST:PORT") as failed:
        LiveCapture(scene.calibration, listen=f"127.0.0.1:{port}", osc="nowhere")
    assert failed.value is not None  # the half-built capture lives on in the traceback ...
    bind_udp("127.0.0.1", port).close()  # ... but its socket was closed: the port is free
