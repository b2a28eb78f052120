"""The Calibration panel: run a calibration method on observation files, show its quality.

The work is :func:`run_calibration`, plain Python without bpy (it runs in a worker thread
in Blender's UI and is called directly headless). It drives the methods exactly as
``primas calibrate`` does: the panel's settings become the command's options
(:func:`cli_args`, parsed by the command's own parser) and the method functions of its
``METHODS`` tables do the rest. ``primas.calibrate`` runs modally with a worker thread in
the UI and synchronously in background mode (headless bpy has no event loop), then writes
the calibration file, makes it the scene's current calibration and (optionally) creates
or updates its Blender cameras.

The panel shows the quality figures stored in the current calibration file's
``[metadata]``: per-camera reprojection RMS, observations and image coverage, known-length
error, differential accuracy 1 : N, rejected observations and warnings.
"""

import argparse
import contextlib
import io
import json
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)
from bpy_extras.io_utils import ImportHelper

from .. import core
from ..core.cli import _calibrate_volume, calibrate
from ..core.formats.calibration_toml import load_calibration, save_calibration
from ..core.formats.observations_csv import read_observations
from .cameras_panel import build_cameras
from .progress import progress

SUPPORTED = ("dlt", "plate", "ball", "stick", "floor")
_DESCRIPTIONS = {
    "dlt": "3-D control object with identified points (DLT)",
    "plate": "planar plate of markers in several poses (SMAC)",
    "ball": "one marker waved through the volume (external parameters)",
    "stick": "wand with markers at known distances",
    "floor": "world axes and origin from an L-frame, after a calibration",
}
STAGES = ("reading observations", "calibrating", "writing the calibration file")


def methods() -> dict:
    """Method name → CLI function ``(args, observations) -> (CameraSet, rejected)``, for the
    methods of :data:`SUPPORTED` that ``primas calibrate`` offers."""
    table = {**_calibrate_volume.VOLUME_METHODS, **calibrate.METHODS}
    return {name: table[name] for name in SUPPORTED if name in table}


# --- the work (no bpy) ------------------------------------------------------------------------


def cli_args(method: str, observations, out, options: dict) -> argparse.Namespace:
    """The arguments ``primas calibrate METHOD OBS.csv … --out OUT --key value …`` parse to.

    ``options`` maps option names (``"rod_length"`` for ``--rod-length``) to values; True
    gives a bare flag, False and None leave the option out.
    """
    parser = argparse.ArgumentParser(prog="primas calibrate", exit_on_error=False)
    calibrate.add_arguments(parser)
    with contextlib.suppress(argparse.ArgumentError):  # once calibrate adds them itself
        _calibrate_volume.add_volume_arguments(parser)
    argv = []
    for key, value in options.items():
        if value is not None and value is not False:
            argv += ["--" + key.replace("_", "-")] + ([] if value is True else [str(value)])
    # the positional METHOD is checked against calibrate.METHODS only: parse with one of
    # those, then set the real one (the method functions read their own options)
    try:
        args = parser.parse_args([*argv, "--out", str(out), "--", "dlt",
                                  *(str(p) for p in observations)])
    except (argparse.ArgumentError, SystemExit) as exc:
        raise core.InputError(f"calibration settings not understood: {exc}") from None
    args.method = method
    return args


@dataclass
class CalibrationRun:
    """The outcome of :func:`run_calibration`."""

    camera_set: core.CameraSet
    rejected: list
    path: str
    notes: list = field(default_factory=list)
    summary: str = ""
    seconds: float = 0.0


