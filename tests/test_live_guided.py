"""Tracker-guided reconstruction of the live host (:mod:`core.live.guided`) against the
unguided :func:`core.reconstruct_frame` and the simulated truth, and the host's receive loop
(draining, kernel drops, late frames processed rather than shed)."""

from __future__ import annotations

import socket
import sys
import threading

import numpy as np
import pytest

from core.errors import InputError
from core.formats.calibration_toml import load_calibration
from core.live.guided import guided_reconstruct
from core.live.host import Host, bind_udp
from core.live.node import read_replay
from core.live.packing import FRAME_HOST_CLOCK, pack_frame
from core.live.protocol import HELLO, Control, pack_control
from core.reconstruct.frame import reconstruct_frame
from core.reconstruct.geometry import prepare_cameras
from core.rig.markerset import load_markerset
from core.synth.live import live_scene
from core.track.tracking import Tracker


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return live_scene(tmp_path_factory.mktemp("guided"), 120, seed=5)


@pytest.fixture(scope="module")
def replays(scene):
    return [read_replay(p)[1] for p in scene.replays]


@pytest.fixture(scope="module")
def prepared(scene):
    return prepare_cameras(load_calibration(scene.calibration))


def _by_rows(points):
    return {tuple(r): x for r, x in zip(points.indices.tolist(), points.xyz, strict=True)}


def test_guided_equals_unguided_where_the_tracker_predicts(scene, replays, prepared):
    tracker = Tracker(rate=scene.rate)
    same = 0
    for f in range(len(replays[0])):
        frame = [r[f] for r in replays]
        full = reconstruct_frame(prepared, frame)
        guided = guided_reconstruct(prepared, frame, tracker.predict()[1])
        tracker.step(guided.xyz)
        a, b = _by_rows(full), _by_rows(guided)
        same += set(a) == set(b)
        for key in set(a) & set(b):  # the same rays through the same refinement, which
            # stops at its tolerance from another start: equal to 10 nm
            assert np.abs(a[key] - b[key]).max() < 1e-8
        truth = scene.truth[f][np.isfinite(scene.truth[f, :, 0])]
        assert len(guided) == len(truth) == 40
        d = np.linalg.norm(guided.xyz[:, None] - truth[None], axis=2).min(axis=1)
        assert d.max() < 2e-3  # every point is a marker, none a ghost
    # where two markers' images in one camera lie within the gate of each other, the
    # unguided greedy choice and the guided one may differ (both within the gate)
    assert same >= 0.97 * len(replays[0])


def test_wrong_missing_or_contested_predictions_fall_back_to_matching(scene, replays, prepared):
    f = 60
    frame = [r[f] for r in replays]
    truth = scene.truth[f][np.isfinite(scene.truth[f, :, 0])]
    full = _by_rows(reconstruct_frame(prepared, frame))
    cases = {
        "none": None,
        "wrong (5 cm off)": truth + [0.05, 0.0, 0.0],
        "half of the markers": truth[::2],
        "each twice (every point contested)": np.repeat(truth, 2, axis=0),
        "NaN rows": np.vstack([truth, np.full((3, 3), np.nan)]),
    }
    for name, predicted in cases.items():
        got = _by_rows(guided_reconstruct(prepared, frame, predicted))
        assert set(got) == set(full), name
        assert max(np.abs(got[k] - full[k]).max() for k in got) < 1e-9, name


def test_guided_input_errors(prepared, replays):
    frame = [r[0] for r in replays]
    with pytest.raises(InputError, match="search_px"):
        guided_reconstruct(prepared, frame, None, search_px=0.0)
    with pytest.raises(InputError, match="unknown matcher"):
        guided_reconstruct(prepared, frame, None, matcher="nope")
    with pytest.raises(InputError, match="min_guided"):
        guided_reconstruct(prepared, frame, None, min_guided=1)
    empty = guided_reconstruct(prepared, [np.zeros((0, 2))] * len(prepared), np.zeros((4, 3)))
    assert len(empty) == 0 and empty.notes


def _packets(replays, frames, stamp):
    return [pack_frame(replays[c][f], camera=c, frame=f, timestamp_us=stamp,
                       flags=FRAME_HOST_CLOCK) for f in frames for c in range(len(replays))]


def _host(scene, clock, **options):
    host = Host(load_calibration(scene.calibration), markerset=load_markerset(scene.markerset),
                rate=scene.rate, clock=clock, lead=0.0, **options)
    for c in range(6):
        host.handle(pack_control(Control(HELLO, c, 1, 100 + c, clock())))
    return host


