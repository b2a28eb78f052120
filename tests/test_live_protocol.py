"""Live packet layer: control messages, clock sync, sequences, OSC, the recording journal."""

from __future__ import annotations

import struct
from dataclasses import replace

import numpy as np
import pytest

from core.errors import ProtocolError
from core.formats.markers3d import read_markers
from core.live import osc
from core.live.host import LiveFrame
from core.live.packing import pack_frame
from core.live.protocol import (
    BYE,
    CONTROL_SIZE,
    HELLO,
    SYNC,
    SYNC_REPLY,
    WELCOME,
    ClockSync,
    Control,
    Sequence,
    decode_packet,
    frame_slot,
    pack_control,
    slot_time,
    unpack_control,
)
from core.live.recorder import Recorder, journal_path, read_journal, recover


@pytest.mark.parametrize("kind", [HELLO, WELCOME, SYNC, SYNC_REPLY, BYE])
def test_control_round_trip(kind):
    msg = Control(kind, camera=5, seq=77, session=2**32 - 2, t_node=123456789012,
                  t_host=2**63, epoch=42, rate=100.0)
    raw = pack_control(msg)
    assert len(raw) == CONTROL_SIZE
    assert unpack_control(raw) == msg
    assert decode_packet(raw) == ("control", msg)


def test_every_corrupted_byte_of_a_control_message_is_caught():
    raw = bytearray(pack_control(Control(SYNC, 1, 2, 3, 4)))
    for i in range(len(raw)):
        bad = bytearray(raw)
        bad[i] ^= 0x5A
        with pytest.raises(ProtocolError):
            unpack_control(bytes(bad))


def test_control_validation_names_the_problem():
    raw = pack_control(Control(HELLO, 0, 1, 1, 1))
    with pytest.raises(ProtocolError, match="48"):
        unpack_control(raw[:-1])
    with pytest.raises(ProtocolError, match="version 9"):  # right CRC, wrong version
        body = bytearray(raw)
        body[2] = 9
        body[-4:] = b"\0\0\0\0"
        import zlib
        body[-4:] = struct.pack("<I", zlib.crc32(bytes(body)))
        unpack_control(bytes(body))
    with pytest.raises(ProtocolError, match="rate"):
        pack_control(Control(WELCOME, rate=float("nan")))
    with pytest.raises(ProtocolError, match="kind"):
        pack_control(Control(99))
    with pytest.raises(ProtocolError, match="neither"):
        decode_packet(b"XX" + raw[2:])


def test_nan_rate_with_a_valid_checksum_is_rejected():
    import zlib
    body = bytearray(pack_control(Control(WELCOME, rate=10.0)))
    body[40:44] = struct.pack("<f", float("nan"))
    body[-4:] = b"\0\0\0\0"
    body[-4:] = struct.pack("<I", zlib.crc32(bytes(body)))
    with pytest.raises(ProtocolError, match="rate"):
        unpack_control(bytes(body))


def test_frames_decode_through_the_same_entry():
    xy = np.array([[1.5, 2.25], [100.0, 50.0]])
    kind, (header, out, quality) = decode_packet(pack_frame(xy, camera=3, frame=9,
                                                             timestamp_us=11))
    assert kind == "frame" and header.camera == 3 and header.frame == 9 and quality is None
    np.testing.assert_allclose(out, xy)


def test_clock_sync_estimates_the_offset_within_half_the_round_trip():
    offset = 5_000_000_123
    sync = ClockSync(window=4)
    rng = np.random.default_rng(3)
    rtts = []
    for t in range(10):
        t_node = 1_000_000 * t
        up, down = rng.integers(50, 2000, 2)  # asymmetric one-way delays, µs
        reply = Control(SYNC_REPLY, t_node=t_node, t_host=t_node + up + offset,
                        epoch=7, rate=100.0)
        sync.add(reply, t_node + up + down)
        rtts.append(up + down)
        assert abs(sync.offset - offset) <= sync.rtt / 2 + 1
        assert sync.rtt == min(rtts[-4:])  # the best of the last four
    assert sync.epoch == 7 and sync.rate == 100.0
    drifted = ClockSync(window=2)  # the host clock runs 1 ms ahead later: followed
    for t, extra in ((0, 0), (1, 0), (2, 1000), (3, 1000)):
        drifted.add(Control(SYNC_REPLY, t_node=t * 10**6, t_host=t * 10**6 + 100 + extra),
                    t * 10**6 + 200)
    assert drifted.offset == 1000
    with pytest.raises(ProtocolError, match="arrival"):
        sync.add(Control(SYNC_REPLY, t_node=10), 5)


def test_frame_slots_invert_slot_times():
    epoch, rate = 1_000_000, 120.0
    for k in (0, 1, 59, 12345):
        assert frame_slot(slot_time(k, epoch, rate), epoch, rate) == k
        assert frame_slot(slot_time(k, epoch, rate) + 4000, epoch, rate) == k  # < half a frame
    assert frame_slot(0, epoch, rate) == 0  # before the epoch


def test_sequence_classifies_gaps_repeats_and_restarts():
    seq = Sequence(restart_after=50)
    kinds = [seq.observe(f) for f in (10, 11, 14, 13, 14, 15, 2)]
    assert kinds == ["first", "next", "gap", "old", "old", "next", "old"]
    assert seq.lost == 2 and seq.old == 3
    assert seq.observe(900) == "gap" and seq.observe(3) == "restart" and seq.restarts == 1
    assert not seq.new_session(1) and seq.new_session(2) and seq.restarts == 2
    assert seq.observe(0) == "first"


