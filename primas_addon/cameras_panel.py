"""The Cameras panel: calibrated cameras into Blender cameras and back.

``primas.import_calibration`` creates (or updates) one Blender camera per camera of a
calibration TOML in the collection "PRIMAS Cameras", through the exact conversion of
``core.camera.blender``. ``primas.export_calibration`` writes the scene's (or the selected)
Blender cameras to a calibration TOML — the ground truth of a synthetic scene.

What Blender cannot hold is kept in custom properties:

* lens distortion (Blender's camera is an ideal pinhole): ``primas_k1, primas_k2,
  primas_p1, primas_p2, primas_k3`` on the camera data, written back on export;
* the image size and pixel aspect of each camera (``primas_size``,
  ``primas_pixel_aspect``): Blender has one resolution per scene, set from the first
  camera; the cameras of a file whose sizes differ are named in the report;
* the calibrated ``K``, ``R``, ``t`` in double precision (``primas_K``, ``primas_R``,
  ``primas_t``; Blender stores lens, shift and transforms in float32, about 1e-7
  relative). Export writes them while the Blender camera still images as they say, to
  float32 precision; once the camera is moved or its lens changed, the camera as Blender
  now has it is written;
* the calibrated camera's name, ``primas_camera`` on the object (Blender may rename an
  object whose name is taken).
"""

import bpy
import numpy as np
from bpy.props import BoolProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from .. import core
from ..core.camera.blender import blender_to_camera, camera_to_blender
from ..core.formats.calibration_toml import load_calibration, save_calibration
from .calibration_figures import set_current_calibration
from .progress import progress
from .scene.cameras import apply_camera_params, camera_params

COLLECTION = "PRIMAS Cameras"
DISTORTION_KEYS = ("primas_k1", "primas_k2", "primas_p1", "primas_p2", "primas_k3")
_RENDER_KEYS = ("resolution_x", "resolution_y", "resolution_percentage",
                "pixel_aspect_x", "pixel_aspect_y")
_SAME_K, _SAME_R, _SAME_C = 1e-6, 1e-6, 1e-6  # relative: float32 storage is ~6e-8


# --- reading Blender cameras ------------------------------------------------------------------


def calibrated_name(obj) -> str:
    """The calibrated camera's name of a camera object (``primas_camera``, else its name)."""
    return str(obj.get("primas_camera", obj.name))


def distortion(obj) -> np.ndarray:
    """``(5,)`` k1, k2, p1, p2, k3 from the camera data's custom properties (0 where unset)."""
    return np.array([float(obj.data.get(k, 0.0)) for k in DISTORTION_KEYS])


def _render_settings(obj, scene) -> dict:
    """The resolution and pixel aspect the camera was calibrated for, else the scene's."""
    data = obj.data
    if "primas_size" in data and "primas_pixel_aspect" in data:
        (w, h), (ax, ay) = data["primas_size"], data["primas_pixel_aspect"]
        return dict(resolution_x=int(w), resolution_y=int(h), resolution_percentage=100,
                    pixel_aspect_x=float(ax), pixel_aspect_y=float(ay))
    return {key: getattr(scene.render, key) for key in _RENDER_KEYS}


def blender_camera(obj, scene) -> core.Camera:
    """The ideal (distortion-free) camera Blender renders through ``obj``, named as calibrated.

    The image size and pixel aspect are the camera's own (``primas_size``,
    ``primas_pixel_aspect``) when it was imported, else the scene's.
    """
    params = camera_params(obj, scene)
    params.update(_render_settings(obj, scene), name=calibrated_name(obj))
    return blender_to_camera(**params)


def _stored_camera(obj, name: str):
    data = obj.data
    if not all(k in data for k in ("primas_K", "primas_R", "primas_t", "primas_size")):
        return None
    w, h = data["primas_size"]
    return core.Camera(name, (int(w), int(h)), np.reshape(data["primas_K"], (3, 3)),
                       np.zeros(5), np.reshape(data["primas_R"], (3, 3)),
                       np.asarray(data["primas_t"], float))


