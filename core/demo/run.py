"""The demo's run: a capture session rendered in headless Blender, then the whole pipeline on
its images, scored against the scene's truth.

1. builds the capture session of ``assets/scenes/demo6.toml`` in headless Blender and
   renders it (plate, wand, L-frame and the figure's walk; the add-on's headless entry
   point, which the caller passes in as ``blender``);
2. detects the marker centres in every image (in the performance only whole marker images:
   a marker cut by the body or touching another image is dropped, :mod:`core.detect.shape`);
3. calibrates from the recordings alone: internal parameters from the plate, external ones
   and the scale from the wand, the floor from the L-frame (:mod:`core.session`);
4. matches, reconstructs, tracks and labels the walk;
5. solves the figure's bones from the markers;
6. scores everything against the scene's truth and writes, in the output folder:
   ``capture.blend`` (calibrated cameras, markers, the original and the solved armature),
   ``take.c3d``, ``calibration.toml``, ``report.html``, ``summary.json`` and the renders
   (``renders/``).

The quick session is the small one the test suite runs (4 cameras, 3 plate poses per
camera, 60 wand frames, 40 performance frames). Everything is written into a hidden work
folder beside the output folder (:func:`work_folder`) and moved into place only when every
stage has succeeded; a failing or interrupted run says which stage stopped and leaves the
output folder as it was.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np

from ..errors import InputError, PrimasError
from ..formats.observations_csv import Observations2D

__all__ = ["STAGES", "FIG3_RADII", "DemoStageError", "DemoInterrupted", "work_folder",
           "run_demo"]

FIG3_RADII = {"quick": (1.0, 2.0, 4.0), "full": (1.0, 1.5, 2.0, 3.0, 4.0, 6.0)}
"""Marker radii (px) of the report's fig. 3 curves (each radius costs a few seconds)."""

STAGES = ("render", "detect", "calibrate", "reconstruct", "solve", "score", "fig3", "blend",
          "write")


class DemoStageError(PrimasError):
    """A stage of the demo failed (the message names it)."""


class DemoInterrupted(KeyboardInterrupt):
    """The run was interrupted (Ctrl-C, SIGTERM); the message names the stage."""


class _Stages:
    """The stage running now and how long each took, passed on to ``progress``."""

    def __init__(self, progress):
        self.progress = progress
        self.current, self.seconds = None, {}
        self.t0 = self.t_stage = time.perf_counter()

    def start(self, name):
        self.current, self.t_stage = name, time.perf_counter()
        if self.progress is not None:
            self.progress.start(name)

    def update(self, done, total):
        if self.progress is not None:
            self.progress.update(done, total)

    def finish(self):
        self.seconds[self.current] = time.perf_counter() - self.t_stage
        if self.progress is not None:
            self.progress.finish()


def work_folder(out) -> Path:
    """The hidden folder beside ``out`` that a run writes into until it has succeeded."""
    out = Path(out).resolve()
    return out.parent / f".{out.name}.partial"


