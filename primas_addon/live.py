"""Live capture in Blender: the Capture panel, its operators and the frame step.

The host (:class:`core.live.host.Host`, built from the files by
:class:`core.session.live.LiveCapture`) runs on a worker thread: it receives the nodes'
packets, reconstructs, tracks and labels, and puts each published frame on a
``queue.Queue``. bpy data may only be touched on the main thread, so a ``bpy.app.timers``
function calls :func:`step`, which drains the queue and applies only the newest frame to
the marker empties (one per marker-set label, plus a pool for unlabelled points). Timers
never fire in the headless ``bpy`` module; tests call :func:`step` directly.

Connect binds the socket (nodes can join), Start begins the capture (frame 0 now: the clock
the nodes align to), Stop pauses applying frames, Record streams the take to a crash-safe
journal and writes ``TAKE.c3d`` when recording stops (and imports it, to bake like any
take). Drive Armature hands the live empties to the rig's Live Preview
(``primas.preview_markers``): its constraints make the mapped armature follow them.
"""

import queue
import threading

import bpy
from bpy.props import BoolProperty, StringProperty

from ..core.errors import PrimasError
from ..core.session.live import LiveCapture

COLLECTION = "PRIMAS Live"
_POOL = 64

# The running session: sockets and threads cannot live in bpy data.
_STATE = {"session": None}


class LiveSession:
    """A live capture (:class:`core.session.live.LiveCapture`) served on a worker thread,
    with a queue of the published frames for Blender's main thread."""

    def __init__(self, calibration, markerset=None, listen="127.0.0.1:9870", *,
                 rate=100.0, deadline=None):
        self.capture = LiveCapture(calibration, listen=listen, markerset=markerset,
                                   rate=rate, deadline=deadline)
        self.host = self.capture.host
        self.sock, self.address = self.capture.sock, self.capture.address
        self.names = self.host.names
        self.frames = queue.Queue(maxsize=256)
        self.host.subscribe(self._put)
        self.stop_event = threading.Event()
        self.running = False
        self.applied = None
        self.skipped = 0
        self.report = ""
        self.thread = threading.Thread(target=self._serve, name="primas-live", daemon=True)
        self.thread.start()

    @property
    def recorder(self):
        """The running recording (:class:`core.live.recorder.Recorder`), or None."""
        return self.capture.recorder

    def _put(self, frame):
        try:
            self.frames.put_nowait(frame)
        except queue.Full:  # the main thread is behind: the oldest frame goes
            try:
                self.frames.get_nowait()
            except queue.Empty:
                pass
            self.frames.put_nowait(frame)

    def _serve(self):
        def report(line):
            self.report = line
        self.capture.serve(stop=self.stop_event, report=report)

    def start(self):
        self.host.start_capture()
        self.running = True

    def stop(self):
        self.running = False

    def start_recording(self, path):
        return self.capture.start_recording(
            path, metadata={"source": "PRIMAS Blender live capture"})

    def stop_recording(self):
        return self.capture.stop_recording()

    def toggle_recording(self, path):
        """Start recording to ``path``, or stop the recording running.

        Returns
        -------
        message : str
            What was done, for the report.
        take : Path or None
            The C3D written when a recording stopped (None otherwise, or when nothing was
            recorded).
        """
        if self.recorder is None:
            return f"recording to {self.start_recording(path).path}", None
        take = self.stop_recording()
        return (f"wrote {take}" if take else "nothing recorded"), take

    def close(self):
        self.stop_event.set()
        self.thread.join(5.0)
        self.capture.close()

    def camera_lines(self):
        out = []
        for i, cs in enumerate(self.host.camera_stats):
            out.append(f"{self.host.cameras.names[i]}: {cs.rate:.0f} Hz, {cs.markers} markers, "
                       f"{cs.lost} lost, {cs.late} late")
        return out


def connect(context, calibration, markerset, listen) -> LiveSession:
    """Start the live session: the host on its worker thread (Blender-relative paths
    resolved), the settings kept on the scene, the empties made and the timer that applies
    the frames registered.

    Raises
    ------
    core.PrimasError, OSError
        The calibration or marker set cannot be read, or the address is taken.
    """
    session = LiveSession(bpy.path.abspath(calibration),
                          bpy.path.abspath(markerset) if markerset else None, listen)
    _STATE["session"] = session
    scene = context.scene
    scene["primas_live_calibration"] = calibration
    scene["primas_live_markerset"] = markerset
    scene["primas_live_listen"] = listen
    empties(context, session.names)
    if not bpy.app.timers.is_registered(_timer):
        bpy.app.timers.register(_timer, first_interval=0.0)
    return session


