"""The Calibration panel: run a calibration method on observation files, show its quality.

``primas.calibrate`` runs :func:`core.calibration.api.calibrate_files` — what
``primas calibrate`` runs — with the panel's settings (:meth:`PRIMAS_PG_calibration.options`
gives the method's keywords): modally with a worker thread in the UI
(:class:`.calibration_job.CalibrationJob`) and synchronously in background mode (headless
bpy has no event loop). It writes the calibration file, makes it the scene's current
calibration and (optionally) creates or updates its Blender cameras.

The panel shows the quality figures stored in the current calibration file's
``[metadata]`` (:mod:`.calibration_figures`): per-camera reprojection RMS, observations
and image coverage, known-length error, differential accuracy 1 : N, rejected
observations and warnings.
"""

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
from ..core.calibration.api import settings_of
from ..core.formats.calibration_toml import load_calibration
from .calibration_figures import current_figures, quality_lines, set_current_calibration
from .calibration_job import STAGES, CalibrationJob, in_panel_terms, result_line, run_calibration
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
        """The keyword settings of :func:`core.calibration.api.calibrate_files` for the
        chosen method (files as absolute paths; None where a setting is left out)."""
        def path(text):
            return bpy.path.abspath(text) if text.strip() else None

        grid = self.plate_points == "GRID"
        values = {
            "size": (self.width, self.height) if self.width and self.height else None,
            "intrinsics": path(self.intrinsics), "fix_intrinsics": self.fix_intrinsics,
            "initial": path(self.initial), "control": path(self.control),
            "classical": self.classical,
            "grid": (self.grid_rows, self.grid_cols) if grid else None,
            "spacing": (self.spacing or None) if grid else None, "offset": self.offset,
            "object_points": None if grid else path(self.object_file),
            "rod": path(self.rod), "rod_length": (self.rod_length or None) if self.rod else None,
            "distances": self.distances.strip() or None, "focal": self.focal or None,
            "min_frames": self.min_frames,
            "calibration": path(self.calibration_input or self.calibration_file),
            "lframe": path(self.lframe), "free": self.free.strip() or None, "loss": self.loss,
            "f_scale": self.f_scale, "reject_k": self.reject_k,
        }
        return {key: values[key] for key in settings_of(self.method) if key in values}

    def job(self) -> tuple:
        """``(method, observation paths, output path, settings)`` for
        :func:`.calibration_job.run_calibration`."""
        files = [bpy.path.abspath(f.filepath) for f in self.observation_files if f.filepath]
        out = bpy.path.abspath(self.output) if self.output.strip() else ""
        return self.method, files, out, self.options()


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
                result = run_calibration(*job, stage=step)
            except (core.PrimasError, OSError) as exc:
                return self._failed(job[0], exc)
        return self._finish(context, result)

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
            result = job.result()
        except (core.PrimasError, OSError) as exc:
            return self._failed(job.method, exc)
        return self._finish(context, result)

    def _failed(self, method, exc):
        self.report({"ERROR"}, in_panel_terms(f"{method} calibration failed: {exc}"))
        return {"CANCELLED"}

    def _finish(self, context, result):
        cams = result.camera_set
        warnings = list(cams.metadata.get("warnings", []))
        if context.scene.primas_calibration.import_cameras:
            try:
                warnings += build_cameras(context, cams)[1]
            except core.PrimasError as exc:
                warnings.append(f"the Blender cameras were not updated: {exc}")
        set_current_calibration(context.scene, result.path, cams)
        for note in result.notes:
            self.report({"INFO"}, note)
        for warning in warnings:
            self.report({"WARNING"}, warning)
        self.report({"INFO"}, result_line(result))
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