def test_a_host_that_stalls_between_packets_still_completes_queued_frames(scene, replays):
    # every reading of this clock is 4 ms after the last: a host descheduled between any
    # two packets; the frames' packets are all in the socket, so none may go out incomplete
    t = [10_000_000]

    def clock():
        t[0] += 4_000
        return t[0]

    host = _host(scene, clock, deadline=0.01)
    sock = bind_udp()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as out:
        for p in _packets(replays, range(10), t[0]):
            out.sendto(p, sock.getsockname())
    try:
        host.serve(sock, max_packets=60)
    finally:
        sock.close()
    assert host.stats.frames == 10 and host.stats.incomplete == 0 and host.stats.lost == 0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SO_RXQ_OVFL is Linux's")
def test_datagrams_the_kernel_dropped_are_counted(scene, replays):
    host = _host(scene, lambda: 0, deadline=0.01)
    sock = bind_udp(buffer=4096)  # a few datagrams' worth: most of a burst is dropped
    packets = _packets(replays, range(51), 0)
    host.serve(sock, max_packets=0)  # turns the kernel's drop counter on

    def serve_for(seconds):
        stop = threading.Event()
        timer = threading.Timer(seconds, stop.set)
        timer.start()
        host.serve(sock, stop=stop)
        timer.cancel()

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as out:
        for p in packets[:-6]:
            out.sendto(p, sock.getsockname())
        serve_for(0.3)  # takes what the buffer kept
        for p in packets[-6:]:  # the kernel stamps its count on the next datagrams queued
            out.sendto(p, sock.getsockname())
        serve_for(0.3)
    sock.close()
    drops = host.stats.socket_drops
    assert drops > 0 and host.stats.received - 6 + drops == len(packets)


def test_a_frame_late_by_less_than_max_lag_is_processed_late_not_shed(scene, replays):
    t = [10_000_000]
    host = _host(scene, lambda: t[0], deadline=0.004)  # default max_lag: 2 s
    got = []
    host.subscribe(got.append)
    for p in _packets(replays, range(10), t[0] - 300_000):  # captured 0.3 s ago
        host.handle(p)
    assert [g.frame for g in got] == list(range(10)) and host.stats.shed == 0
    assert all(g.latency_us >= 300_000 and len(g.xyz) == 40 for g in got)
    assert host.stats.lost == 0 and len(host.gather_complete) == 10


def test_an_unlabellable_track_is_retried_every_16_frames_however_long_the_take():
    # the live host runs for hours: a track the labeller never labels (a stray reflection)
    # must cost a try every 16 frames, also after 64 failures (2 ** 63 overflowed int64)
    from core.track.labelling import Labeller

    labeller = Labeller(load_markerset())
    tries = []
    search = labeller._label_groups

    def counted(*args):
        tries.append(labeller._frame)
        return search(*args)

    labeller._label_groups = counted
    stray = np.array([[5.0, 5.0, 5.0]])
    for _ in range(1300):
        labeller.step(np.array([7]), stray)
    late = [f for f in tries if f >= 1100]
    assert np.all(np.diff(tries[5:]) == 16) and 12 <= len(late) <= 13


def test_a_deferred_label_search_only_delays_new_labels_by_one_frame(scene, replays, prepared):
    from core.rig.figure import load_figure
    from core.track.labelling import Labeller

    markerset, figure = load_markerset(scene.markerset), load_figure()
    now, later = Labeller(markerset, figure), Labeller(markerset, figure)
    tracker = Tracker(rate=scene.rate)
    rng = np.random.default_rng(1)
    delayed = 0
    for f in range(len(replays[0])):
        points = reconstruct_frame(prepared, [r[f] for r in replays])
        xyz = points.xyz[rng.random(len(points)) > (0.3 if f % 40 == 20 else 0.0)]
        ids = tracker.step(xyz)
        a = now.step(ids, xyz)
        b = later.step(ids, xyz, defer=True)
        new = np.isin(ids, [t for t, _ in now.new_labels])
        assert np.array_equal(b[~new], a[~new]) and np.all(b[new] == -1)
        later.finish()
        assert later.new_labels == now.new_labels  # the same search, after the frame
        delayed += new.sum()
    assert delayed >= 30  # the first labels and those after every knock-out
