"""The Rotor panel: ``primas rotor`` from Blender (wind-turbine rotor motion).

``primas.rotor_analysis`` gathers the panel's settings and calls
:func:`core.rotor.pipeline.rotor_analysis` — the function the command runs — which writes
``angles.csv``, ``stations.csv``, ``peaks.csv``, ``report.md`` and the figures to the output
folder. The operator reports the summary (rotor speed, mean flap per blade, notes) in
Blender's UI, keeps the key figures for the panel (:func:`rotor_figures`, stored as JSON in
``scene.primas_rotor.figures``) and optionally keys the angles as F-curves of custom
properties on an empty "PRIMAS Rotor" at the hub (:func:`key_angles`; a gap is a frame
without a key). Errors of the analysis (``core.PrimasError``) are reported, nothing changes.
"""

import json

import bpy
import numpy as np
from bpy.props import (
    BoolProperty,
    FloatProperty,
    FloatVectorProperty,
    PointerProperty,
    StringProperty,
)

from .. import core
from ..core.rotor.pipeline import parse_orders, rotor_analysis
from . import bake
from .progress import progress

EMPTY = "PRIMAS Rotor"


def rotor_figures(run) -> dict:
    """The key figures of a :class:`core.rotor.pipeline.RotorRun` the panel shows (JSON-storable)."""
    res = run.result
    flap = res.flap_deg
    blades = []
    for b, mean in enumerate(run.mean_flap_deg()):
        x = flap[:, b]
        peaks = run.peaks[b] or []
        blades.append({
            "mean_flap_deg": None if np.isnan(mean) else mean,
            "flap_std_deg": float(np.std(x[np.isfinite(x)])) if np.isfinite(x).any() else None,
            "gaps": float(np.mean(~np.isfinite(x))),
            "peaks": [{"order": int(p.order), "frequency_hz": float(p.frequency),
                       "amplitude_deg": float(p.amplitude)} for p in peaks]})
    return {"rotation_hz": float(res.rotation_hz), "frames": int(len(run.frames)),
            "rate": run.rate, "blades": blades, "notes": [str(n) for n in run.notes],
            "report": str(run.paths["report"])}


def figure_lines(figures: dict) -> list[tuple[str, str]]:
    """The panel's lines ``(text, icon)`` for :func:`rotor_figures`."""
    if not figures:
        return []
    hz = figures["rotation_hz"]
    lines = [(f"{figures['frames']} frames at {figures['rate']:g} Hz; rotor {hz:.4f} Hz "
              f"({60 * hz:.1f} rpm)", "INFO")]
    for b, blade in enumerate(figures["blades"]):
        if blade["mean_flap_deg"] is None:
            lines.append((f"blade {b + 1}: never identified", "ERROR"))
            continue
        text = (f"blade {b + 1}: flap {blade['mean_flap_deg']:.3f}° ± "
                f"{blade['flap_std_deg']:.3f}°, gaps {blade['gaps']:.1%}")
        if blade["peaks"]:
            text += "; " + ", ".join(f"{p['order']}P {p['amplitude_deg']:.3f}°"
                                     for p in blade["peaks"])
        lines.append((text, "FORCE_WIND"))
    lines += [(n, "ERROR") for n in figures["notes"]]
    lines.append((f"report: {figures['report']}", "FILE_TEXT"))
    return lines


def key_angles(scene, run):
    """Key the angles of ``run`` on the empty :data:`EMPTY` (created at the mean hub centre
    if absent): custom properties ``azimuth_deg`` and ``flap_deg_b``, ``lead_lag_deg_b``,
    ``torsion_deg_b`` per blade ``b`` (from 1), one key per frame of the input (its frame
    numbers), none in a gap. Returns the empty."""
    res = run.result
    obj = bpy.data.objects.get(EMPTY)
    if obj is None:
        obj = bpy.data.objects.new(EMPTY, None)
        scene.collection.objects.link(obj)
    centre = res.centre[np.all(np.isfinite(res.centre), axis=1)]
    if len(centre):
        obj.location = centre.mean(axis=0)
    series = {"azimuth_deg": res.azimuth_deg}
    for b in range(res.n_blades):
        for name, values in (("flap_deg", res.flap_deg), ("lead_lag_deg", res.lead_lag_deg),
                             ("torsion_deg", res.torsion_deg)):
            series[f"{name}_{b + 1}"] = values[:, b]
    bag = bake.assign_action(obj, bake.new_action(f"{EMPTY} angles"))
    frames = np.asarray(run.frames, dtype=np.float64)
    for key, values in series.items():
        obj[key] = 0.0
        keep = np.isfinite(values)
        bake.add_fcurve(bag, f'["{key}"]', 0, frames[keep], values[keep])
    return obj


