"""Rendering synthetic capture scenes: seconds per camera-frame and centre accuracy.

Rows (``main()``):

* ``s/camera-frame WxH N spp`` — one camera rendering one frame of the built-in figure's walk
  (46 markers, black body) with the sensor settings, at 640 × 480 and 1280 × 1024, 16 and 64
  samples (2 frames after a warm-up frame). Baseline: Workbench (flat, AA 8) on the
  same frames — a fast engine with a 0.03–0.12 px centre bias (BLENDER-NOTES §4e). The
  value is the faster of the 2 (least disturbed on a shared machine); the figure also gives
  the median process CPU seconds (all threads) of both engines.
* ``s/camera-frame 640x480 16 spp render_scene`` — the same frames through ``render_scene``:
  the render border around the markers, the lens path (ideal render padded and oversampled
  2×, 4 samples per sub-pixel, remapped) and the PNG round trip; baseline the plain render.
* ``session 4 cameras x 100 frames`` — :func:`render_scene` of a 4-camera, 100-frame walk at
  640 × 480, 16 samples, with lens distortion. ``--quick`` (the default) renders 5 frames
  and multiplies by 20 (figure says so); ``--full`` renders all 100. Baseline: Workbench
  for the same images, extrapolated alike.
* ``centre rms px r=R px N spp`` — weighted-centroid error against the sphere-image centre
  (:mod:`core.synth.sphere_image`), 60 markers in 2 frames at 640 × 480; baseline: the same frames
  rendered by Workbench. ``--accuracy`` adds marker sizes 2 and 5 px and 16/64/256 samples.

Usage::

    .venv/bin/python benchmarks/bench_render.py [--full] [--accuracy]
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE.parent), str(HERE)]

from core.cli.render import blender  # noqa: E402
from core.synth.image_truth import rendered_centre_errors  # noqa: E402
from core.synth.scene import scene_from_dict  # noqa: E402

STAGE = "render"


def _scene(resolution, samples, objects, *, distortion=(0.0,), cameras=1, radius=0.02, seed=5):
    return scene_from_dict({
        "scene": {"name": "bench", "samples": samples, "seed": seed, "marker_radius": radius},
        "cameras": {"resolution": list(resolution), "distortion": list(distortion),
                    "ring": {"count": cameras}},
        "objects": objects,
    })


def _fresh(bpy):
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)


def _workbench(bscene):
    bscene.render.engine = "BLENDER_WORKBENCH"
    shading = bscene.display.shading
    shading.light = "FLAT"
    shading.color_type = "MATERIAL"
    bscene.display.render_aa = "8"


def _time_frames(bpy, bscene, frames, path):
    """Fastest wall-clock seconds of the frames after the first (a warm-up): on a shared
    machine the least disturbed one. Also the median process CPU seconds (all threads)."""
    wall, cpu = [], []
    for f in frames:
        bscene.frame_set(f)
        bscene.render.filepath = str(path)
        t0, c0 = time.perf_counter(), time.process_time()
        bpy.ops.render.render(write_still=True, scene=bscene.name)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return float(np.min(wall[1:])), float(np.median(cpu[1:]))


def _per_frame_rows(render, bpy, tmp):
    from primas_blender.primas_addon.scene.build import build_scene  # after blender()

    rows = []
    figure = [{"type": "figure", "frames": 3}]
    for resolution in ((640, 480), (1280, 1024)):
        for samples in (16, 64):
            _fresh(bpy)
            built = build_scene(_scene(resolution, samples, figure), bpy.context.scene)
            bs = built["scene"]
            render.sensor_settings(bs, samples=samples)
            cycles, cpu = _time_frames(bpy, bs, range(3), tmp / "c.png")
            _workbench(bs)
            wb, wb_cpu = _time_frames(bpy, bs, range(3), tmp / "w.png")
            rows.append(dict(stage=STAGE, figure=f"s/camera-frame {resolution[0]}x{resolution[1]} "
                             f"{samples} spp (CPU s {cpu:.2f} vs {wb_cpu:.2f})", value=cycles,
                             baseline=wb, ratio=cycles / wb, unit="s"))
    plain = rows[0]["value"]
    _fresh(bpy)
    out = tmp / "distorted"
    summary = render.render_scene(_scene((640, 480), 16, figure, distortion=(-0.12, 0.04)), out,
                                  bscene=bpy.context.scene)
    rows.append(dict(stage=STAGE, figure="s/camera-frame 640x480 16 spp render_scene (border crop, distorted, 2x)",
                     value=summary["seconds_per_image"], baseline=plain,
                     ratio=summary["seconds_per_image"] / plain, unit="s"))
    return rows


def _session_row(render, bpy, tmp, full):
    frames = 100 if full else 5
    desc = _scene((640, 480), 16, [{"type": "figure", "frames": 100}], cameras=4,
                  distortion=(-0.12, 0.04))
    _fresh(bpy)
    t0 = time.perf_counter()
    render.render_scene(desc, tmp / "session", frames=range(frames), bscene=bpy.context.scene)
    seconds = (time.perf_counter() - t0) * 100 / frames
    bs = bpy.context.scene
    _workbench(bs)
    t0 = time.perf_counter()
    for f in range(frames):
        bs.frame_set(f)
        for cam in (o for o in bs.objects if o.type == "CAMERA"):
            bs.camera = cam
            bs.render.filepath = str(tmp / "wb.png")
            bpy.ops.render.render(write_still=True, scene=bs.name)
    wb = (time.perf_counter() - t0) * 100 / frames
    note = "" if full else " (5 frames rendered, x20)"
    return [dict(stage=STAGE, figure=f"session 4 cameras x 100 frames 640x480 16 spp{note}",
                 value=seconds, baseline=wb, ratio=seconds / wb, unit="s")]


def _accuracy_rows(render, bpy, tmp, sizes, sample_counts):
    rows = []
    fx = 4.0 * 640 / 4.8
    for size_px in sizes:
        radius = size_px * 5.0 / fx  # image radius at the ring's 5 m
        scatter = [{"type": "scatter", "count": 60, "frames": 2, "extent": [2.4, 2.4, 1.2]}]
        for samples in sample_counts:
            desc = _scene((640, 480), samples, scatter, radius=radius, seed=9)
            _fresh(bpy)
            out = tmp / f"acc{size_px}_{samples}"
            summary = render.render_scene(desc, out, bscene=bpy.context.scene)
            err, _ = rendered_centre_errors(out, min_radius_px=0.9 * size_px)
            bs = bpy.context.scene
            _workbench(bs)
            for f in summary["frames"]:
                bs.frame_set(f)
                bs.render.filepath = str(out / "cam0" / f"{f:06d}.png")
                bpy.ops.render.render(write_still=True, scene=bs.name)
            wb, _ = rendered_centre_errors(out, min_radius_px=0.9 * size_px)
            rms = float(np.sqrt(np.mean(np.sum(err**2, axis=1))))
            rms_wb = float(np.sqrt(np.mean(np.sum(wb**2, axis=1))))
            bias = float(np.linalg.norm(err.mean(axis=0)))
            rows.append(dict(stage=STAGE, figure=f"centre rms px r={size_px} px {samples} spp "
                             f"({len(err)} blobs, bias {bias:.4f}, {summary['seconds_per_image']:.2f}"
                             f" s/frame)", value=rms, baseline=rms_wb, ratio=rms / rms_wb,
                             unit="px"))
    return rows


def main(full: bool = False, accuracy: bool = False) -> list[dict]:
    blender()  # bpy and the add-on (primas_blender), or a message saying what is missing
    import bpy

    from primas_blender.primas_addon.scene import render

    with tempfile.TemporaryDirectory(prefix="bench_render_") as d:
        tmp = Path(d)
        rows = _per_frame_rows(render, bpy, tmp)
        rows += _session_row(render, bpy, tmp, full)
        if accuracy:
            rows += _accuracy_rows(render, bpy, tmp, (2, 3, 5), (16, 64, 256))
        else:
            rows += _accuracy_rows(render, bpy, tmp, (3,), (16, 64))
    return rows


if __name__ == "__main__":
    from run_all import format_table

    table = main(full="--full" in sys.argv, accuracy="--accuracy" in sys.argv)
    print(format_table(table))