def _images_alike(a, b) -> bool:
    """True when ``a`` and ``b`` differ by no more than Blender's float32 storage does."""
    return (tuple(a.size) == tuple(b.size)
            and np.max(np.abs(a.K - b.K)) <= _SAME_K * a.K[0, 0]
            and np.max(np.abs(a.R - b.R)) <= _SAME_R
            and np.linalg.norm(a.center - b.center) <= _SAME_C * (1 + np.linalg.norm(a.center)))


def calibrated_camera(obj, scene) -> core.Camera:
    """The calibrated camera ``obj`` stands for: Blender's camera plus the stored distortion.

    The double-precision ``K, R, t`` stored at import are used while the Blender camera
    still images as they say (to float32 precision); otherwise Blender's values.
    """
    now = blender_camera(obj, scene)
    exact = _stored_camera(obj, now.name)
    cam = exact if exact is not None and _images_alike(now, exact) else now
    return cam.replace(dist=distortion(obj))


def camera_objects(context, *, selected_only: bool = False) -> list:
    """Camera objects to export: the selected ones, or all of the scene's.

    Ordered as imported (``primas_index``) first, then by name.
    """
    pool = context.selected_objects if selected_only else context.scene.objects
    return camera_objects_of([o for o in pool if o.type == "CAMERA"])


def export_camera_set(context, objects) -> core.CameraSet:
    """The :class:`core.CameraSet` of the camera objects ``objects`` (ground-truth metadata).

    Raises :class:`core.InputError` for no cameras, a non-perspective camera or two
    objects standing for the same calibrated camera.
    """
    if not objects:
        raise core.InputError("there are no cameras to export; add a camera or select one")
    cams, owner = [], {}
    for obj in objects:
        name = calibrated_name(obj)
        if name in owner:
            raise core.InputError(
                f"objects {owner[name]!r} and {obj.name!r} both stand for camera {name!r} "
                "(custom property primas_camera); rename one or delete its property")
        owner[name] = obj.name
        try:
            cams.append(calibrated_camera(obj, context.scene))
        except ValueError as exc:  # not a perspective camera
            raise core.InputError(str(exc)) from None
    return core.CameraSet(tuple(cams), {"method": "blender",
                                        "source": f"Blender scene {context.scene.name!r}"})


# --- building Blender cameras -----------------------------------------------------------------


def _collection(scene):
    coll = bpy.data.collections.get(COLLECTION)
    if coll is None:
        coll = bpy.data.collections.new(COLLECTION)
    if coll.name not in scene.collection.children:
        scene.collection.children.link(coll)
    return coll


def _existing(scene) -> dict:
    coll = bpy.data.collections.get(COLLECTION)
    objs = [o for o in coll.objects if o.type == "CAMERA"] if coll is not None else []
    return {calibrated_name(o): o for o in objs}


def _plan(cam, obj):
    """Blender parameters of ``cam``; an existing camera keeps its sensor size and fit."""
    if obj is None:
        return camera_to_blender(cam, ignore_distortion=True)
    d = obj.data
    return camera_to_blender(cam, sensor_width=d.sensor_width, sensor_fit=d.sensor_fit,
                             sensor_height=d.sensor_height if d.sensor_fit == "VERTICAL" else None,
                             ignore_distortion=True)