def run_calibration(method: str, observations, out, options: dict, *, stage=None):
    """Calibrate with ``method`` from the observation files and write ``out``.

    Parameters
    ----------
    method : str
        One of :func:`methods`.
    observations : sequence of path
        Observation CSV files (``frame,camera,x,y[,marker]``, raw pixels), merged by camera
        name.
    out : path
        Calibration TOML to write (atomically; an existing file is replaced only on success).
    options : dict
        ``primas calibrate`` options (see :func:`cli_args`).
    stage : callable, optional
        ``stage(k)`` when stage ``k`` of :data:`STAGES` begins (called from this thread).

    Returns
    -------
    CalibrationRun
        The calibration as written to ``out``, its rejected observations, the method's
        notes (what the command prints) and the printable summary of its quality figures.

    Raises
    ------
    core.PrimasError
        Bad settings, unreadable files or a calibration that failed; nothing is written.
    """
    if method not in (table := methods()):
        raise core.InputError(f"unknown calibration method {method!r}; use {', '.join(table)}")
    if not observations:
        raise core.InputError("no observation files: add the CSV files recorded for "
                              f"{method} (frame,camera,x,y[,marker])")
    if not str(out).strip():
        raise core.InputError("no output file: give the calibration file to write (.toml)")
    start = time.perf_counter()
    mark = stage or (lambda k: None)
    args = cli_args(method, observations, out, options)
    mark(0)
    obs = calibrate.merge_observations([read_observations(p) for p in observations])
    mark(1)
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        camera_set, rejected = table[method](args, obs)
    mark(2)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    save_calibration(out, camera_set)
    camera_set = load_calibration(out)  # as stored (with the file's `created`)
    from ..core.calibration.report import summary

    notes = [line for line in printed.getvalue().splitlines() if line.strip()]
    return CalibrationRun(camera_set, list(rejected), str(out), notes,
                          summary(camera_set, rejected), time.perf_counter() - start)


class CalibrationJob:
    """:func:`run_calibration` in a worker thread, polled from Blender's main thread.

    ``CalibrationJob(method, observations, out, options).start()``; then ``done``,
    ``stage`` (index into :data:`STAGES`), ``status()`` and, once done, ``result()``
    (the :class:`CalibrationRun`, or the error the work raised). The work touches no bpy.
    """

    def __init__(self, method: str, observations, out, options: dict):
        self.method = method
        self.stage = 0
        self._args = (method, list(observations), out, dict(options))
        self._run = self._error = None
        self._started = time.perf_counter()
        self._thread = threading.Thread(target=self._work, daemon=True)

    def start(self) -> "CalibrationJob":
        self._thread.start()
        return self

    def _work(self):
        try:
            self._run = run_calibration(*self._args, stage=self._set_stage)
        except Exception as exc:  # handed to the main thread by result()
            self._error = exc

    def _set_stage(self, k: int) -> None:  # called from the worker thread
        self.stage = k

    @property
    def done(self) -> bool:
        return self._thread.ident is not None and not self._thread.is_alive()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the work ends (or ``timeout`` seconds); returns :attr:`done`."""
        self._thread.join(timeout)
        return self.done

    def status(self) -> str:
        seconds = time.perf_counter() - self._started
        return f"PRIMAS {self.method}: {STAGES[self.stage]} ({seconds:.0f} s)"

    def result(self) -> CalibrationRun:
        if not self.done:
            raise RuntimeError("the calibration is still running; poll `done` first")
        if self._error is not None:
            raise self._error
        return self._run


# --- quality figures --------------------------------------------------------------------------


def quality_figures(camera_set) -> dict:
    """The quality figures of ``camera_set.metadata`` the panel shows (JSON-storable)."""
    md = camera_set.metadata

    def per_camera(key, name):
        return md.get(key, {}).get(name)

    figures = {
        "method": str(md.get("method", "unknown")),
        "created": str(md.get("created", "")),
        "reference": str(md.get("reference", "")),
        "cameras": [{"name": n, "rms_px": per_camera("reprojection_rms_px", n),
                     "observations": per_camera("observations", n),
                     "coverage": per_camera("coverage", n)} for n in camera_set.names],
        "rejected": md.get("rejected"),
        "warnings": [str(w) for w in md.get("warnings", [])],
    }
    for key in ("length_rms_mm", "length_bias_mm", "one_in"):
        if key in md:
            figures[key] = float(md[key])
    return figures


def quality_lines(figures: dict) -> list[tuple[str, str]]:
    """The panel's lines ``(text, icon)`` for :func:`quality_figures`."""
    if not figures:
        return []
    lines = [(f"method {figures['method']}", "INFO")]
    if figures.get("reference"):
        lines.append((f"world: {figures['reference']}", "ORIENTATION_GLOBAL"))
    for cam in figures["cameras"]:
        rms, n, cov = cam["rms_px"], cam["observations"], cam["coverage"]
        text = cam["name"]
        text += f": rms {rms[0]:.3f}, {rms[1]:.3f} px" if rms else ": no reprojection figures"
        if n is not None:
            text += f", {n} obs"
        if cov is not None:
            text += f", coverage {cov:.0%}"
        lines.append((text, "CAMERA_DATA"))
    if "length_rms_mm" in figures:
        text = (f"length error rms {figures['length_rms_mm']:.3f} mm, bias "
                f"{figures['length_bias_mm']:+.3f} mm")
        lines.append((text, "DRIVER_DISTANCE"))
    if "one_in" in figures:
        lines.append((f"differential accuracy 1 : {figures['one_in']:,.0f}", "CHECKMARK"))
    if figures.get("rejected") is not None:
        lines.append((f"rejected observations: {figures['rejected']}", "X"))
    lines += [(w, "ERROR") for w in figures["warnings"]]
    return lines


