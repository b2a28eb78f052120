"""The demo's capture session: the scene, its quick and full sizes, and what a user would
read off its images (the full level, the detection threshold, the plate's frames).
"""

from __future__ import annotations

from ..formats.files import ASSETS, read_toml

DEMO_SCENE = ASSETS / "scenes" / "demo6.toml"
"""The demo's capture session: 6 cameras, plate, wand, L-frame and the figure's walk."""


QUICK = {"cameras": 4, "plate": 3, "wand": 60, "figure": 40}


QUICK_RING = {"height": 3.5, "azimuth": 75.0}
"""Where the quick session's 4 cameras hang: higher than the full ring's 6 (they look over
the body at more of the markers) and turned so that none looks along the diagonals of the
walk (4 cameras 90 degrees apart leave a marker on the figure's side to one camera there)."""


FULL = {"plate": 5}


FIGURE_MARKER_RADIUS = 0.0172
"""The figure's marker radius (m): the smallest that images at 2.5 px or more in every
camera of the demo (933 px focal length; smallest images 2.51 px in the quick session, 2.57
px in the full one: tests/test_demo.py); larger markers merge more often. The marker set
places marker centres 25 mm outside the body's surface (on a base, 7.8 mm clear of the
skin), so the spheres do not sink into the occluding body, whose cut would pull their
images' centres off the true centres."""


def demo_scene(*, quick: bool = False, path=DEMO_SCENE):
    """The demo's :class:`core.synth.scene.Scene`: ``demo6.toml`` with

    * the plate's poses filling each camera's view (``near`` poses per camera, as one
      records for the internal parameters: 5, or 3 with ``quick``);
    * the wand's rod and the L-frame's bars not occluding their markers (on real tools the
      markers sit on posts; a black rod through a sphere's centre hides part of its image
      and shifts its centre along the rod by up to ~0.1 px here);
    * the figure's markers of :data:`FIGURE_MARKER_RADIUS`;
    * with ``quick``, 4 cameras (placed as :data:`QUICK_RING`), 60 wand frames and 40
      performance frames.
    """
    from ..synth.scene import scene_from_dict

    doc = read_toml(path, "scene file")
    sizes = QUICK if quick else FULL
    if quick:
        doc["cameras"]["ring"].update(count=sizes["cameras"], **QUICK_RING)
    for obj in doc.get("objects", []):
        kind = obj["type"]
        if kind == "plate":
            obj["poses"], obj["near"] = 0, sizes["plate"]
        elif kind == "wand":
            obj["rod_radius"] = 0.0
        elif kind == "lframe":
            obj["bar_radius"] = 0.0
        elif kind == "figure":
            obj["radius"] = FIGURE_MARKER_RADIUS
        if quick and kind in ("wand", "figure"):
            obj["frames"] = sizes[kind]
    if quick:
        doc["scene"]["name"] = doc["scene"].get("name", "demo") + "_quick"
    return scene_from_dict(doc)


def full_level(scene) -> float:
    """The grey value of a fully covered pixel in the 16-bit renders (the markers'
    ``brightness`` of full scale): what a user reads off an image of a marker close up."""
    return scene.brightness * 65535


def detection_threshold(scene) -> float:
    """Comparator level for the 16-bit renders: 30 % of a fully covered pixel's value
    (:func:`full_level`), low enough for the faint peaks of small far markers."""
    return 0.3 * full_level(scene)


def plate_frames(scene) -> dict:
    """Camera name → frames of the plate poses that fill its view (the ``near`` poses of
    :func:`core.synth.rigs.plate_poses`: ``near`` per camera, in camera order)."""
    from ..synth.scene import scene_cameras

    names = scene_cameras(scene).names
    out = {n: [] for n in names}
    for obj in scene.objects:
        if obj.type != "plate":
            continue
        p = obj.params
        per = p["frames_per_pose"]
        first = obj.start + p["poses"] * per
        for i, name in enumerate(names):
            start = first + i * p["near"] * per
            out[name] += list(range(start, start + p["near"] * per))
    return out