def test_osc_message_matches_the_specification_example():
    # OSC 1.0 specification: "/oscillator/4/frequency" with the float 440.0
    expected = bytes.fromhex("2f6f7363696c6c61746f722f342f6672657175656e637900"
                             "2c6600004 3dc0000".replace(" ", ""))
    assert osc.message("/oscillator/4/frequency", 440.0) == expected
    assert osc.parse(expected) == ("/oscillator/4/frequency", [440.0])


def test_osc_bundle_round_trip_and_errors():
    inner = osc.bundle([osc.message("/a", 1, types="i")], timetag=5)
    data = osc.bundle([osc.message("/b", 1.5, "hi", 2**40, types="fsh"), inner],
                      timetag=osc.ntp_timetag(0.5))
    tag, timetag, elements = osc.parse(data)
    assert tag == "#bundle" and timetag == (2_208_988_800 << 32) | 2**31
    assert elements[0] == ("/b", [1.5, "hi", 2**40])
    assert elements[1] == ("#bundle", 5, [("/a", [1])])
    assert len(data) % 4 == 0
    with pytest.raises(ProtocolError):
        osc.parse(data[:-3])
    with pytest.raises(ProtocolError, match="start with '/'"):
        osc.message("a")


def test_frame_bundle_carries_labelled_markers_and_tracked_points():
    xyz = np.array([[0.1, 0.2, 0.3], [1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    data = osc.frame_bundle(12, 3456, xyz, [1, -1, -1], [7, 8, -1], ("LASI", "RASI"))
    _, _, elements = osc.parse(data)
    assert elements[0] == ("/primas/frame", [12, 3456, 3])
    assert elements[1][0] == "/primas/marker/RASI"
    np.testing.assert_allclose(elements[1][1], xyz[0], rtol=1e-7)
    assert elements[2][0] == "/primas/point" and elements[2][1][0] == 8
    assert len(elements) == 3  # the untracked point is not sent


def _frame(f, xyz, labels, tracks, names):
    n = len(xyz)
    cams = np.zeros((n, 6), bool)
    cams[:, :3] = True
    return LiveFrame(f, 1000 * f, 1000 * f + 5, 5, np.asarray(xyz, float), np.full(n, 0.1),
                     cams, np.asarray(tracks), np.asarray(labels), names, np.ones(6, bool),
                     np.full(6, n))


def test_recorder_writes_c3d_on_close(tmp_path):
    names = ("A", "B")
    clock = iter(np.arange(0.0, 100.0, 0.3)).__next__
    rec = Recorder(tmp_path / "take", rate=100.0, labels=names, cameras=[f"c{i}" for i in
                                                                          range(6)], clock=clock)
    rng = np.random.default_rng(0)
    truth = rng.uniform(-1, 1, (20, 3, 3))
    for f in range(20):
        rec(_frame(f + 50, truth[f], [0, 1, -1], [3, 4, 9], names))
    path = rec.close()
    assert path == tmp_path / "take.c3d" and not journal_path(path).exists()
    take = read_markers(path)
    assert take.labels == ["A", "B", "*1"] and take.first_frame == 51 and take.n_frames == 20
    np.testing.assert_allclose(take.xyz, truth, atol=1e-4)  # C3D stores float mm
    assert (take.cameras == 3).all()


def test_the_recording_keeps_every_point(tmp_path):
    """Points on tentative tracks (``trajectory_ids``) and points without any track id are
    trajectories of their own, ``*1``, ``*2`` … in the order of their first frame."""
    rec = Recorder(tmp_path / "take", rate=100.0, labels=("A",), clock=lambda: 0.0)
    for f in range(4):
        xyz = [[0.0, 0.0, 1.0], [f * 0.01, 1.0, 1.0], [2.0, 2.0, f * 0.1]]
        live = _frame(f, xyz, [0, -1, -1], [1, -1, -1], ("A",))
        rec(replace(live, trajectory_ids=np.array([1, 7, -1])))  # 7: tentative, then none
    take = read_markers(rec.close())
    assert take.labels == ["A", "*1", "*2", "*3", "*4", "*5"]
    assert take.valid().sum() == 12
    assert take.valid()[:, 1].all()  # track 7, all four frames
    np.testing.assert_allclose(take.xyz[:, 1, 0], [0.0, 0.01, 0.02, 0.03], atol=1e-4)
    assert (take.valid()[:, 2:].sum(axis=0) == 1).all()  # the lone points, one each


def test_crashed_recording_is_recovered_up_to_the_last_flush(tmp_path):
    names = ("A",)
    t = [0.0]
    rec = Recorder(tmp_path / "walk.c3d", rate=50.0, labels=names, clock=lambda: t[0])
    for f in range(30):
        t[0] = f * 0.1  # 10 frames per second: flushes after frames 10 and 20
        rec(_frame(f, [[f * 0.01, 0.0, 1.0]], [0], [0], names))
    journal = journal_path(tmp_path / "walk.c3d")
    _, flushed = read_journal(journal)
    assert len(flushed) == 21  # frames 0..20; 21..29 only in memory when "killed"
    with open(journal, "ab") as f:  # a torn record from the moment of the crash
        f.write(b"\x40\x00\x00\x00garbage")
    rec._file.close()  # the process dies: no close(), no C3D
    rec._file = None
    again = Recorder(tmp_path / "walk.c3d", rate=50.0, labels=names)
    assert again.recovered == tmp_path / "walk.c3d" and again.path == tmp_path / "walk-2.c3d"
    take = read_markers(tmp_path / "walk.c3d")
    assert take.n_frames == 21 and take.rate == 50.0
    np.testing.assert_allclose(take.xyz[:, 0, 0], np.arange(21) * 0.01, atol=1e-5)
    again.close()
    assert recover(tmp_path / "walk-2.c3d") is None