def disconnect() -> bool:
    """Stop the live session (and any recording) and its timer; False when none ran."""
    session, _STATE["session"] = _STATE["session"], None
    if session is not None:
        session.close()
    if bpy.app.timers.is_registered(_timer):
        bpy.app.timers.unregister(_timer)
    return session is not None


def empties(context, names):
    """The live collection's empties: one per label, then ``_POOL`` for unlabelled points."""
    coll = bpy.data.collections.get(COLLECTION)
    if coll is None:
        coll = bpy.data.collections.new(COLLECTION)
        context.scene.collection.children.link(coll)
        # the rig's Live Preview (primas.preview_markers) takes marker collections: these
        # empties carry their labels like imported ones, but no baked frames
        coll["primas_frames"] = 0
    wanted = [(f"live:{n}", n) for n in names] + [(f"live:P{i:03d}", None)
                                                   for i in range(_POOL)]
    out = []
    for name, label in wanted:
        obj = coll.objects.get(name)
        if obj is None:
            obj = bpy.data.objects.new(name, None)
            obj.empty_display_type = "SPHERE"
            obj.empty_display_size = 0.012
            if label is not None:
                obj["primas_label"] = label
            coll.objects.link(obj)
        out.append(obj)
    return out


def step(session=None, context=None):
    """Drain the frame queue and apply only the newest frame to the empties.

    Returns the newest frame applied (None when the queue was empty or capture is stopped).
    """
    session = session or _STATE["session"]
    if session is None:
        return None
    newest, n = None, 0
    while True:
        try:
            newest = session.frames.get_nowait()
            n += 1
        except queue.Empty:
            break
    if newest is None or not session.running:
        return None
    session.skipped += n - 1
    objs = empties(context or bpy.context, session.names)
    k = len(session.names)
    labelled = newest.labelled()
    pool = [p for p, lab, tid in zip(newest.xyz.tolist(), newest.labels.tolist(),
                                     newest.track_ids.tolist(), strict=True) if lab < 0]
    for i, obj in enumerate(objs):
        if i < k:
            p = labelled[i]
            seen = bool(p[0] == p[0])
            p = p.tolist() if seen else None
        else:
            j = i - k
            seen = j < len(pool)
            p = pool[j] if seen else None
        if seen:
            obj.location = p
        if obj.hide_viewport == seen:
            obj.hide_viewport = not seen
    session.applied = newest
    return newest


def _timer():
    session = _STATE["session"]
    if session is None:
        return None  # unregisters the timer
    try:
        step(session)
    except Exception as exc:  # noqa: BLE001 - an exception would unregister the timer
        session.report = f"step failed: {exc}"
    return 1.0 / session.host.rate