def show_run(scene, run) -> None:
    """Keep the key figures of ``run`` for the panel (``scene.primas_rotor.figures``) and,
    when the panel asks for it, key its angles (:func:`key_angles`)."""
    props = scene.primas_rotor
    props.figures = json.dumps(rotor_figures(run))
    if props.key_angles:
        key_angles(scene, run)


class PRIMAS_PG_rotor(bpy.types.PropertyGroup):
    """The Rotor panel's settings (``scene.primas_rotor``)"""

    input: StringProperty(name="Input", subtype="FILE_PATH", description=(
        "Rendered scene folder, 2-D observations CSV (frame,camera,x,y) or C3D/TRC of 3-D "
        "markers"))
    calibration: StringProperty(name="Calibration", subtype="FILE_PATH",
                                description="Camera calibration TOML (needed for 2-D input)")
    rotor: StringProperty(name="Rotor Scene", subtype="FILE_PATH", description=(
        "Scene TOML with the rotor object (empty: the folder's scene.toml, else the default "
        "rotor)"))
    output: StringProperty(name="Output", subtype="DIR_PATH",
                           description="Folder for angles.csv, peaks.csv, report.md, figures")
    rate: FloatProperty(name="Rate", min=0.0, description=(
        "Frames per second (0: the C3D's, else the scene's)"))
    method: StringProperty(name="Centre Method", default="weighted",
                           description="Centre estimator for rendered images")
    orders: StringProperty(name="Harmonics", default="1,2,3,4",
                           description="Harmonic orders to mark (comma-separated)")
    up: FloatVectorProperty(name="Up", size=3, default=(0.0, 0.0, 1.0), description=(
        "The world's up direction, the azimuth's zero"))
    plots: BoolProperty(name="Figures", default=True, description="Write figs. 8 and 9")
    key_angles: BoolProperty(name="Key Angles", default=True, description=(
        f"Key the angles as F-curves of custom properties on the empty '{EMPTY}'"))
    figures: StringProperty(options={"HIDDEN"})

    @classmethod
    def register(cls):
        bpy.types.Scene.primas_rotor = PointerProperty(type=cls)

    @classmethod
    def unregister(cls):
        del bpy.types.Scene.primas_rotor

    def arguments(self) -> tuple:
        """``(input, output)`` and the keywords of :func:`core.rotor.pipeline.rotor_analysis`."""
        path = bpy.path.abspath

        def optional(value):
            return path(value) if value.strip() else None

        if not self.output.strip():
            raise core.InputError("no output folder: give the folder to write the analysis to")
        return (path(self.input), path(self.output)), dict(
            calibration=optional(self.calibration), rotor=optional(self.rotor),
            rate=self.rate or None, method=self.method.strip() or "weighted",
            orders=parse_orders(self.orders), up=tuple(self.up), plots=self.plots)


class PRIMAS_OT_rotor_analysis(bpy.types.Operator):
    """Rotor axis, azimuth, flap, lead-lag and torsion per blade and their spectra (primas rotor)"""

    bl_idname = "primas.rotor_analysis"
    bl_label = "Analyse Rotor"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        props = context.scene.primas_rotor
        with progress(context, 1) as step:
            try:
                (src, out), options = props.arguments()
                run = rotor_analysis(src, out, **options)
            except (core.PrimasError, OSError) as exc:
                self.report({"ERROR"}, f"rotor analysis failed: {exc}")
                return {"CANCELLED"}
            step()
        show_run(context.scene, run)
        for note in run.notes:
            self.report({"WARNING"}, note)
        self.report({"INFO"}, f"{run.summary()}; wrote {run.paths['report']}")
        return {"FINISHED"}


class PRIMAS_PT_rotor(bpy.types.Panel):
    bl_label = "Rotor"
    bl_idname = "PRIMAS_PT_rotor"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "PRIMAS"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        props = context.scene.primas_rotor
        for name in ("input", "calibration", "rotor", "output"):
            layout.prop(props, name)
        col = layout.column()
        for name in ("rate", "method", "orders", "up", "plots", "key_angles"):
            col.prop(props, name)
        layout.operator(PRIMAS_OT_rotor_analysis.bl_idname, icon="PLAY")
        figures = json.loads(props.figures) if props.figures else {}
        if figures:
            box = layout.box()
            for text, icon in figure_lines(figures):
                box.label(text=text, icon=icon)


CLASSES = (PRIMAS_PG_rotor, PRIMAS_OT_rotor_analysis, PRIMAS_PT_rotor)
