"""``primas demo [--quick] --out DIR``: the whole system, from rendered pixels to a solved rig.

1. builds the capture session of ``assets/scenes/demo6.toml`` in headless Blender and
   renders it (plate, wand, L-frame and the figure's walk; :mod:`primas_addon.demo`);
2. detects the marker centres in every image (in the performance only whole marker images:
   a marker cut by the body or touching another image is dropped, :mod:`core.pipeline.shape`);
3. calibrates from the recordings alone: internal parameters from the plate, external ones
   and the scale from the wand, the floor from the L-frame;
4. matches, reconstructs, tracks and labels the walk;
5. solves the figure's bones from the markers;
6. scores everything against the scene's truth and writes, in ``DIR``: ``capture.blend``
   (calibrated cameras, markers, the original and the solved armature), ``take.c3d``,
   ``calibration.toml``, ``report.html``, ``summary.json`` and the renders (``renders/``).

``--quick`` is the small session the test suite runs (4 cameras, 3 plate poses per camera,
60 wand frames, 40 performance frames). Everything is written into a hidden work folder
beside ``DIR`` and moved into place only when every stage has succeeded; a failing or
interrupted run says which stage stopped and leaves ``DIR`` as it was.

Blender runs in this process through the ``bpy`` module, imported only in :func:`run`
(like ``primas render``), so ``core`` stays free of bpy.
"""

from __future__ import annotations

import importlib
import shutil
import signal
import sys
import threading
import time
from pathlib import Path

from ..errors import InputError, PrimasError

NAME = "demo"
HELP = "render a capture session and run the whole pipeline on it, scored against the truth"

BAR = 30


def add_arguments(parser) -> None:
    parser.add_argument("--out", default="out/demo", metavar="DIR",
                        help="output folder (default out/demo); replaced when the run succeeds")
    parser.add_argument("--quick", action="store_true",
                        help="the small session: 4 cameras, 3 plate poses, 60 wand frames, "
                             "40 performance frames")
    parser.add_argument("--fig3-samples", type=int, default=20, metavar="N",
                        help="disks per radius for the report's fig. 3 curves (default 20; "
                             "0 leaves them out)")
    parser.add_argument("--renders", metavar="DIR",
                        help="use the images of a previous run (its DIR/renders) instead of "
                             "rendering again; they must be of the same session")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


class _Progress:
    """One line per stage on stderr: ``[i/N] stage |####    | done/total  s``."""

    def __init__(self, stages, quiet: bool):
        self.stages, self.quiet = list(stages), quiet
        self.current, self.t_stage, self.seconds, self.shown = None, 0.0, {}, 0.0

    def start(self, name):
        self.current, self.t_stage = name, time.perf_counter()
        self.update(0, 0)

    def update(self, done, total):
        now = time.perf_counter()
        if self.quiet or (0 < done < total and now - self.shown < 0.5):
            return
        self.shown = now
        k = self.stages.index(self.current) + 1
        frac = done / total if total else 0.0
        bar = "#" * int(BAR * frac) + " " * (BAR - int(BAR * frac))
        count = f"{done}/{total}" if total else ""
        print(f"\r[{k}/{len(self.stages)}] {self.current:<12} |{bar}| {count:>11} "
              f"{time.perf_counter() - self.t_stage:6.1f} s", end="", file=sys.stderr, flush=True)

    def finish(self):
        self.seconds[self.current] = time.perf_counter() - self.t_stage
        if not self.quiet:
            print(file=sys.stderr, flush=True)


FIG3_RADII = {"quick": (1.0, 2.0, 4.0), "full": (1.0, 1.5, 2.0, 3.0, 4.0, 6.0)}
"""Marker radii (px) of the report's fig. 3 curves (each radius costs a few seconds)."""

STAGES = ("render", "detect", "calibrate", "reconstruct", "solve", "score", "fig3", "blend",
          "write")


def _addon_demo():
    from .render import PACKAGE, render_module

    render_module()  # loads the checkout as a package (imports bpy)
    return importlib.import_module(f"{PACKAGE}.primas_addon.demo")