def set_current_calibration(scene, path, camera_set) -> None:
    """Make ``path`` the scene's current calibration, with the figures of ``camera_set``."""
    props = scene.primas_calibration
    props.calibration_file = str(path)
    props.quality = json.dumps(dict(quality_figures(camera_set), file=str(path)))


def current_figures(scene) -> dict:
    """The stored quality figures of the scene's current calibration ({} when none)."""
    text = scene.primas_calibration.quality
    return json.loads(text) if text else {}


# --- properties -------------------------------------------------------------------------------


def _file(name, description=""):
    return StringProperty(name=name, subtype="FILE_PATH", description=description)


class PRIMAS_PG_observation_file(bpy.types.PropertyGroup):
    """One observation CSV file of the Calibration panel"""

    filepath: _file("File", "Observations frame,camera,x,y[,marker] (raw pixels)")


class PRIMAS_PG_calibration(bpy.types.PropertyGroup):
    """The Calibration panel's settings (``scene.primas_calibration``)"""

    method: EnumProperty(name="Method", items=[(m, m, _DESCRIPTIONS[m]) for m in SUPPORTED])
    observation_files: CollectionProperty(type=PRIMAS_PG_observation_file)
    output: _file("Output", "Calibration file to write (.toml)")
    import_cameras: BoolProperty(name="Update Cameras", default=True,
                                 description="Create or update the Blender cameras afterwards")
    width: IntProperty(name="Width", min=0, description="Image width in px (0: not given)")
    height: IntProperty(name="Height", min=0, description="Image height in px (0: not given)")
    intrinsics: _file("Intrinsics", "Internal parameters from this calibration file")
    fix_intrinsics: BoolProperty(name="Fix Intrinsics",
                                 description="plate: external parameters only")
    initial: _file("Initial", "Initial external parameters from this calibration file")
    control: _file("Control Points", "marker,x,y,z of the control object (metres)")
    classical: BoolProperty(name="Classical DLT",
                            description="The 11-parameter DLT instead of Hatze's modified DLT")
    plate_points: EnumProperty(name="Plate", items=[
        ("GRID", "Grid", "Unidentified blobs of a rectangular grid"),
        ("OBJECT", "Object File", "Identified points with their plate coordinates")])
    grid_rows: IntProperty(name="Rows", default=6, min=2)
    grid_cols: IntProperty(name="Columns", default=8, min=2)
    spacing: FloatProperty(name="Spacing", default=0.0, min=0.0, unit="LENGTH", precision=4,
                           description="Distance between grid markers (metres)")
    offset: FloatProperty(name="Offset", default=0.3,
                          description="Offset of the orientation marker, in spacings")
    object_file: _file("Object", "marker,x,y,z of the plate's points (metres)")
    rod: _file("Rod", "ball: recording of a rod with two markers")
    rod_length: FloatProperty(name="Rod Length", min=0.0, unit="LENGTH", precision=4)
    distances: StringProperty(name="Distances", default="0.2,0.3",
                              description="stick: metres between consecutive wand markers")
    focal: FloatProperty(name="Nominal Focal", min=0.0,
                         description="stick: nominal focal length in px (no intrinsics file)")
    min_frames: IntProperty(name="Min Frames", default=30, min=1)
    calibration_input: _file("Calibration", "floor: the calibration to re-express")
    lframe: _file("L-Frame", "floor: marker,x,y,z of the L-frame (empty: the default)")
    free: StringProperty(name="Free", description="Parameter groups to adjust (comma-"
                         "separated; empty: the method's default)")
    loss: EnumProperty(name="Loss", default="soft_l1", items=[
        (v, v, "") for v in ("linear", "soft_l1", "huber", "cauchy")])
    f_scale: FloatProperty(name="Loss Scale", default=1.0, min=1e-6,
                           description="Robust loss scale (px)")
    reject_k: FloatProperty(name="Reject k", default=5.0, min=0.0,
                            description="Reject residuals above k robust sigmas (0: none)")
    calibration_file: _file("Current Calibration")
    quality: StringProperty(options={"HIDDEN"})

    @classmethod
    def register(cls):
        bpy.types.Scene.primas_calibration = PointerProperty(type=cls)

    @classmethod
    def unregister(cls):
        del bpy.types.Scene.primas_calibration

    def options(self) -> dict:
        """The ``primas calibrate`` options of these settings for the chosen method."""
        path = bpy.path.abspath
        m = self.method
        size = f"{self.width},{self.height}" if self.width and self.height else None
        opts = {"loss": self.loss, "f_scale": self.f_scale, "reject_k": self.reject_k,
                "free": self.free.strip() or None}
        if m in ("dlt", "plate", "stick"):
            opts["size"] = size
        if m in ("plate", "ball", "stick") and self.intrinsics:
            opts["intrinsics"] = path(self.intrinsics)
        if m in ("ball", "stick"):
            opts["initial"] = path(self.initial) if self.initial else None
            opts["min_frames"] = self.min_frames
        if m == "dlt":
            opts.update(control=path(self.control) if self.control else None,
                        classical=self.classical)
        elif m == "plate":
            opts["fix_intrinsics"] = self.fix_intrinsics
            if self.plate_points == "GRID":
                opts.update(grid=f"{self.grid_rows}x{self.grid_cols}",
                            spacing=self.spacing or None, offset=self.offset)
            else:
                opts["object"] = path(self.object_file) if self.object_file else None
        elif m == "ball" and self.rod:
            opts.update(rod=path(self.rod), rod_length=self.rod_length or None)
        elif m == "stick":
            opts.update(distances=self.distances.strip() or None, focal=self.focal or None)
        elif m == "floor":
            source = self.calibration_input or self.calibration_file
            opts.update(calibration=path(source) if source else None,
                        lframe=path(self.lframe) if self.lframe else None)
        return opts

    def job(self) -> tuple:
        """``(method, observation paths, output path, options)`` for :func:`run_calibration`."""
        files = [bpy.path.abspath(f.filepath) for f in self.observation_files if f.filepath]
        out = bpy.path.abspath(self.output) if self.output.strip() else ""
        return self.method, files, out, self.options()


