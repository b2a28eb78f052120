"""The Capture panel's host inside headless Blender: frames arrive over real UDP on a worker
thread, and the step function (called directly: timers never fire headless) applies only
the newest one to the marker empties; recording writes a C3D."""

from __future__ import annotations

import socket
import sys
import time

import numpy as np
import pytest

from core.formats.markers3d import read_markers
from core.live.node import read_replay
from core.live.protocol import HELLO, Control, clock_us, pack_control
from core.packing import FRAME_HOST_CLOCK, pack_frame
from core.synth.live import live_scene

pytestmark = pytest.mark.blender


@pytest.fixture
def live(addon):
    return sys.modules[f"{addon}.primas_addon.live"]


def _send_frames(sock, address, replays, frames):
    for f in frames:
        stamp = clock_us()
        for c, rep in enumerate(replays):
            sock.sendto(pack_frame(rep[f], camera=c, frame=f, timestamp_us=stamp,
                                   flags=FRAME_HOST_CLOCK), address)
        time.sleep(0.002)


def _wait_for(condition, timeout=20.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.01)
    return False


def test_live_step_applies_the_newest_frame(addon, live, bpy_module, empty_scene, tmp_path):
    bpy = bpy_module
    scene = live_scene(tmp_path / "scene", 200, seed=4)
    replays = [read_replay(p)[1] for p in scene.replays]
    result = bpy.ops.primas.live_connect(calibration=str(scene.calibration),
                                         markerset=str(scene.markerset),
                                         listen="127.0.0.1:0")
    assert result == {"FINISHED"}
    session = live._STATE["session"]
    session.host.max_lag_us = 0  # frames come in bursts here: keep every one
    try:
        assert session.address[0] == "127.0.0.1"
        assert bpy.ops.primas.live_start() == {"FINISHED"} and session.running
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            for c in range(6):
                sock.sendto(pack_control(Control(HELLO, c, 1, 40 + c, clock_us())),
                            session.address)
            _send_frames(sock, session.address, replays, range(0, 120))
            assert _wait_for(lambda: session.frames.qsize() >= 1 and
                             session.frames.queue[-1].frame == 119)
            assert session.frames.qsize() > 1  # several frames wait for the main thread
            newest = live.step(session, bpy.context)
            assert newest is not None and newest.frame == 119
            assert session.skipped >= 1 and session.frames.empty()
            assert live.step(session, bpy.context) is None  # nothing new
            coll = bpy.data.collections[live.COLLECTION]
            labelled = newest.labelled()
            shown = 0
            for k, name in enumerate(scene.names):
                obj = coll.objects[f"live:{name}"]
                if np.isfinite(labelled[k, 0]):
                    assert not obj.hide_viewport
                    np.testing.assert_allclose(tuple(obj.location), labelled[k], atol=1e-6)
                    assert np.linalg.norm(labelled[k] - scene.truth[119, k]) < 0.003
                    shown += 1
                else:
                    assert obj.hide_viewport
            assert shown >= 20
            n_unlabelled = int((newest.labels < 0).sum())
            pool = [coll.objects[f"live:P{i:03d}"] for i in range(live._POOL)]
            assert sum(not o.hide_viewport for o in pool) == min(n_unlabelled, live._POOL)

            # record a stretch and write the C3D
            take = tmp_path / "live_take.c3d"
            assert bpy.ops.primas.live_record(filepath=str(take)) == {"FINISHED"}
            _send_frames(sock, session.address, replays, range(120, 160))
            assert _wait_for(lambda: session.recorder.frames == 40)
            assert bpy.ops.primas.live_record(filepath=str(take)) == {"FINISHED"}
        recorded = read_markers(take)
        assert recorded.n_frames == 40 and recorded.first_frame == 121
        assert set(scene.names) <= set(recorded.labels)
        # the panel draws its figures without errors
        lines = session.camera_lines()
        assert len(lines) == 6 and all("Hz" in line for line in lines)
    finally:
        bpy.ops.primas.live_disconnect()
    assert live._STATE["session"] is None and session.sock.fileno() == -1
