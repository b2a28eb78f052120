"""``primas render SCENE.toml --out DIR``: render a synthetic capture scene headless.

Blender runs in this process through the ``bpy`` module. ``core`` never imports bpy, so the
Blender code lives in the add-on; this command and ``primas demo`` reach it through its
headless entry point, :mod:`primas_addon.headless` (see :func:`blender`). Nothing
Blender-related is imported until :func:`run`.
"""

from __future__ import annotations

import importlib.util
import sys
import time

from ..errors import InputError
from .command import TESTED_BLENDER

NAME = "render"
HELP = "render a synthetic capture scene (TOML) with headless Blender, with its ground truth"


def add_arguments(parser) -> None:
    parser.add_argument("scene", metavar="SCENE.toml", help="scene description")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--cameras", default=None,
                        help="comma-separated camera names to render (default all)")
    parser.add_argument("--frames", default=None, metavar="A:B",
                        help="frames A..B-1 to render (default the whole scene)")
    parser.add_argument("--samples", type=int, default=None,
                        help="samples per pixel (default the scene's)")
    parser.add_argument("--quiet", action="store_true", help="no progress line")


def blender():
    """The add-on's headless entry point (:mod:`primas_addon.headless`; imports bpy)."""
    if importlib.util.find_spec("bpy") is None:
        raise InputError("the bpy module (headless Blender) is not installed; pip install "
                         f"'primas-blender[blender]' (bpy {TESTED_BLENDER[0]})")
    try:
        from primas_blender.primas_addon import headless
    except ModuleNotFoundError as exc:
        if not (exc.name or "").startswith("primas_blender"):
            raise
        raise InputError("the add-on is not installed beside core (the package primas_blender);"
                         " run this command from an editable install of a checkout: pip install"
                         " -e . (make does)") from None
    return headless


def _frames(text):
    if text is None:
        return None
    try:
        a, b = (int(v) for v in text.split(":"))
    except ValueError:
        raise InputError(f"--frames must be A:B (first, one past the last); got {text!r}") from None
    return range(a, b)


def run(args) -> int:
    from ..synth.scene import load_scene

    load_scene(args.scene)  # validate before starting Blender
    cameras = args.cameras.split(",") if args.cameras else None
    headless = blender()
    t0 = time.perf_counter()

    def progress(done, total):
        if not args.quiet:
            print(f"\rrendered {done}/{total} images ({time.perf_counter() - t0:.0f} s)",
                  end="" if done < total else "\n", file=sys.stderr, flush=True)

    try:
        summary = headless.render_scene(args.scene, args.out, cameras=cameras,
                                        frames=_frames(args.frames), samples=args.samples,
                                        progress=progress)
    except headless.PrimasError as exc:  # the add-on's copy of core raises its own classes
        raise InputError(str(exc)) from exc
    print(f"{len(summary['frames'])} frames x {len(summary['cameras'])} cameras of "
          f"{summary['scene']!r} in {args.out}: {summary['seconds_per_image']:.2f} s per image, "
          f"{time.perf_counter() - t0:.1f} s in all")
    return 0
