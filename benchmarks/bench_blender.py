"""Headless Blender: bulk marker import and bulk armature baking beside per-frame
``keyframe_insert``, and the vectorised bone solve beside a frame-by-frame one.

Rows (``dict(stage, figure, value, baseline, ratio, unit)``):

* import: a 10 000-frame × 40-marker C3D read by ``core`` and built as empties with bulk
  keys (``primas_addon.importer.build_take``; goal < 5 s), beside setting ``location`` and
  calling ``keyframe_insert`` per frame per marker. The baseline runs on ``BASELINE_FRAMES``
  (1000) frames and is scaled linearly to 10 000 (it would take minutes). That is a lower
  bound: ``keyframe_insert`` gets slower as the curve grows (measured: the linear estimate
  from 1000 frames is 4.3× the one from 250), so the true ratio is smaller still.
* bake: a 20-bone armature keyed over 10 000 frames (``rotation_quaternion`` for every bone,
  ``location`` for the root; ``primas_addon.bake.bake_pose``; goal < 10 s), beside per-frame
  ``keyframe_insert``, scaled the same way.
* solve: ``core.rig.solve`` of the built-in figure's walk (22 bones, 46 markers) over
  10 000 frames, beside calling it one frame at a time (on 200 frames, scaled).

Usage: ``.venv/bin/python benchmarks/bench_blender.py`` (about 15 s).
"""

from __future__ import annotations

import importlib.util
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FRAMES = 10_000
MARKERS = 40
BONES = 20
BASELINE_FRAMES = 1000


def _extension():
    """bpy and the add-on's modules imported from the checkout (nothing registered)."""
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="primas-bench-"))
    import bpy

    name = "primas_bench_ext"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            name, ROOT / "__init__.py", submodule_search_locations=[str(ROOT)])
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    importlib.import_module(f"{name}.primas_addon")
    return (bpy, sys.modules[f"{name}.primas_addon.importer"],
            sys.modules[f"{name}.primas_addon.bake"])


def _reset(bpy):
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    return bpy.context.scene


def _random_markers(frames):
    """(F, 40, 3) smooth trajectories with 2 % of the samples missing."""
    t = np.arange(frames) / 100.0
    rng = np.random.default_rng(7)
    base = rng.uniform(-1, 1, (MARKERS, 3)) + [0, 0, 1]
    xyz = base[None] + 0.3 * np.sin(t[:, None, None] * rng.uniform(1, 3, (MARKERS, 3)))
    xyz[rng.random((frames, MARKERS)) < 0.02] = np.nan  # 2 % gaps
    return xyz


def _bench_import(bpy, importer):
    from core.formats.markers3d import read_markers, write_markers
    from core.take import Take

    xyz = _random_markers(FRAMES)
    labels = [f"M{k:02d}" for k in range(MARKERS)]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "long.c3d"
        write_markers(path, Take(xyz=xyz, labels=labels, rate=100.0,
                                 metadata={"up_axis": "+Z"}))
        scene = _reset(bpy)
        start = time.perf_counter()
        take = read_markers(path)
        importer.build_take(bpy.context, take, name="long")
        ours = time.perf_counter() - start
    scene = _reset(bpy)
    valid = ~np.isnan(xyz[:BASELINE_FRAMES, :, 0])
    start = time.perf_counter()
    collection = bpy.data.collections.new("baseline")
    scene.collection.children.link(collection)
    for k, label in enumerate(labels):
        obj = bpy.data.objects.new(label, None)
        collection.objects.link(obj)
        for f in np.flatnonzero(valid[:, k]):
            obj.location = xyz[f, k]
            obj.keyframe_insert("location", frame=float(f + 1))
    baseline = (time.perf_counter() - start) * FRAMES / BASELINE_FRAMES
    return [dict(stage="blender import", figure=f"{FRAMES} frames x {MARKERS} markers (C3D)"
                 " [baseline: lower bound]",
                 value=ours, baseline=baseline, ratio=ours / baseline, unit="s"),
            dict(stage="blender import", figure="against the 5 s goal", value=ours,
                 baseline=5.0, ratio=ours / 5.0, unit="s")]


