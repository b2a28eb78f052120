"""``primas render SCENE.toml --out DIR``: render a synthetic capture scene headless.

Blender runs in this process through the ``bpy`` module. ``core`` never imports bpy, so the
Blender code lives in the add-on (``primas_addon/scene/render.py``); this command loads the
checkout that holds this file as a package (``primas_checkout``: the repository root is the
extension package, with ``core`` and ``primas_addon`` inside) and calls its
``render_scene``. Nothing Blender-related is imported until :func:`run`.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import time
from pathlib import Path

from ..errors import InputError

NAME = "render"
HELP = "render a synthetic capture scene (TOML) with headless Blender, with its ground truth"

PACKAGE = "primas_checkout"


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


def render_module():
    """The add-on's ``scene.render`` module, imported from this checkout (imports bpy)."""
    root = Path(__file__).resolve().parents[2]
    if not (root / "primas_addon" / "scene" / "render.py").is_file():
        raise InputError(f"the add-on sources are not beside core/ in {root}; run primas render "
                         "from a checkout of the repository (pip install -e .)")
    if importlib.util.find_spec("bpy") is None:
        raise InputError("the bpy module (headless Blender) is not installed; pip install "
                         "'primas-blender[blender]' (bpy 5.0.1)")
    if PACKAGE not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            PACKAGE, root / "__init__.py", submodule_search_locations=[str(root)])
        module = importlib.util.module_from_spec(spec)
        sys.modules[PACKAGE] = module
        spec.loader.exec_module(module)
    return importlib.import_module(f"{PACKAGE}.primas_addon.scene.render")


def _frames(text):
    if text is None:
        return None
    try:
        a, b = (int(v) for v in text.split(":"))
    except ValueError:
        raise InputError(f"--frames must be A:B (first, one past the last); got {text!r}") from None
    return range(a, b)


def run(args) -> int:
    from ..scene import load_scene

    load_scene(args.scene)  # validate before starting Blender
    cameras = args.cameras.split(",") if args.cameras else None
    module = render_module()
    t0 = time.perf_counter()

    def progress(done, total):
        if not args.quiet:
            print(f"\rrendered {done}/{total} images ({time.perf_counter() - t0:.0f} s)",
                  end="" if done < total else "\n", file=sys.stderr, flush=True)

    try:
        summary = module.render_scene(args.scene, args.out, cameras=cameras,
                                      frames=_frames(args.frames), samples=args.samples,
                                      progress=progress)
    except Exception as exc:  # the checkout's own core raises its own PrimasError classes
        if any(c.__name__ == "PrimasError" for c in type(exc).__mro__):
            raise InputError(str(exc)) from exc
        raise
    print(f"{len(summary['frames'])} frames x {len(summary['cameras'])} cameras of "
          f"{summary['scene']!r} in {args.out}: {summary['seconds_per_image']:.2f} s per image, "
          f"{time.perf_counter() - t0:.1f} s in all")
    return 0