def build_cameras(context, camera_set) -> tuple[list, list]:
    """Create or update one Blender camera per camera of ``camera_set`` in "PRIMAS Cameras".

    Every conversion is computed before the scene changes, so a camera Blender cannot
    represent (:class:`core.InputError`) leaves the scene as it was. The scene's resolution
    and pixel aspect become the first camera's.

    Returns
    -------
    objects : list of bpy.types.Object
        In ``camera_set`` order.
    notes : list of str
        What the user should know: cameras whose size or pixel aspect differ from the
        scene's, cameras of the collection that the file does not hold.
    """
    scene = context.scene
    existing = _existing(scene)
    plans = []
    for cam in camera_set:
        obj = existing.get(cam.name)
        if obj is not None and obj.data.type != "PERSP":
            raise core.InputError(f"camera {obj.name!r} is not a perspective camera; delete it "
                                  "or set its lens type to Perspective before importing")
        plans.append((cam, obj, _plan(cam, obj)))
    coll = _collection(scene)
    objects = []
    with progress(context, len(plans)) as step:
        for index, (cam, obj, params) in enumerate(plans):
            if obj is None:
                obj = bpy.data.objects.new(cam.name, bpy.data.cameras.new(cam.name))
                coll.objects.link(obj)
            apply_camera_params(obj, scene, params)
            obj["primas_camera"] = cam.name
            obj["primas_index"] = index
            data = obj.data
            for key, value in zip(DISTORTION_KEYS, cam.dist, strict=True):
                data[key] = float(value)
            data["primas_K"] = cam.K.ravel().tolist()
            data["primas_R"] = cam.R.ravel().tolist()
            data["primas_t"] = cam.t.tolist()
            data["primas_size"] = [int(v) for v in cam.size]
            data["primas_pixel_aspect"] = [params["pixel_aspect_x"], params["pixel_aspect_y"]]
            objects.append(obj)
            step()
    first = plans[0][2]
    for key in _RENDER_KEYS:
        setattr(scene.render, key, first[key])
    if scene.camera is None:
        scene.camera = objects[0]
    notes = []
    differ = [f"{cam.name} ({cam.size[0]}×{cam.size[1]}, pixel aspect "
              f"{p['pixel_aspect_x']:g}:{p['pixel_aspect_y']:g})" for cam, _, p in plans
              if any(p[k] != first[k] for k in _RENDER_KEYS)]
    if differ:
        notes.append(f"the scene renders {first['resolution_x']}×{first['resolution_y']} "
                     f"(from {plans[0][0].name}), but {', '.join(differ)} differ: Blender "
                     "has one resolution per scene; use 'Scene Resolution from Camera' "
                     "before rendering through those")
    others = sorted(set(existing) - set(camera_set.names))
    if others:
        notes.append(f"left unchanged: {', '.join(others)} (in {COLLECTION} but not in the file)")
    return objects, notes


def imported_line(objects, path, camera_set) -> str:
    """The report of an import: how many cameras from which file, and their distortion."""
    lens = "with lens distortion kept as custom properties (Blender renders none)" \
        if any(np.any(c.dist) for c in camera_set) else "without lens distortion"
    return f"{len(objects)} camera(s) from {bpy.path.basename(path)} in {COLLECTION!r}, {lens}"


def use_camera_render(scene, obj) -> None:
    """Set the scene's resolution and pixel aspect to those ``obj`` was calibrated for."""
    for key, value in _render_settings(obj, scene).items():
        setattr(scene.render, key, value)


# --- operators and panel ----------------------------------------------------------------------


class PRIMAS_OT_import_calibration(ImportHelper, bpy.types.Operator):
    """Create or update one Blender camera per camera of a calibration file (TOML)"""

    bl_idname = "primas.import_calibration"
    bl_label = "Import Calibration"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".toml"
    filter_glob: StringProperty(default="*.toml", options={"HIDDEN"})

    def execute(self, context):
        path = bpy.path.abspath(self.filepath)
        try:
            camera_set = load_calibration(path)
            objects, notes = build_cameras(context, camera_set)
        except (core.PrimasError, OSError) as exc:
            self.report({"ERROR"}, f"cannot import calibration {path}: {exc}")
            return {"CANCELLED"}
        set_current_calibration(context.scene, path, camera_set)
        for note in notes:
            self.report({"WARNING"}, note)
        self.report({"INFO"}, imported_line(objects, path, camera_set))
        return {"FINISHED"}