def run(args) -> int:
    if args.fig3_samples < 0:
        raise InputError(f"--fig3-samples must be 0 or more; got {args.fig3_samples}")
    out = Path(args.out).resolve()
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file; give a folder")
    out.parent.mkdir(parents=True, exist_ok=True)
    work = out.parent / f".{out.name}.partial"
    if work.exists():
        shutil.rmtree(work)
    work.mkdir()
    progress = _Progress(STAGES, args.quiet)
    t0 = time.perf_counter()
    previous = _on_terminate()
    try:
        results = _pipeline(args, work, progress, t0)
    except KeyboardInterrupt:
        print(file=sys.stderr)
        print(f"primas demo: interrupted during stage {progress.current!r}; nothing was "
              f"written to {out} (the unfinished work is in {work}, not a result)",
              file=sys.stderr)
        return 130
    except Exception as exc:
        print(file=sys.stderr)
        what = str(exc) if isinstance(exc, PrimasError) else f"{type(exc).__name__}: {exc}"
        raise _StageError(f"stage {progress.current!r} failed: {what}; nothing was written "
                          f"to {out} (the unfinished work is in {work}, not a result)") from exc
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    renders = results["renders"]
    if renders.is_relative_to(out):  # --renders of the run being replaced: keep them
        renders.rename(work / "renders")
    if out.exists():
        old = out.parent / f".{out.name}.old"
        if old.exists():
            shutil.rmtree(old)
        out.rename(old)
        work.rename(out)
        shutil.rmtree(old)
    else:
        work.rename(out)
    _print_summary(results, out)
    return 0


