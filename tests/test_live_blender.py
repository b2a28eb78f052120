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
from core.live.packing import FRAME_HOST_CLOCK, pack_frame
from core.live.protocol import HELLO, Control, clock_us, pack_control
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
        imported = [c for c in bpy.data.collections if "live_take" in
                    str(c.get("primas_source", ""))]
        assert imported and imported[0]["primas_frames"] == 40  # ready to bake
        # the panel draws its figures without errors
        lines = session.camera_lines()
        assert len(lines) == 6 and all("Hz" in line for line in lines)
    finally:
        bpy.ops.primas.live_disconnect()
    assert live._STATE["session"] is None and session.sock.fileno() == -1


def test_live_markers_drive_the_mapped_armature(addon, live, bpy_module, empty_scene,
                                                tmp_path):
    """The built-in figure walks; its live markers, calibrated on a frame where the armature
    is posed like them, drive the armature through the rig's Live Preview."""
    from scipy.spatial.transform import Rotation

    from core.rig.figure import load_figure
    from core.synth.gait import walk

    bpy = bpy_module
    frames, seed, name = 200, 5, "PRIMAS figure"
    scene = live_scene(tmp_path / "scene", frames, seed=seed, hidden=(), walk_options={})
    motion = walk(load_figure(), frames=frames, rate=100.0, seed=seed)
    assert bpy.ops.primas.build_figure(name=name, frames=frames, rate=100.0, seed=seed,
                                       with_markers=False) == {"FINISHED"}
    armature = bpy.data.objects[name]
    replays = [read_replay(p)[1] for p in scene.replays]
    assert bpy.ops.primas.live_connect(calibration=str(scene.calibration),
                                       markerset=str(scene.markerset),
                                       listen="127.0.0.1:0") == {"FINISHED"}
    session = live._STATE["session"]
    session.host.max_lag_us = 0
    try:
        with pytest.raises(RuntimeError, match="no live frame"):
            bpy.ops.primas.live_drive_armature(armature=name)
        bpy.ops.primas.live_start()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            for c in range(6):
                sock.sendto(pack_control(Control(HELLO, c, 1, 60 + c, clock_us())),
                            session.address)
            _send_frames(sock, session.address, replays, range(0, 100))
            assert _wait_for(lambda: session.host._last_published == 99 and
                             not session.frames.empty() and
                             session.frames.queue[-1].frame == 99)
            calib = live.step(session, bpy.context)
            bpy.context.scene.frame_set(100)  # Blender frame 100 is walk frame 99
            assert bpy.ops.primas.live_drive_armature(armature=name) == {"FINISHED"}
            armature.animation_data.action = None  # only the live markers move it now
            _send_frames(sock, session.address, replays, range(100, 150))
            assert _wait_for(lambda: not session.frames.empty() and
                             session.frames.queue[-1].frame == 149)
            newest = live.step(session, bpy.context)
        bpy.context.view_layer.update()
        assert newest.frame == 149
        markerset = session.host.markerset
        checked = 0
        for bone in ("pelvis", "thigh_L", "shin_L", "thigh_R", "shin_R", "foot_L", "foot_R"):
            idx = markerset.markers_of(bone)
            if not (np.isin(idx, calib.labels).all() and np.isin(idx, newest.labels).all()):
                continue  # a marker not labelled on either frame holds a stale position
            want = motion.transforms[149, load_figure().index(bone)]
            got = np.array(armature.pose.bones[bone].matrix)
            angle = np.degrees(Rotation.from_matrix(want[:3, :3].T @ got[:3, :3]).magnitude())
            assert angle < 1.0 and np.linalg.norm(want[:3, 3] - got[:3, 3]) < 0.003, bone
            checked += 1
        assert checked >= 3
    finally:
        bpy.ops.primas.live_disconnect()


class _Layout:
    """Stands in for a panel's layout: checks every property and operator it is given."""

    def __init__(self, bpy):
        self.bpy, self.ops, self.labels = bpy, [], []

    def row(self, **_kwargs):
        return self

    column = box = row

    def label(self, *, text="", **_kwargs):
        self.labels.append(text)

    def prop(self, data, name, **_kwargs):
        key = name[2:-2] if name.startswith('["') else None
        assert (key in data) if key else (name in data.bl_rna.properties), name

    def operator(self, idname, **_kwargs):
        module, name = idname.split(".")
        getattr(self.bpy.ops, module).__getattr__(name).get_rna_type()
        self.ops.append(idname)


def test_capture_panel_draws(addon, live, bpy_module, empty_scene, tmp_path):
    bpy = bpy_module
    panel = bpy.types.PRIMAS_PT_capture
    layout = _Layout(bpy)
    panel.draw(type("P", (), {"layout": layout})(), bpy.context)
    assert layout.ops == ["primas.live_connect"]
    scene = live_scene(tmp_path / "scene", 10, seed=1)
    bpy.ops.primas.live_connect(calibration=str(scene.calibration), listen="127.0.0.1:0")
    try:
        layout = _Layout(bpy)
        panel.draw(type("P", (), {"layout": layout})(), bpy.context)
        assert {"primas.live_start", "primas.live_record", "primas.live_drive_armature",
                "primas.live_disconnect"} <= set(layout.ops)
        assert any(text.startswith("cam5:") for text in layout.labels)
        assert any("latency" in text for text in layout.labels)
    finally:
        bpy.ops.primas.live_disconnect()