_PANEL_NAMES = {
    "--size": "Width, Height", "--intrinsics": "Intrinsics", "--control": "Control Points",
    "--grid": "Rows, Columns", "--spacing": "Spacing", "--object": "Object",
    "--initial": "Initial", "--rod": "Rod", "--rod-length": "Rod Length",
    "--distances": "Distances", "--focal": "Nominal Focal", "--calibration": "Calibration",
    "--lframe": "L-Frame", "--free": "Free", "--fix-intrinsics": "Fix Intrinsics",
    "--classical": "Classical DLT", "--min-frames": "Min Frames",
}


def in_panel_terms(message: str) -> str:
    """``message`` (worded for ``primas calibrate``) with the panel's names of its options."""
    named = [o for o in re.findall(r"--[a-z][a-z-]*", message) if o in _PANEL_NAMES]
    named = list(dict.fromkeys(named))
    if not named:
        return message
    return message + " (in the Calibration panel: " + ", ".join(
        f"{o} is '{_PANEL_NAMES[o]}'" for o in named) + ")"


# --- operators --------------------------------------------------------------------------------


class PRIMAS_OT_calibrate(bpy.types.Operator):
    """Calibrate the cameras from the observation files with the chosen method"""

    bl_idname = "primas.calibrate"
    bl_label = "Calibrate"
    bl_options = {"REGISTER", "UNDO"}

    _job = None
    _timer = None

    def execute(self, context):
        job = context.scene.primas_calibration.job()
        with progress(context, len(STAGES)) as step:
            try:
                run = run_calibration(*job, stage=step)
            except (core.PrimasError, OSError) as exc:
                return self._failed(job[0], exc)
        return self._finish(context, run)

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:  # no event loop: run it here
            return self.execute(context)
        self._job = CalibrationJob(*context.scene.primas_calibration.job()).start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.2, window=context.window)
        wm.progress_begin(0.0, float(len(STAGES)))
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        job, wm = self._job, context.window_manager
        wm.progress_update(job.stage)
        context.workspace.status_text_set(job.status())
        if not job.done:
            return {"PASS_THROUGH"}
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)
        try:
            run = job.result()
        except (core.PrimasError, OSError) as exc:
            return self._failed(job.method, exc)
        return self._finish(context, run)

    def _failed(self, method, exc):
        self.report({"ERROR"}, in_panel_terms(f"{method} calibration failed: {exc}"))
        return {"CANCELLED"}

    def _finish(self, context, run):
        props = context.scene.primas_calibration
        out = run.path
        cams = run.camera_set
        warnings = list(cams.metadata.get("warnings", []))
        if props.import_cameras:
            try:
                warnings += build_cameras(context, cams)[1]
            except core.PrimasError as exc:
                warnings.append(f"the Blender cameras were not updated: {exc}")
        set_current_calibration(context.scene, out, cams)
        for note in run.notes:
            self.report({"INFO"}, note)
        for warning in warnings:
            self.report({"WARNING"}, warning)
        figures = quality_figures(cams)
        worst = max((max(c["rms_px"]) for c in figures["cameras"] if c["rms_px"]), default=0.0)
        accuracy = f", 1 : {figures['one_in']:,.0f}" if "one_in" in figures else ""
        self.report({"INFO"}, f"{run.camera_set.metadata.get('method', props.method)}: "
                              f"{len(cams)} camera(s), reprojection rms ≤ {worst:.3f} px"
                              f"{accuracy}, written to {out} in {run.seconds:.1f} s")
        return {"FINISHED"}