def run_demo(out, *, blender, quick: bool = False, fig3_samples: int = 20, renders=None,
             progress=None) -> dict:
    """Run the demo (see the module docstring) into the folder ``out``.

    Parameters
    ----------
    out : path
        Output folder; replaced only when every stage has succeeded.
    blender : callable
        ``blender()`` returns the add-on's headless entry point
        (:mod:`primas_addon.headless`), which renders the session and writes
        ``capture.blend``; it is called when the render stage starts (it imports bpy).
    quick : bool
        The small session.
    fig3_samples : int
        Disks per radius for the report's fig. 3 curves (0 leaves them out).
    renders : path, optional
        The ``renders/`` folder of a previous run of the same session, used instead of
        rendering again.
    progress : object, optional
        ``start(stage)``, ``update(done, total)`` and ``finish()`` as the stages of
        :data:`STAGES` run.

    Returns
    -------
    dict
        ``values`` (the summary's figures), ``size``, ``scores``, ``renders`` (the folder
        of the images used) and ``rendered``.

    Raises
    ------
    DemoStageError
        A stage failed; nothing was written to ``out``.
    DemoInterrupted
        Interrupted; nothing was written to ``out``.
    """
    if fig3_samples < 0:
        raise InputError(f"--fig3-samples must be 0 or more; got {fig3_samples}")
    out = Path(out).resolve()
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file; give a folder")
    out.parent.mkdir(parents=True, exist_ok=True)
    work = work_folder(out)
    if work.exists():
        shutil.rmtree(work)
    work.mkdir()
    stages = _Stages(progress)
    loaded = []  # the entry point, once the render stage has loaded it

    def load():
        loaded.append(blender())
        return loaded[-1]

    try:
        results = _pipeline(work, stages, load, quick=quick, fig3_samples=fig3_samples,
                            renders=renders)
    except KeyboardInterrupt:
        raise DemoInterrupted(f"interrupted during stage {stages.current!r}; nothing was "
                              f"written to {out} (the unfinished work is in {work}, not a "
                              "result)") from None
    except Exception as exc:
        errors = (PrimasError, *(getattr(b, "PrimasError", PrimasError) for b in loaded))
        what = str(exc) if isinstance(exc, errors) else f"{type(exc).__name__}: {exc}"
        raise DemoStageError(f"stage {stages.current!r} failed: {what}; nothing was written "
                             f"to {out} (the unfinished work is in {work}, not a result)") from exc
    _replace(out, work, results["renders"])
    return results


def _replace(out: Path, work: Path, renders: Path) -> None:
    """Move the finished ``work`` folder into place as ``out`` (keeping ``renders`` when it
    lies inside the run being replaced)."""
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


