"""The Calibration panel's work, without bpy: a calibration run, in a worker thread or not.

:func:`run_calibration` is :func:`core.calibration.api.calibrate_files` — the function
``primas calibrate`` runs too — for the panel's settings (:meth:`PRIMAS_PG_calibration.options
<.calibration_panel.PRIMAS_PG_calibration.options>` gives its keywords). In Blender's UI
it runs in a :class:`CalibrationJob` thread that the operator polls; headless it is called
directly. The core prints nothing, so nothing of the main thread's output is captured.
The core's messages name the command's options; :func:`in_panel_terms` adds the panel's
names for them.
"""

import re
import threading
import time

from ..core.calibration.api import STAGES, CalibrationResult, calibrate_files
from .calibration_figures import quality_figures

__all__ = ["STAGES", "run_calibration", "CalibrationJob", "in_panel_terms", "result_line"]


def run_calibration(method: str, observations, out, settings: dict, *,
                    stage=None) -> CalibrationResult:
    """Calibrate with ``method`` from the observation files and write ``out``.

    Parameters
    ----------
    method : str
        A calibration method (:data:`core.calibration.api.METHODS`).
    observations : sequence of path
        Observation CSV files (``frame,camera,x,y[,marker]``, raw pixels), merged by camera
        name.
    out : path
        Calibration TOML to write (atomically; its folder is created if missing; an
        existing file is replaced only on success).
    settings : dict
        The method's keyword settings (:func:`core.calibration.api.settings_of`).
    stage : callable, optional
        ``stage(k)`` when stage ``k`` of :data:`STAGES` begins (called from this thread).

    Returns
    -------
    CalibrationResult
        The calibration as written to ``out``, its rejected observations, the method's
        notes, the time it took; ``.summary`` is the printable table of its quality.

    Raises
    ------
    core.PrimasError
        Bad settings, unreadable files or a calibration that failed; nothing is written.
    """
    return calibrate_files(method, observations, out, stage=stage, make_folder=True,
                           **settings)


class CalibrationJob:
    """:func:`run_calibration` in a worker thread, polled from Blender's main thread.

    ``CalibrationJob(method, observations, out, settings).start()``; then ``done``,
    ``stage`` (index into :data:`STAGES`), ``status()`` and, once done, ``result()``
    (the :class:`~core.calibration.api.CalibrationResult`, or the error the work raised).
    The work touches no bpy.
    """

    def __init__(self, method: str, observations, out, settings: dict):
        self.method = method
        self.stage = 0
        self._args = (method, list(observations), out, dict(settings))
        self._result = self._error = None
        self._started = time.perf_counter()
        self._thread = threading.Thread(target=self._work, daemon=True)

    def start(self) -> "CalibrationJob":
        self._thread.start()
        return self

    def _work(self):
        try:
            self._result = run_calibration(*self._args, stage=self._set_stage)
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

    def result(self) -> CalibrationResult:
        if not self.done:
            raise RuntimeError("the calibration is still running; poll `done` first")
        if self._error is not None:
            raise self._error
        return self._result


def result_line(result: CalibrationResult) -> str:
    """The one-line report of a finished calibration: cameras, worst reprojection RMS (px),
    differential accuracy, file and time."""
    figures = quality_figures(result.camera_set)
    worst = max((max(c["rms_px"]) for c in figures["cameras"] if c["rms_px"]), default=0.0)
    accuracy = f", 1 : {figures['one_in']:,.0f}" if "one_in" in figures else ""
    method = result.camera_set.metadata.get("method", result.method)
    return (f"{method}: {len(result.camera_set)} camera(s), reprojection rms ≤ {worst:.3f} px"
            f"{accuracy}, written to {result.path} in {result.seconds:.1f} s")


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