class PRIMAS_OT_read_calibration(bpy.types.Operator):
    """Show the quality figures stored in the current calibration file"""

    bl_idname = "primas.read_calibration"
    bl_label = "Read Quality Figures"

    def execute(self, context):
        props = context.scene.primas_calibration
        path = bpy.path.abspath(props.calibration_file)
        if not props.calibration_file:
            self.report({"ERROR"}, "no current calibration file; choose one or calibrate")
            return {"CANCELLED"}
        try:
            camera_set = load_calibration(path)
        except (core.PrimasError, OSError) as exc:
            self.report({"ERROR"}, f"cannot read calibration {path}: {exc}")
            return {"CANCELLED"}
        set_current_calibration(context.scene, props.calibration_file, camera_set)
        self.report({"INFO"}, f"quality figures of {len(camera_set)} camera(s) from {path}")
        return {"FINISHED"}


class PRIMAS_OT_add_observation_files(bpy.types.Operator, ImportHelper):
    """Add observation CSV files (frame,camera,x,y[,marker]) to the calibration"""

    bl_idname = "primas.add_observation_files"
    bl_label = "Add Observation Files"
    bl_options = {"REGISTER", "UNDO"}

    filter_glob: StringProperty(default="*.csv", options={"HIDDEN"})
    files: CollectionProperty(type=bpy.types.OperatorFileListElement, options={"HIDDEN"})
    directory: StringProperty(subtype="DIR_PATH", options={"HIDDEN"})

    def execute(self, context):
        rows = context.scene.primas_calibration.observation_files
        names = [f.name for f in self.files if f.name] or [Path(self.filepath).name]
        folder = Path(self.directory) if self.directory else Path(self.filepath).parent
        for name in names:
            rows.add().filepath = str(folder / name)
        self.report({"INFO"}, f"{len(names)} observation file(s) added")
        return {"FINISHED"}