def _pipeline(work: Path, stages: _Stages, blender, *, quick: bool, fig3_samples: int,
              renders) -> dict:
    from ..formats.calibration_toml import load_calibration, save_calibration
    from ..formats.markers3d import write_markers
    from ..rig import load_mapping
    from ..rig.figure import load_figure
    from ..rig.markerset import load_markerset
    from ..session.calibration import calibrate_session
    from ..session.detection import detect_folder
    from ..session.takes import reconstruct_take, solve_bones
    from ..synth.scene import object_motion, read_markers_csv, scene_cameras
    from . import report
    from .scoring import score_bones, score_calibration, score_markers
    from .setup import demo_scene, detection_threshold, full_level, plate_frames

    size = "quick" if quick else "full"
    renders_given = renders
    scene = demo_scene(quick=quick)
    figure, markerset = load_figure(), load_markerset()
    mapping = load_mapping("primas_body")
    stages.start("render")
    blender = blender()
    if renders_given:
        renders = _check_renders(Path(renders_given).resolve(), scene)
    else:
        renders = work / "renders"
        blender.render_session(scene, renders, progress=stages.update)
    stages.finish()

    stages.start("detect")
    names = list(scene_cameras(scene).names)
    plates = plate_frames(scene)
    runs = {o.type: o for o in scene.objects}
    tools = [f for t in ("wand", "lframe") for f in runs[t].frame_range]
    performance = list(runs["figure"].frame_range)
    shared = tools + performance
    total = sum(map(len, plates.values())) + len(shared) * len(names)
    done = [0]

    def step(*_):
        done[0] += 1
        stages.update(done[0], total)

    level = detection_threshold(scene)
    parts = [detect_folder(renders, [n], fs, threshold=level, progress=step)
             for n, fs in plates.items()]
    parts = [p.reorder_cameras(names) for p in parts]
    parts.append(detect_folder(renders, names, tools, threshold=level, progress=step))
    parts.append(detect_folder(renders, names, performance, threshold=level,
                                      whole_only=full_level(scene), progress=step))
    obs = _merge(parts, names)
    stages.finish()

    stages.start("calibrate")
    truth_cams = load_calibration(renders / "calibration.toml")
    cal = calibrate_session(obs, scene, [c.size for c in truth_cams])
    save_calibration(work / "calibration.toml", cal.cameras)
    stages.finish()

    stages.start("reconstruct")
    fig_obj = runs["figure"]
    rec = reconstruct_take(cal.cameras, obs, fig_obj.frame_range, rate=scene.rate,
                                  markerset=markerset, figure=figure, progress=stages.update)
    write_markers(work / "take.c3d", rec.take)
    stages.finish()

    stages.start("solve")
    solution, filled = solve_bones(rec.take, figure, markerset, mapping)
    stages.finish()

    stages.start("score")
    truth = read_markers_csv(renders / "markers.csv")
    truth_names = truth[fig_obj.start][0]
    truth_xyz = np.array([truth[f][1] for f in fig_obj.frame_range])
    motion = object_motion(scene, fig_obj)
    truth_T = np.stack([motion.parts[s.name][1] for s in figure.segments], axis=1)
    scores = {"calibration": score_calibration(cal.cameras, truth_cams),
              "markers": score_markers(rec.take, truth_names, truth_xyz),
              "bones": score_bones(solution, truth_T, figure.names)}
    stages.finish()

    fig3_png = None
    stages.start("fig3")
    if fig3_samples:
        from .fig3 import fig3_rows, plot_fig3

        radii = FIG3_RADII["quick" if quick else "full"]
        rows = []
        for i, r in enumerate(radii):
            rows += fig3_rows(radii=[r], samples=fig3_samples)
            stages.update(i + 1, len(radii))
        fig3_png = plot_fig3(rows, work / "fig3.png")
    stages.finish()

    stages.start("blend")
    blender.write_capture_blend(work / "capture.blend", cameras=cal.cameras, take=rec.take,
                             figure=figure, truth_transforms=truth_T,
                             solution=solution, rate=scene.rate)
    stages.finish()

    stages.start("write")
    seconds = time.perf_counter() - stages.t0
    values = report.summary(scores["calibration"], scores["markers"], scores["bones"], seconds)
    stage_seconds = dict(stages.seconds)
    notes = list(cal.notes) + list(cal.cameras.metadata.get("warnings", []))
    extra = {"stage_seconds": stage_seconds,
             "cameras": len(names), "frames": {t: o.frames for t, o in runs.items()},
             "reconstructed_fraction": scores["markers"]["reconstructed_fraction"],
             "wrong_labels": scores["markers"]["wrong"],
             "bone_solved_fraction": scores["bones"]["solved_fraction"],
             "calibration": scores["calibration"], "notes": notes,
             "renders": "renders" if renders.parent == work else str(renders),
             "rendered": not renders_given}
    report.write_report(work / "report.html", values=values, size=size,
                        calibration=scores["calibration"], markers=scores["markers"],
                        bones=scores["bones"], image_residuals=rec.image_residuals,
                        stage_seconds=stage_seconds, rate=scene.rate, fig3_png=fig3_png,
                        notes=notes)
    values["seconds"] = time.perf_counter() - stages.t0
    report.write_summary(work / "summary.json", values, size=size, extra=extra)
    stages.finish()
    return {"values": values, "size": size, "scores": scores, "renders": renders,
            "rendered": not renders_given}


def _check_renders(renders: Path, scene) -> Path:
    """``renders`` if it holds a finished render of ``scene``; otherwise an InputError."""
    from ..synth.scene import load_scene, scene_to_dict

    if not (renders / "render.json").is_file() or not (renders / "scene.toml").is_file():
        raise InputError(f"--renders {renders} holds no finished render (render.json and "
                         "scene.toml); give the renders/ folder of a previous primas demo run")
    if scene_to_dict(load_scene(renders / "scene.toml")) != scene_to_dict(scene):
        raise InputError(f"--renders {renders} is a render of another session; give one "
                         f"made by primas demo{' --quick' if 'quick' in scene.name else ''}")
    return renders


def _merge(parts, names):
    return Observations2D(frame=np.concatenate([p.frame for p in parts]),
                          camera=np.concatenate([p.camera for p in parts]),
                          xy=np.vstack([p.xy for p in parts]), camera_names=names)
