"""The Blender parts of ``primas demo``: render the capture session, write ``capture.blend``.

:func:`render_session` renders the session with ``scene.render.render_scene``: every camera
at every frame of the wand, L-frame and performance recordings, and each camera's own plate
poses (the poses that fill its view; the other cameras' images of them are not needed, so
they are not rendered). :func:`write_capture_blend` builds a fresh Blender file with the
calibrated cameras, the labelled markers, the figure's original animation and the armature
solved from the markers beside it.
"""

import os
from pathlib import Path

import bpy
import numpy as np

from ..core.camera.blender import camera_to_blender
from ..core.demo.setup import plate_frames
from ..core.take import Take
from . import bake
from .importer import build_take, set_scene_rate
from .rig import build_figure_armature
from .scene.cameras import apply_camera_params
from .scene.render import render_scene


def render_session(desc, out_dir, *, progress=None, truth_2d: bool = False) -> dict:
    """Render ``desc`` (a ``core.synth.scene.Scene``) into ``out_dir`` in one build.

    Every camera renders every frame of the recordings other than the plate, and its own
    plate poses. Returns the ``render.json`` summary; ``progress(done, total)`` is called
    after every image; ``truth_2d`` writes ``image_truth.csv`` too.
    """
    plates = plate_frames(desc)
    plate_runs = {f for o in desc.objects if o.type == "plate" for f in o.frame_range}
    shared = [f for f in range(desc.frame_start, desc.frame_end + 1) if f not in plate_runs]
    shots = {name: sorted(set(frames) | set(shared)) for name, frames in plates.items()}
    bscene = bpy.data.scenes.new(f"{desc.name} render")
    try:
        return render_scene(desc, out_dir, shots=shots, progress=progress, bscene=bscene,
                            truth_2d=truth_2d)
    finally:
        _remove_scene(bscene)


def _remove_scene(bscene):
    """Delete a built scene and what only it used (so repeated builds do not pile up)."""
    for col in list(bscene.collection.children_recursive):
        for obj in list(col.objects):
            bpy.data.objects.remove(obj)
        bpy.data.collections.remove(col)
    bpy.data.scenes.remove(bscene)
    bpy.data.orphans_purge(do_recursive=True)


def _add_cameras(bscene, cameras, collection):
    for cam in cameras:
        params = camera_to_blender(cam, sensor_width=36.0, sensor_fit="HORIZONTAL",
                                   ignore_distortion=True)
        data = bpy.data.cameras.new(cam.name)
        obj = bpy.data.objects.new(cam.name, data)
        obj["primas_calibrated"] = True
        collection.objects.link(obj)
        apply_camera_params(obj, bscene, params)
    return collection


def write_capture_blend(path, *, cameras, take: Take, figure, truth_transforms, solution,
                        rate: float) -> Path:
    """Write ``path`` (a .blend): calibrated cameras, markers, original and solved armatures.

    Parameters
    ----------
    cameras : core.CameraSet
        The calibration (L-frame world).
    take : core.take.Take
        The labelled markers (frames 1..F).
    figure : core.rig.figure.Figure
    truth_transforms : (F, S, 4, 4) array_like
        The figure's original segment transforms over the take's frames (world).
    solution : core.rig.Solution
        Bones solved from the markers.
    rate : float
    """
    from ..core.rig import Skeleton, local_pose

    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    context = bpy.context
    bscene = context.scene
    bscene.name = "PRIMAS capture"
    set_scene_rate(bscene, rate)
    bscene.frame_start, bscene.frame_end = 1, take.n_frames
    cams = bpy.data.collections.new("Calibrated cameras")
    bscene.collection.children.link(cams)
    _add_cameras(bscene, cameras, cams)
    build_take(context, take, name="Markers")
    skeleton = Skeleton.from_figure(figure)
    frames = 1 + np.arange(take.n_frames)
    original = build_figure_armature(context, figure, "Original figure")
    rotations, location = local_pose(skeleton, truth_transforms)
    bake.bake_pose(original, figure.names, frames, np.roll(rotations, 1, axis=-1),
                   np.ones((take.n_frames, len(figure)), bool), location,
                   action_name="Original walk")
    solved = build_figure_armature(context, figure, "Solved figure")
    bake.bake_solution(solved, figure.names, frames, solution, action_name="Solved from markers")
    bscene.frame_set(1)
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp.blend")
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp), copy=True, compress=True)
    os.replace(tmp, path)
    return path