def _on_terminate():
    """Make SIGTERM interrupt the run like Ctrl-C (main thread only); the old handler."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    return signal.signal(signal.SIGTERM, interrupt)


class _StageError(PrimasError):
    """A stage of the demo failed (the message names it)."""


def _pipeline(args, work: Path, progress: _Progress, t0: float) -> dict:
    import numpy as np

    from ..figure import load_figure
    from ..formats.calibration_toml import load_calibration, save_calibration
    from ..formats.markers3d import write_markers
    from ..markerset import load_markerset
    from ..pipeline import report, stages
    from ..rig import load_mapping
    from ..scene import object_motion, read_markers_csv, scene_cameras

    size = "quick" if args.quick else "full"
    scene = stages.demo_scene(quick=args.quick)
    figure, markerset = load_figure(), load_markerset()
    mapping = load_mapping("primas_body")
    progress.start("render")
    demo = _addon_demo()
    if args.renders:
        renders = _check_renders(Path(args.renders).resolve(), scene)
    else:
        renders = work / "renders"
        demo.render_session(scene, renders, progress=progress.update)
    progress.finish()

    progress.start("detect")
    names = list(scene_cameras(scene).names)
    plate_frames = stages.plate_frames(scene)
    runs = {o.type: o for o in scene.objects}
    tools = [f for t in ("wand", "lframe") for f in runs[t].frame_range]
    performance = list(runs["figure"].frame_range)
    shared = tools + performance
    total = sum(map(len, plate_frames.values())) + len(shared) * len(names)
    done = [0]

    def step(*_):
        done[0] += 1
        progress.update(done[0], total)

    level = stages.detection_threshold(scene)
    parts = [stages.detect_folder(renders, [n], fs, threshold=level, progress=step)
             for n, fs in plate_frames.items()]
    parts = [p.reorder_cameras(names) for p in parts]
    parts.append(stages.detect_folder(renders, names, tools, threshold=level, progress=step))
    parts.append(stages.detect_folder(renders, names, performance, threshold=level,
                                      whole_only=stages.full_level(scene), progress=step))
    obs = _merge(parts, names)
    progress.finish()

    progress.start("calibrate")
    truth_cams = load_calibration(renders / "calibration.toml")
    cal = stages.calibrate_session(obs, scene, [c.size for c in truth_cams])
    save_calibration(work / "calibration.toml", cal.cameras)
    progress.finish()

    progress.start("reconstruct")
    fig_obj = runs["figure"]
    rec = stages.reconstruct_take(cal.cameras, obs, fig_obj.frame_range, rate=scene.rate,
                                  markerset=markerset, figure=figure, progress=progress.update)
    write_markers(work / "take.c3d", rec.take)
    progress.finish()

    progress.start("solve")
    solution, filled = stages.solve_bones(rec.take, figure, markerset, mapping)
    progress.finish()

    progress.start("score")
    truth = read_markers_csv(renders / "markers.csv")
    truth_names = truth[fig_obj.start][0]
    truth_xyz = np.array([truth[f][1] for f in fig_obj.frame_range])
    motion = object_motion(scene, fig_obj)
    truth_T = np.stack([motion.parts[s.name][1] for s in figure.segments], axis=1)
    scores = {"calibration": stages.score_calibration(cal.cameras, truth_cams),
              "markers": stages.score_markers(rec.take, truth_names, truth_xyz),
              "bones": stages.score_bones(solution, truth_T, figure.names)}
    progress.finish()

    fig3_png = None
    progress.start("fig3")
    if args.fig3_samples:
        from ..fig3 import fig3_rows, plot_fig3

        radii = FIG3_RADII["quick" if args.quick else "full"]
        rows = []
        for i, r in enumerate(radii):
            rows += fig3_rows(radii=[r], samples=args.fig3_samples)
            progress.update(i + 1, len(radii))
        fig3_png = plot_fig3(rows, work / "fig3.png")
    progress.finish()

    progress.start("blend")
    demo.write_capture_blend(work / "capture.blend", cameras=cal.cameras, take=rec.take,
                             figure=figure, truth_transforms=truth_T,
                             solution=solution, rate=scene.rate)
    progress.finish()

    progress.start("write")
    seconds = time.perf_counter() - t0
    values = report.summary(scores["calibration"], scores["markers"], scores["bones"], seconds)
    stage_seconds = dict(progress.seconds)
    notes = list(cal.notes) + list(cal.cameras.metadata.get("warnings", []))
    extra = {"stage_seconds": stage_seconds,
             "cameras": len(names), "frames": {t: o.frames for t, o in runs.items()},
             "reconstructed_fraction": scores["markers"]["reconstructed_fraction"],
             "wrong_labels": scores["markers"]["wrong"],
             "bone_solved_fraction": scores["bones"]["solved_fraction"],
             "calibration": scores["calibration"], "notes": notes,
             "renders": "renders" if renders.parent == work else str(renders),
             "rendered": not args.renders}
    report.write_report(work / "report.html", values=values, size=size,
                        calibration=scores["calibration"], markers=scores["markers"],
                        bones=scores["bones"], image_residuals=rec.image_residuals,
                        stage_seconds=stage_seconds, rate=scene.rate, fig3_png=fig3_png,
                        notes=notes)
    values["seconds"] = time.perf_counter() - t0
    report.write_summary(work / "summary.json", values, size=size, extra=extra)
    progress.finish()
    return {"values": values, "size": size, "scores": scores, "renders": renders,
            "rendered": not args.renders}


def _check_renders(renders: Path, scene) -> Path:
    """``renders`` if it holds a finished render of ``scene``; otherwise an InputError."""
    from ..scene import load_scene, scene_to_dict

    if not (renders / "render.json").is_file() or not (renders / "scene.toml").is_file():
        raise InputError(f"--renders {renders} holds no finished render (render.json and "
                         "scene.toml); give the renders/ folder of a previous primas demo run")
    if scene_to_dict(load_scene(renders / "scene.toml")) != scene_to_dict(scene):
        raise InputError(f"--renders {renders} is a render of another session; give one "
                         f"made by primas demo{' --quick' if 'quick' in scene.name else ''}")
    return renders


def _merge(parts, names):
    import numpy as np

    from ..formats.observations_csv import Observations2D

    return Observations2D(frame=np.concatenate([p.frame for p in parts]),
                          camera=np.concatenate([p.camera for p in parts]),
                          xy=np.vstack([p.xy for p in parts]), camera_names=names)


def _print_summary(results, out: Path) -> None:
    from ..pipeline.report import check_targets

    v = results["values"]
    targets = check_targets(v, results["size"])
    rows = [("calibration 1 : N", "calibration_one_in", "{:,.0f}"),
            ("3-D marker RMS (mm)", "marker_rms_mm", "{:.3f}"),
            ("correctly labelled", "labelled_fraction", "{:.2%}"),
            ("bone error RMS (deg)", "bone_error_deg", "{:.3f}"),
            ("bone error max (deg)", "bone_error_max_deg", "{:.3f}"),
            ("total time (s)", "seconds", "{:.0f}")]
    print(f"PRIMAS demo ({results['size']}) in {out}")
    for label, key, fmt in rows:
        t = targets.get(key)
        if key == "seconds" and not results["rendered"]:
            t = None
        mark = "" if t is None else f"   target {t['target']:<10} {'ok' if t['met'] else 'MISSED'}"
        print(f"  {label:<22} {fmt.format(v[key]):>10}{mark}")
    if not results["rendered"]:
        print(f"  (images reused from {results['renders']}: the time leaves out rendering)")
    print("  files: capture.blend take.c3d calibration.toml report.html summary.json"
          + (" renders/" if (out / "renders").is_dir() else ""))
