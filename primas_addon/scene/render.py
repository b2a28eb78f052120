"""Render a synthetic capture scene like a mocap sensor, with its ground truth.

Settings (:func:`sensor_settings`; measured in ``docs/render-settings.md``): Cycles on the
CPU, ``samples`` per pixel with adaptive sampling, denoising and light bounces off, the
sampling seed ``seed + frame`` (a new noise pattern every frame), a box pixel filter 1 px
wide (a pixel's value is the fraction of its area the markers cover, quantised to
``1/samples``), view transform ``Raw`` with no dither (linear, no tone curve), persistent
data, 16-bit grey PNG. Markers emit ``brightness`` (< 1) so full coverage stays below
clipping.

Output of :func:`render_scene` in ``DIR``:

* ``scene.toml`` — the description (defaults and object frame runs written out);
* ``calibration.toml`` — the cameras read back from Blender (the ground truth, with the
  distortion applied to the images);
* ``markers.csv`` — ``frame,marker,x,y,z`` (metres): every marker centre at every frame of
  its object's run;
* ``image_truth.csv`` (unless ``truth_2d=False``) — per rendered frame and camera, each marker image's true centre,
  semi-axes, hidden fraction and crowding (``core.synth.image_truth``);
* ``CAMERA/NNNNNN.png`` — the images (frame number, 6 digits);
* ``render.json`` — written last: frames, cameras, seconds per camera-frame. A directory
  without it is an interrupted render (each image is renamed into place only when complete).
"""

import contextlib
import json
import os
import sys
import time
from pathlib import Path

import bpy
import cv2
import numpy as np

from ... import core
from ...core.errors import InputError
from ...core.formats.calibration_toml import save_calibration
from ...core.formats.files import atomic_write
from ...core.synth import scene as core_scene
from ...core.synth.image_truth import image_truth, write_image_truth
from ...core.synth.lens import apply_distortion, distortion_maps, padded_camera
from ...core.synth.sphere_image import sphere_images_box
from .build import blender_calibration, build_scene


def sensor_settings(bscene, *, samples: int, seed: int = 0) -> None:
    """Cycles CPU, sensor-like: see the module docstring."""
    bscene.render.engine = "CYCLES"
    cyc = bscene.cycles
    cyc.device = "CPU"
    cyc.samples = int(samples)
    cyc.use_adaptive_sampling = False
    cyc.use_denoising = False
    cyc.use_animated_seed = False
    cyc.seed = int(seed)
    cyc.pixel_filter_type = "BOX"
    cyc.filter_width = 1.0
    cyc.max_bounces = 0
    cyc.caustics_reflective = cyc.caustics_refractive = False
    bscene.render.use_motion_blur = False
    bscene.render.film_transparent = False
    bscene.render.use_persistent_data = True
    bscene.render.dither_intensity = 0.0
    bscene.display_settings.display_device = "sRGB"
    bscene.view_settings.view_transform = "Raw"
    bscene.view_settings.look = "None"
    bscene.view_settings.exposure = 0.0
    bscene.view_settings.gamma = 1.0
    bscene.render.use_compositing = False
    bscene.render.use_sequencer = False
    img = bscene.render.image_settings
    img.file_format = "PNG"
    img.color_mode = "BW"
    img.color_depth = "16"


