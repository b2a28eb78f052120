"""``primas demo [--quick] --out DIR``: the whole system, from rendered pixels to a solved rig.

What the demo does and writes is :mod:`core.demo.run`'s; this command parses its options,
shows a progress bar on stderr and prints the summary. Blender runs in this process through
the ``bpy`` module, imported only in :func:`run` (like ``primas render``), so ``core`` stays
free of bpy.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from pathlib import Path

from ..errors import PrimasError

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
        self.current, self.t_stage, self.shown = None, 0.0, 0.0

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
        if not self.quiet:
            print(file=sys.stderr, flush=True)

    def break_line(self):
        """End the progress line (before a message); nothing when quiet."""
        if not self.quiet:
            print(file=sys.stderr, flush=True)


def run(args) -> int:
    from ..demo.run import STAGES, run_demo
    from .render import blender

    progress = _Progress(STAGES, args.quiet)
    previous = _on_terminate()
    try:
        results = run_demo(args.out, blender=blender, quick=args.quick,
                           fig3_samples=args.fig3_samples, renders=args.renders,
                           progress=progress)
    except KeyboardInterrupt as exc:
        progress.break_line()
        print(f"primas demo: {exc}" if str(exc) else "primas demo: interrupted", file=sys.stderr)
        return 130
    except (PrimasError, OSError):
        progress.break_line()
        raise
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    _print_summary(results, Path(args.out).resolve())
    return 0


def _on_terminate():
    """Make SIGTERM interrupt the run like Ctrl-C (main thread only); the old handler."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    return signal.signal(signal.SIGTERM, interrupt)


def _print_summary(results, out: Path) -> None:
    from ..demo.report import check_targets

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