class PRIMAS_OT_remove_observation_file(bpy.types.Operator):
    """Remove this observation file from the calibration"""

    bl_idname = "primas.remove_observation_file"
    bl_label = "Remove Observation File"
    bl_options = {"REGISTER", "UNDO"}

    index: IntProperty(default=-1)

    def execute(self, context):
        rows = context.scene.primas_calibration.observation_files
        if not 0 <= self.index < len(rows):
            self.report({"ERROR"}, f"no observation file number {self.index}")
            return {"CANCELLED"}
        rows.remove(self.index)
        return {"FINISHED"}


# --- panel ------------------------------------------------------------------------------------

_SETTINGS = {
    "dlt": ("control", "classical", "width", "height"),
    "plate": ("plate_points", "intrinsics", "fix_intrinsics", "width", "height"),
    "ball": ("intrinsics", "initial", "rod", "rod_length", "min_frames"),
    "stick": ("distances", "intrinsics", "focal", "width", "height", "initial", "min_frames"),
    "floor": ("calibration_input", "lframe"),
}
_PLATE = {"GRID": ("grid_rows", "grid_cols", "spacing", "offset"), "OBJECT": ("object_file",)}


class PRIMAS_PT_calibration(bpy.types.Panel):
    bl_label = "Calibration"
    bl_idname = "PRIMAS_PT_calibration"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "PRIMAS"

    def draw(self, context):
        layout = self.layout
        props = context.scene.primas_calibration
        layout.prop(props, "method")
        box = layout.box()
        row = box.row()
        row.label(text="Observations")
        row.operator(PRIMAS_OT_add_observation_files.bl_idname, text="", icon="ADD")
        for i, item in enumerate(props.observation_files):
            row = box.row(align=True)
            row.prop(item, "filepath", text="")
            row.operator(PRIMAS_OT_remove_observation_file.bl_idname, text="",
                         icon="X").index = i
        col = layout.column()
        for name in _SETTINGS[props.method]:
            col.prop(props, name)
            if name == "plate_points":
                for sub in _PLATE[props.plate_points]:
                    col.prop(props, sub)
        sub = layout.column(heading="Bundle Adjustment")
        for name in ("loss", "f_scale", "reject_k", "free"):
            sub.prop(props, name)
        layout.prop(props, "output")
        layout.prop(props, "import_cameras")
        layout.operator(PRIMAS_OT_calibrate.bl_idname, icon="PLAY")
        box = layout.box()
        row = box.row()
        row.prop(props, "calibration_file")
        row.operator(PRIMAS_OT_read_calibration.bl_idname, text="", icon="FILE_REFRESH")
        figures = current_figures(context.scene)
        if figures and figures.get("file") != props.calibration_file:
            box.label(text="Figures below are of another file: press refresh", icon="ERROR")
        for text, icon in quality_lines(figures):
            box.label(text=text, icon=icon)


CLASSES = (PRIMAS_PG_observation_file, PRIMAS_PG_calibration, PRIMAS_OT_calibrate,
           PRIMAS_OT_read_calibration, PRIMAS_OT_add_observation_files,
           PRIMAS_OT_remove_observation_file, PRIMAS_PT_calibration)