@contextlib.contextmanager
def _quiet_stdout():
    """Silence Blender's own "Saved: ..." line (written by C code to file descriptor 1)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def _set_border(bscene, box) -> None:
    """Render only ``box`` (pixels ``x0, y0, x1, y1`` of the render, y down): the rest of the
    image holds no emitter, so it is exactly black; pixels inside are sampled as without it."""
    render = bscene.render
    w = render.resolution_x * render.resolution_percentage // 100
    h = render.resolution_y * render.resolution_percentage // 100
    x0, y0, x1, y1 = box
    render.use_border, render.use_crop_to_border = True, False
    render.border_min_x, render.border_max_x = max(0.0, (x0 - 1) / w), min(1.0, (x1 + 1) / w)
    render.border_min_y, render.border_max_y = max(0.0, 1 - (y1 + 1) / h), min(1.0, 1 - (y0 - 1) / h)


def _render_one(bscene, path: Path, maps, box, size) -> None:
    """One image: rendered inside ``box`` (None: black without rendering), then distorted."""
    tmp = path.with_name(f".{path.stem}.tmp.png")
    if box is None:
        raw = np.zeros((size[1], size[0]), np.uint16)
    else:
        _set_border(bscene, box)
        bscene.render.filepath = str(tmp)
        with _quiet_stdout():
            bpy.ops.render.render(write_still=True, scene=bscene.name)
        raw = None
    if maps is not None or raw is not None:
        if raw is None:
            raw = cv2.imread(str(tmp), cv2.IMREAD_UNCHANGED)
            if raw is None:
                raise InputError(f"Blender wrote no readable image at {tmp}")
        out = raw if maps is None else apply_distortion(raw, maps)
        if not cv2.imwrite(str(tmp), np.clip(np.rint(out), 0, 65535).astype(np.uint16)):
            raise InputError(f"could not write {tmp}")
    os.replace(tmp, path)


def _frame_markers(motions, frame):
    parts = [(m.markers[frame - o.start], np.full(len(m.names), m.radius))
             for o, m in motions if frame in o.frame_range]
    if not parts:
        return np.zeros((0, 3)), np.zeros(0)
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def _render_frames(bs, built, desc, shots, out, maps, times, progress, crop):
    names = [c.name for c in built["truth"]]
    objects = dict(zip(names, built["cameras"], strict=True))  # Blender may rename objects
    ideal = {c.name: padded_camera(c, built["padding"], built["oversample"])
             for c in built["truth"]}
    done, total = 0, sum(len(fs) for fs in shots.values())
    by_frame: dict = {}
    for name, fs in shots.items():
        for f in fs:
            by_frame.setdefault(f, []).append(name)
    for frame in sorted(by_frame):
        bs.frame_set(frame)
        bs.cycles.seed = desc.seed + frame
        X, r = _frame_markers(built["motions"], frame)
        for name in by_frame[frame]:
            cam = ideal[name]
            box = sphere_images_box(cam, X, r) if crop else (0, 0, *cam.size)
            bs.camera = objects[name]
            t0 = time.perf_counter()
            _render_one(bs, out / name / f"{frame:06d}.png", maps[name], box, cam.size)
            times.append(time.perf_counter() - t0)
            done += 1
            if progress is not None:
                progress(done, total)
    bs.render.use_border = False


def render_scene(desc, out_dir, *, cameras=None, frames=None, samples=None, progress=None,
                 bscene=None, crop: bool = True, shots=None, truth_2d: bool = True) -> dict:
    """Build ``desc`` (a ``core.synth.scene.Scene`` or a path to its TOML) and render it.

    Parameters
    ----------
    desc : core.synth.scene.Scene or path
    out_dir : path
        Created if needed; existing images of the same names are replaced.
    cameras : sequence of str, optional
        Render only these cameras (default all).
    frames : iterable of int, optional
        Render only these frames (default ``frame_start .. frame_end``).
    samples : int, optional
        Override the description's samples per pixel.
    progress : callable, optional
        ``progress(done, total)`` after every image.
    bscene : bpy.types.Scene, optional
        Build into this (empty) scene instead of a new one.
    crop : bool
        Render only the box around the markers' images (``core.synth.sphere_image.sphere_images_box``;
        nothing else emits, so the rest is exactly black and the pixels inside are sampled
        exactly as in a full render), and skip images no marker reaches.
    shots : dict, optional
        Camera name → the frames to render for it (instead of every camera of ``cameras``
        at every frame of ``frames``): one build for recordings that only some cameras
        need (the plate poses filling each camera's view).
    truth_2d : bool
        Write ``image_truth.csv`` (costs ~20 ms per image).

    Returns
    -------
    dict
        The ``render.json`` summary plus ``"blender_scene"`` (the scene's name).
    """
    if isinstance(desc, (str, os.PathLike)):
        desc = core_scene.load_scene(desc)
    names = core_scene.scene_cameras(desc).names
    if shots is not None:
        if cameras is not None or frames is not None:
            raise InputError("give shots, or cameras and frames, not both")
        shots = {name: list(fs) for name, fs in shots.items()}
    else:
        wanted = names if cameras is None else list(cameras)
        every = list(range(desc.frame_start, desc.frame_end + 1) if frames is None else frames)
        shots = {name: every for name in wanted}
    wanted = list(shots)
    missing = [c for c in wanted if c not in names]
    if missing:
        raise InputError(f"no camera(s) {', '.join(missing)} in scene {desc.name!r}; it has "
                         f"{', '.join(names)}")
    frame_list = sorted({f for fs in shots.values() for f in fs})
    bad = [f for f in frame_list if not desc.frame_start <= f <= desc.frame_end]
    if bad:
        raise InputError(f"frames {bad[:5]} are outside the scene's {desc.frame_start}.."
                         f"{desc.frame_end}")
    window = bpy.context.window
    if window is None and bscene != bpy.context.scene:
        raise InputError("no Blender window: animation is evaluated for the window's scene "
                         "only; pass bscene=bpy.context.scene")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "render.json").unlink(missing_ok=True)  # its absence marks an unfinished render
    built = build_scene(desc, bscene)
    bs = built["scene"]
    oversample = built["oversample"]
    samples = samples or desc.samples
    sensor_settings(bs, samples=max(1, round(samples / oversample**2)), seed=desc.seed)
    core_scene.save_scene(out / "scene.toml", desc)
    calibration = blender_calibration(bs, built["cameras"], built["truth"])
    save_calibration(out / "calibration.toml", calibration)
    core_scene.write_markers_csv(out / "markers.csv", built["motions"])
    shot = core.CameraSet(tuple(c for c in calibration if c.name in wanted), calibration.metadata)
    if truth_2d:
        parts = [image_truth(built["motions"], core.CameraSet((cam,), shot.metadata),
                             shots[cam.name]) for cam in shot]
        write_image_truth(out / "image_truth.csv",
                          {k: np.concatenate([p[k] for p in parts]) for k in parts[0]})
    else:
        (out / "image_truth.csv").unlink(missing_ok=True)

    padding = built["padding"]
    maps = {c.name: (distortion_maps(c, padding, oversample) if any(padding) else None)
            for c in built["truth"] if c.name in wanted}
    for name in wanted:
        (out / name).mkdir(exist_ok=True)
    times: list = []
    shown = window.scene if window is not None else None
    if window is not None:  # animation is evaluated for the window's scene only
        window.scene = bs
    try:
        _render_frames(bs, built, desc, shots, out, maps, times, progress, crop)
    finally:
        if window is not None and shown is not None and shown != bs:
            window.scene = shown
    frames_of = ({} if all(fs == frame_list for fs in shots.values())
                 else {"shots": {c: list(fs) for c, fs in shots.items()}})
    summary = dict(scene=desc.name, cameras=wanted, frames=frame_list, **frames_of,
                   samples=int(samples), render_samples=int(bs.cycles.samples),
                   oversample=int(oversample), padding=list(padding), crop=bool(crop),
                   seconds_per_image=float(np.median(times)) if times else 0.0,
                   seconds=float(np.sum(times)), blender=bpy.app.version_string)
    with atomic_write(out / "render.json") as f:
        json.dump(summary, f, indent=1)
    return dict(summary, blender_scene=bs.name)