class PRIMAS_OT_live_connect(bpy.types.Operator):
    """Listen for camera nodes and reconstruct live with this calibration"""

    bl_idname = "primas.live_connect"
    bl_label = "Connect"

    calibration: StringProperty(name="Calibration", subtype="FILE_PATH")
    markerset: StringProperty(name="Marker Set", subtype="FILE_PATH")
    listen: StringProperty(name="Listen", default="127.0.0.1:9870")

    def invoke(self, context, _event):
        scene = context.scene
        self.calibration = scene.get("primas_live_calibration", self.calibration)
        self.markerset = scene.get("primas_live_markerset", self.markerset)
        self.listen = scene.get("primas_live_listen", self.listen)
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        if _STATE["session"] is not None:
            self.report({"ERROR"}, "already connected; disconnect first")
            return {"CANCELLED"}
        try:
            session = connect(context, self.calibration, self.markerset, self.listen)
        except (PrimasError, OSError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        host, port = session.address
        self.report({"INFO"}, f"listening on {host}:{port} for {session.host.n_cameras} "
                              "cameras")
        return {"FINISHED"}


class PRIMAS_OT_live_disconnect(bpy.types.Operator):
    """Stop the live host (and any recording) and close its socket"""

    bl_idname = "primas.live_disconnect"
    bl_label = "Disconnect"

    def execute(self, _context):
        return {"FINISHED"} if disconnect() else {"CANCELLED"}


class PRIMAS_OT_live_start(bpy.types.Operator):
    """Start (or stop) the capture: frame 0 is now; frames drive the empties"""

    bl_idname = "primas.live_start"
    bl_label = "Start/Stop"

    def execute(self, _context):
        session = _STATE["session"]
        if session is None:
            self.report({"ERROR"}, "not connected; press Connect first")
            return {"CANCELLED"}
        if session.running:
            session.stop()
        else:
            session.start()
        return {"FINISHED"}


class PRIMAS_OT_live_drive_armature(bpy.types.Operator):
    """Drive the armature from the live marker empties (the rig's Live Preview, calibrated
    now: the armature's current pose must match the live markers)"""

    bl_idname = "primas.live_drive_armature"
    bl_label = "Drive Armature"

    armature: StringProperty(name="Armature", description="Armature object (default: active)")
    mapping: StringProperty(name="Mapping", default="",
                            description="Mapping file, or a ready one: primas_body, plugin_gait")

    def execute(self, context):
        session = _STATE["session"]
        if session is None or session.applied is None:
            self.report({"ERROR"}, "no live frame applied yet; Connect, Start and let the "
                                   "nodes send first")
            return {"CANCELLED"}
        return bpy.ops.primas.preview_markers(armature=self.armature, markers=COLLECTION,
                                              mapping=self.mapping)


class PRIMAS_OT_live_record(bpy.types.Operator):
    """Record the live take (C3D written when recording stops), or stop recording"""

    bl_idname = "primas.live_record"
    bl_label = "Record"

    filepath: StringProperty(name="Take", subtype="FILE_PATH", default="//take.c3d")
    import_take: BoolProperty(name="Import", default=True,
                              description="Import the C3D when recording stops (to bake it)")

    def execute(self, _context):
        session = _STATE["session"]
        if session is None:
            self.report({"ERROR"}, "not connected; press Connect first")
            return {"CANCELLED"}
        try:
            message, take = session.toggle_recording(bpy.path.abspath(self.filepath))
        except (PrimasError, OSError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, message)
        if take and self.import_take:
            bpy.ops.primas.import_markers(filepath=str(take))
        return {"FINISHED"}


class PRIMAS_PT_capture(bpy.types.Panel):
    bl_label = "Capture"
    bl_idname = "PRIMAS_PT_capture"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "PRIMAS"

    @classmethod
    def unregister(cls):
        """Disabling the add-on stops the host and its timer."""
        disconnect()

    def draw(self, context):
        layout = self.layout
        session = _STATE["session"]
        scene = context.scene
        for key, text in (("primas_live_calibration", "Calibration"),
                          ("primas_live_markerset", "Marker set")):
            if key in scene:
                layout.prop(scene, f'["{key}"]', text=text)
        if session is None:
            layout.operator("primas.live_connect", icon="LINKED")
            return
        row = layout.row(align=True)
        row.operator("primas.live_start", text="Stop" if session.running else "Start",
                     icon="PAUSE" if session.running else "PLAY")
        row.operator("primas.live_record", text="Stop Recording" if session.recorder
                     else "Record", icon="REC")
        layout.operator("primas.live_drive_armature", icon="ARMATURE_DATA")
        layout.operator("primas.live_disconnect", icon="UNLINKED")
        s = session.host.summary()
        box = layout.box()
        box.label(text=f"frames {s['frames']}, incomplete {s['incomplete']}, lost {s['lost']}, "
                       f"malformed {s['malformed']}")
        box.label(text=f"latency p50 {s['complete_p50_ms']:.1f} ms, p99 "
                       f"{s['complete_p99_ms']:.1f} ms; skipped in Blender {session.skipped}")
        for line in session.camera_lines():
            box.label(text=line)


CLASSES = (PRIMAS_OT_live_connect, PRIMAS_OT_live_disconnect, PRIMAS_OT_live_start,
           PRIMAS_OT_live_record, PRIMAS_OT_live_drive_armature, PRIMAS_PT_capture)