def _chain_armature(bpy, scene):
    data = bpy.data.armatures.new("chain")
    obj = bpy.data.objects.new("chain", data)
    scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    with bpy.context.temp_override(active_object=obj, object=obj):
        bpy.ops.object.mode_set(mode="EDIT")
        parent = None
        for i in range(BONES):
            bone = data.edit_bones.new(f"b{i:02d}")
            bone.head, bone.tail = (0, 0, 0.1 * i), (0, 0, 0.1 * (i + 1))
            bone.parent, bone.use_connect = parent, parent is not None
            parent = bone
        bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def _bench_bake(bpy, bake):
    from scipy.spatial.transform import Rotation

    t = np.arange(FRAMES) / 100.0
    rotvec = 0.4 * np.sin(t[:, None, None] * np.arange(1, BONES + 1)[None, :, None] * 0.3
                          + np.arange(3))
    q = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_quat().reshape(FRAMES, BONES, 4)
    wxyz = np.concatenate([q[..., 3:], q[..., :3]], axis=-1)
    location = np.stack([np.sin(t), np.cos(t), 0 * t], axis=1)
    frames = 1 + np.arange(FRAMES)
    scene = _reset(bpy)
    obj = _chain_armature(bpy, scene)
    names = [b.name for b in obj.data.bones]
    start = time.perf_counter()
    bake.bake_pose(obj, names, frames, wxyz, np.ones((FRAMES, BONES), bool), location)
    ours = time.perf_counter() - start
    scene = _reset(bpy)
    obj = _chain_armature(bpy, scene)
    bones = [obj.pose.bones[n] for n in names]
    for pb in bones:
        pb.rotation_mode = "QUATERNION"
    start = time.perf_counter()
    for f in range(BASELINE_FRAMES):
        for s, pb in enumerate(bones):
            pb.rotation_quaternion = wxyz[f, s]
            pb.keyframe_insert("rotation_quaternion", frame=float(f + 1))
        bones[0].location = location[f]
        bones[0].keyframe_insert("location", frame=float(f + 1))
    baseline = (time.perf_counter() - start) * FRAMES / BASELINE_FRAMES
    return [dict(stage="blender bake", figure=f"{BONES} bones x {FRAMES} frames [baseline: lower bound]",
                 value=ours,
                 baseline=baseline, ratio=ours / baseline, unit="s"),
            dict(stage="blender bake", figure="against the 10 s goal", value=ours,
                 baseline=10.0, ratio=ours / 10.0, unit="s")]


def _bench_solve():
    from core.rig import Skeleton, calibrate, load_mapping, solve
    from core.rig.figure import load_figure, static_pose
    from core.rig.markerset import load_markerset, markers_world
    from core.synth.gait import walk

    figure, markerset = load_figure(), load_markerset()
    xyz = markers_world(markerset, figure, walk(figure, frames=FRAMES).transforms)
    static = markers_world(markerset, figure, static_pose(figure).transforms)[0]
    cal = calibrate(load_mapping("primas_body"), Skeleton.from_figure(figure),
                    markerset.names, static)
    start = time.perf_counter()
    solve(cal, xyz)
    ours = time.perf_counter() - start
    few = 200
    start = time.perf_counter()
    for f in range(few):
        solve(cal, xyz[f:f + 1])
    baseline = (time.perf_counter() - start) * FRAMES / few
    return [dict(stage="rig solve", figure=f"{len(figure)} bones x {FRAMES} frames (core)",
                 value=ours, baseline=baseline, ratio=ours / baseline, unit="s")]


def main() -> list[dict]:
    bpy, importer, bake = _extension()
    return _bench_import(bpy, importer) + _bench_bake(bpy, bake) + _bench_solve()


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from run_all import format_table

    print(format_table(main()))