class PRIMAS_OT_export_calibration(ExportHelper, bpy.types.Operator):
    """Write the scene's (or the selected) cameras to a calibration file (TOML)"""

    bl_idname = "primas.export_calibration"
    bl_label = "Export Calibration"

    filename_ext = ".toml"
    filter_glob: StringProperty(default="*.toml", options={"HIDDEN"})
    use_selection: BoolProperty(name="Selected Only", default=False,
                                description="Export only the selected cameras")

    def execute(self, context):
        path = bpy.path.abspath(self.filepath)
        objects = camera_objects(context, selected_only=self.use_selection)
        if not self.use_selection:
            skipped = [o.name for o in objects if o.data.type != "PERSP"]
            objects = [o for o in objects if o.data.type == "PERSP"]
            if skipped:
                self.report({"WARNING"}, f"skipped non-perspective camera(s) {', '.join(skipped)}")
        try:
            camera_set = export_camera_set(context, objects)
            save_calibration(path, camera_set)
        except (core.PrimasError, OSError) as exc:
            self.report({"ERROR"}, f"cannot export calibration to {path}: {exc}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"{len(camera_set)} camera(s) written to {path}")
        return {"FINISHED"}


class PRIMAS_OT_use_camera_resolution(bpy.types.Operator):
    """Set the scene's resolution and pixel aspect to those this camera was calibrated for"""

    bl_idname = "primas.use_camera_resolution"
    bl_label = "Scene Resolution from Camera"
    bl_options = {"REGISTER", "UNDO"}

    camera: StringProperty(name="Camera", description="Camera object (default: the active one)")

    def execute(self, context):
        obj = bpy.data.objects.get(self.camera) if self.camera else context.active_object
        if obj is None or obj.type != "CAMERA":
            self.report({"ERROR"}, f"no camera object {self.camera!r}; select a camera")
            return {"CANCELLED"}
        use_camera_render(context.scene, obj)
        r = context.scene.render
        self.report({"INFO"}, f"scene resolution {r.resolution_x}×{r.resolution_y} from "
                              f"{obj.name}")
        return {"FINISHED"}


class PRIMAS_PT_cameras(bpy.types.Panel):
    bl_label = "Cameras"
    bl_idname = "PRIMAS_PT_cameras"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "PRIMAS"

    def draw(self, context):
        layout = self.layout
        row = layout.row(align=True)
        row.operator(PRIMAS_OT_import_calibration.bl_idname, icon="IMPORT")
        row.operator(PRIMAS_OT_export_calibration.bl_idname, icon="EXPORT")
        coll = bpy.data.collections.get(COLLECTION)
        cams = [o for o in coll.objects if o.type == "CAMERA"] if coll else []
        if not cams:
            layout.label(text="Import a calibration to create its cameras", icon="INFO")
            return
        render = context.scene.render
        for obj in camera_objects_of(cams):
            box = layout.box()
            row = box.row()
            w, h = obj.data.get("primas_size", (render.resolution_x, render.resolution_y))
            row.label(text=f"{calibrated_name(obj)}  {w}×{h}", icon="CAMERA_DATA")
            if (w, h) != (render.resolution_x, render.resolution_y):
                op = row.operator(PRIMAS_OT_use_camera_resolution.bl_idname, text="",
                                  icon="ERROR")
                op.camera = obj.name
            col = box.column(align=True)
            for key in DISTORTION_KEYS:
                if key in obj.data:
                    col.prop(obj.data, f'["{key}"]', text=key.removeprefix("primas_"))
        layout.label(text="Blender renders no lens distortion:", icon="INFO")
        layout.label(text="k1 k2 p1 p2 k3 are kept as custom")
        layout.label(text="properties and exported with the cameras")


def camera_objects_of(objects) -> list:
    """``objects`` in import order (``primas_index``), others after them by name."""
    return sorted(objects, key=lambda o: (0, int(o["primas_index"]), o.name)
                  if "primas_index" in o else (1, 0, o.name))


CLASSES = (PRIMAS_OT_import_calibration, PRIMAS_OT_export_calibration,
           PRIMAS_OT_use_camera_resolution, PRIMAS_PT_cameras)
