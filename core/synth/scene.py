"""Synthetic capture scenes: a TOML description and the exact ground truth it implies.

A scene is what ``primas render`` builds in Blender and renders like a mocap camera: cameras,
spherical markers on a black world, calibration objects and the built-in figure, each object
*recorded* over its own run of frames. Everything here is pure Python; the Blender side
(``primas_addon/scene/build.py``, ``render.py``) takes its numbers from this module, so the
truth written beside the images (``markers.csv``; the 2-D truth ``image_truth.csv`` comes
from :mod:`core.synth.image_truth`) is the truth the renderer was given.

File layout (every key but ``[[objects]]`` has a default)::

    [scene]
    name = "test4"
    frame_start = 0        # number of the first frame (image files are NNNNNN.png)
    rate = 100.0           # frames per second
    samples = 64           # Cycles samples per output pixel
    seed = 0               # sampling seed of frame f is seed + f; also the motions' seed
    brightness = 0.8       # marker emission, fraction of full scale (below clipping)
    marker_radius = 0.02   # metres, the default of every object

    [cameras]
    resolution = [640, 480]
    lens = 4.0             # focal length (mm) ...
    sensor_width = 4.8     # ... over the sensor width (mm): fx = fy = lens · W / sensor_width
    distortion = [k1, k2, p1, p2, k3]   # Brown–Conrady, applied to the renders (cv2.remap)
    oversample = 2         # with distortion: the ideal render's resolution factor
    ring = {count = 4, radius = 5.0, height = 2.5, target = [0, 0, 1], azimuth = 45.0}
    # or instead of the ring, listed cameras (each may override lens and distortion):
    # [[cameras.list]]
    # name = "north"; position = [0, 5, 2.5]; target = [0, 0, 1]

    [[objects]]            # recorded one after another, in file order
    type = "wand"          # ball | wand | plate | lframe | figure | scatter | rotor
    frames = 200           # (plate: poses × frames_per_pose)
    ...                    # the type's own keys, see OBJECT_KEYS

Objects and their motions (world = Blender's, metres, Z up; volume centre (0, 0, 1)):

* ``ball`` — one marker on a smooth random path through ``extent`` around ``center``
  (:func:`core.synth.volume.ball_wave`);
* ``wand`` — markers at ``positions`` (default 0, 0.2, 0.5 m) along a line, its middle
  uniform in the box and its direction uniform on the sphere each frame
  (:func:`core.synth.volume.wand_wave`); ``rod_radius > 0`` adds the black rod through the
  markers, which hides a sliver of a marker seen along the rod (realistic, but it biases
  those centres by up to ~0.1 px);
* ``plate`` — the 48-marker plate with its orientation marker
  (:func:`core.calibration.grid.plate_coordinates`) on a black board, in ``poses`` poses facing
  the cameras, then ``near`` close poses per camera filling its view
  (:func:`core.synth.rigs.plate_poses`), each held ``frames_per_pose`` frames;
* ``lframe`` — the L-frame (arms 0.4 and 0.3 m, third marker at 0.15 m;
  :data:`core.synth.volume.DEFAULT_LFRAME`), its origin marker's centre at ``position``, turned
  by ``yaw`` degrees about Z (so it defines the world frame); ``bar_radius > 0`` adds its
  black arms (same caveat as the wand's rod);
* ``figure`` — the built-in figure (:func:`core.synth.gait.walk` or ``static_pose``) with its
  marker set, dressed with black occluding capsules (the segments' radii);
* ``scatter`` — ``count`` loose markers, re-scattered each frame (accuracy tests);
* ``rotor`` — the paper's wind-turbine rotor (:mod:`core.rotor.scene`: keys
  ``ROTOR_KEYS``, motion and occluders from ``rotor_object_motion``).

Marker names are ``OBJECT.MARKER``: ``plate.m00 … plate.m47`` (grid order), ``wand.m0 …``,
``lframe.origin``, ``figure.LASI``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..camera.blender import blender_to_camera, extrinsics_to_matrix_world
from ..camera.model import Camera, CameraSet
from ..errors import FileFormatError, InputError
from ..formats.files import read_text, read_toml
from ..rotor.scene import ROTOR_KEYS

__all__ = [
    "OBJECT_TYPES",
    "OBJECT_KEYS",
    "Scene",
    "SceneObject",
    "ObjectMotion",
    "load_scene",
    "save_scene",
    "scene_from_dict",
    "scene_to_dict",
    "scene_cameras",
    "object_motion",
    "scene_markers",
    "write_markers_csv",
    "read_markers_csv",
]

_VEC3 = "vec3"
_SCENE_KEYS = {
    "name": ("scene", str), "frame_start": (0, int), "rate": (100.0, float),
    "samples": (64, int), "seed": (0, int), "brightness": (0.8, float),
    "marker_radius": (0.02, float),
}
_CAMERA_KEYS = {
    "resolution": ([640, 480], "size"), "lens": (4.0, float), "sensor_width": (4.8, float),
    "distortion": ([0.0] * 5, "dist"), "oversample": (2, int),
}
_RING_KEYS = {"count": (4, int), "radius": (5.0, float), "height": (2.5, float),
              "target": ([0.0, 0.0, 1.0], _VEC3), "azimuth": (45.0, float)}
_LISTED_KEYS = {"name": (None, str), "position": (None, _VEC3),
                "target": ([0.0, 0.0, 1.0], _VEC3), "lens": (None, float),
                "distortion": (None, "dist")}
_COMMON = {"name": (None, str), "radius": (None, float)}
OBJECT_KEYS = {
    "ball": {"frames": (100, int), "extent": ([3.6, 3.6, 1.8], _VEC3),
             "center": ([0.0, 0.0, 1.0], _VEC3)},
    "wand": {"frames": (100, int), "positions": ([0.0, 0.2, 0.5], "floats"),
             "extent": ([3.2, 3.2, 1.6], _VEC3), "center": ([0.0, 0.0, 1.0], _VEC3),
             "rod_radius": (0.0, float)},
    "plate": {"poses": (5, int), "frames_per_pose": (1, int), "near": (0, int),
              "rows": (6, int), "cols": (8, int), "spacing": (0.1, float),
              "offset": (0.3, float), "spread": (0.8, float), "tilt": ([15.0, 40.0], "pair"),
              "board": (True, bool)},
    "lframe": {"frames": (1, int), "position": ([0.0, 0.0, 0.0], _VEC3), "yaw": (0.0, float),
               "bar_radius": (0.0, float)},
    "figure": {"frames": (100, int), "motion": ("walk", str), "turn": (90.0, float),
               "heading": (0.0, float), "cadence": (108.0, float), "body": (True, bool)},
    "scatter": {"frames": (1, int), "count": (20, int), "extent": ([2.0, 2.0, 1.0], _VEC3),
                "center": ([0.0, 0.0, 1.0], _VEC3)},
    "rotor": ROTOR_KEYS,
}
"""Every object type's own keys with their defaults (``name``, ``radius``, ``seed`` and
``start`` are common to all)."""
OBJECT_TYPES = tuple(OBJECT_KEYS)


@dataclass(frozen=True)
class SceneObject:
    """One recorded object: ``type``, ``name``, first frame ``start``, ``frames``, the
    marker ``radius`` (m), the motion's ``seed`` and the type's ``params``."""

    type: str
    name: str
    start: int
    frames: int
    radius: float
    seed: int
    params: dict

    @property
    def frame_range(self) -> range:
        return range(self.start, self.start + self.frames)


@dataclass(frozen=True)
class Scene:
    """A validated scene description (see the module docstring)."""

    name: str
    frame_start: int
    rate: float
    samples: int
    seed: int
    brightness: float
    marker_radius: float
    cameras: dict
    objects: tuple[SceneObject, ...] = field(default_factory=tuple)

    @property
    def frame_end(self) -> int:
        """Last frame (inclusive)."""
        return max((o.start + o.frames for o in self.objects), default=self.frame_start + 1) - 1

    def object(self, name: str) -> SceneObject:
        for o in self.objects:
            if o.name == name:
                return o
        raise InputError(f"scene {self.name!r} has no object {name!r}; it has "
                         f"{', '.join(o.name for o in self.objects) or 'none'}")


# --- reading and validating -------------------------------------------------------------------


def _fail(where: str, message: str):
    raise FileFormatError(f"{where}: {message}")


def _value(value, kind, where: str):
    if kind is str:
        if not isinstance(value, str) or not value:
            _fail(where, f"must be a non-empty string; got {value!r}")
        return value
    if kind is bool:
        if not isinstance(value, bool):
            _fail(where, f"must be true or false; got {value!r}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            _fail(where, f"must be an integer; got {value!r}")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
            _fail(where, f"must be a number; got {value!r}")
        return float(value)
    lengths = {_VEC3: 3, "pair": 2, "size": 2, "dist": None, "floats": None}
    if not isinstance(value, list) or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in value
    ):
        _fail(where, f"must be a list of numbers; got {value!r}")
    n = lengths[kind]
    if n is not None and len(value) != n:
        _fail(where, f"must have {n} numbers; got {len(value)}")
    if kind == "size":
        if any(int(v) != v or v < 8 for v in value):
            _fail(where, f"must be [width, height], whole pixels >= 8; got {value}")
        return [int(v) for v in value]
    if kind == "dist" and not 1 <= len(value) <= 5:
        _fail(where, f"must be 1 to 5 Brown–Conrady terms (k1, k2, p1, p2, k3); got {value}")
    if kind == "floats" and len(value) < 2:
        _fail(where, f"needs at least 2 marker positions; got {value}")
    return [float(v) for v in value]


def _table(doc, keys: dict, where: str, *, extra=()) -> dict:
    if not isinstance(doc, dict):
        _fail(where, f"must be a table; got {type(doc).__name__}")
    unknown = sorted(set(doc) - set(keys) - set(extra))
    if unknown:
        _fail(where, f"unknown key(s) {', '.join(unknown)}; known: "
              f"{', '.join(sorted(set(keys) | set(extra)))}")
    out = {}
    for key, (default, kind) in keys.items():
        if key in doc:
            out[key] = _value(doc[key], kind, f"{where}.{key}")
        elif default is None and key in ("name", "position") and where.startswith("cameras.list"):
            _fail(where, f"needs {key}")
        else:
            out[key] = default
    return out


def _positive(where, value, *, allow_zero=False):
    if value < 0 or (value == 0 and not allow_zero):
        _fail(where, f"must be {'>= 0' if allow_zero else 'positive'}; got {value}")


def _cameras(doc, where="cameras") -> dict:
    cams = _table(doc or {}, _CAMERA_KEYS, where, extra=("ring", "list"))
    _positive(f"{where}.lens", cams["lens"])
    _positive(f"{where}.sensor_width", cams["sensor_width"])
    if not 1 <= cams["oversample"] <= 4:
        _fail(f"{where}.oversample", f"must be 1 to 4; got {cams['oversample']}")
    doc = doc or {}
    if "ring" in doc and "list" in doc:
        _fail(where, "give either ring or list, not both")
    if "list" in doc:
        if not isinstance(doc["list"], list) or not doc["list"]:
            _fail(f"{where}.list", "must be a non-empty array of tables [[cameras.list]]")
        cams["list"] = [_table(c, _LISTED_KEYS, f"{where}.list[{i}]")
                        for i, c in enumerate(doc["list"])]
        names = [c["name"] for c in cams["list"]]
        if len(set(names)) != len(names):
            _fail(f"{where}.list", f"camera names must be unique; got {names}")
    else:
        cams["ring"] = _table(doc.get("ring", {}), _RING_KEYS, f"{where}.ring")
        if not 1 <= cams["ring"]["count"] <= 64:
            _fail(f"{where}.ring.count", f"must be 1 to 64; got {cams['ring']['count']}")
        _positive(f"{where}.ring.radius", cams["ring"]["radius"])
    return cams


def _object(doc, i: int, start: int, scene: dict, n_cameras: int) -> SceneObject:
    where = f"objects[{i}]"
    if not isinstance(doc, dict) or doc.get("type") not in OBJECT_KEYS:
        got = doc.get("type") if isinstance(doc, dict) else doc
        _fail(where, f"type must be one of {', '.join(OBJECT_TYPES)}; got {got!r}")
    kind = doc["type"]
    keys = {**_COMMON, "seed": (scene["seed"] + i, int), "start": (start, int),
            **OBJECT_KEYS[kind]}
    p = _table(doc, keys, f"{where} ({kind})", extra=("type",))
    name = p.pop("name") or kind
    radius = p.pop("radius") or scene["marker_radius"]
    _positive(f"{where}.radius", radius)
    if kind == "plate":  # near poses: that many more for each camera
        frames = (p["poses"] + p["near"] * n_cameras) * p["frames_per_pose"]
    else:
        frames = p["frames"]
    if frames < 1:
        _fail(where, f"must record at least one frame; got {frames}")
    for key in ("extent", "rod_radius", "bar_radius", "spacing"):
        if key in p:
            _positive(f"{where}.{key}", min(np.atleast_1d(p[key])), allow_zero=key != "spacing")
    if kind == "figure" and p["motion"] not in ("walk", "static"):
        _fail(f"{where}.motion", f"must be 'walk' or 'static'; got {p['motion']!r}")
    if kind == "scatter" and not 1 <= p["count"] <= 1000:
        _fail(f"{where}.count", f"must be 1 to 1000; got {p['count']}")
    seed, first = p.pop("seed"), p.pop("start")
    return SceneObject(kind, name, first, frames, float(radius), seed, p)


def scene_from_dict(doc: dict) -> Scene:
    """A :class:`Scene` from a parsed TOML document; raises :class:`FileFormatError` naming
    the offending key."""
    if not isinstance(doc, dict):
        raise FileFormatError(f"a scene must be a TOML table; got {type(doc).__name__}")
    unknown = sorted(set(doc) - {"scene", "cameras", "objects"})
    if unknown:
        _fail("scene file", f"unknown table(s) {', '.join(unknown)}; known: scene, cameras, objects")
    scene = _table(doc.get("scene", {}), _SCENE_KEYS, "scene")
    _positive("scene.rate", scene["rate"])
    _positive("scene.marker_radius", scene["marker_radius"])
    if not 1 <= scene["samples"] <= 65536:
        _fail("scene.samples", f"must be 1 to 65536; got {scene['samples']}")
    if not 0 < scene["brightness"] <= 1:
        _fail("scene.brightness", f"must be in (0, 1] (1 is full scale); got {scene['brightness']}")
    cameras = _cameras(doc.get("cameras"))
    n_cameras = len(cameras["list"]) if "list" in cameras else cameras["ring"]["count"]
    objects, start = [], scene["frame_start"]
    entries = doc.get("objects", [])
    if not isinstance(entries, list):
        _fail("objects", "must be an array of tables [[objects]]")
    for i, entry in enumerate(entries):
        obj = _object(entry, i, start, scene, n_cameras)
        objects.append(obj)
        start = obj.start + obj.frames
    names = [o.name for o in objects]
    if len(set(names)) != len(names):
        _fail("objects", f"object names must be unique (set name = ...); got {names}")
    return Scene(**scene, cameras=cameras, objects=tuple(objects))


def load_scene(path) -> Scene:
    """Read and validate a scene description file: InputError when it is missing or cannot
    be read (:mod:`core.formats.files`), FileFormatError naming the key when it is wrong."""
    path = Path(path)
    doc = read_toml(path, "scene file")
    try:
        return scene_from_dict(doc)
    except FileFormatError as exc:
        raise FileFormatError(f"{path}: {exc}") from exc


def scene_to_dict(scene: Scene) -> dict:
    """The complete TOML document of ``scene`` (defaults and object starts written out)."""
    head = {k: getattr(scene, k) for k in _SCENE_KEYS}
    objects = [{"type": o.type, "name": o.name, "start": o.start, "radius": o.radius,
                "seed": o.seed, **o.params} for o in scene.objects]
    cameras = {k: v for k, v in scene.cameras.items() if k != "list"}
    if "list" in scene.cameras:
        cameras["list"] = [{k: v for k, v in c.items() if v is not None}
                           for c in scene.cameras["list"]]
    return {"scene": head, "cameras": cameras, "objects": objects}


def save_scene(path, scene: Scene) -> None:
    """Write ``scene`` as TOML (atomically); :func:`load_scene` reads it back equal."""
    import tomli_w

    from ..formats.files import atomic_write

    text = tomli_w.dumps(scene_to_dict(scene))
    with atomic_write(path) as f:
        f.write(text)


# --- the ground truth -------------------------------------------------------------------------


def _camera(name, position, target, size, lens, sensor_width, dist) -> Camera:
    from .rigs import look_at

    R, t = look_at(position, target)
    # the Blender camera these numbers describe (horizontal fit, no shift), as the renderer
    # will set it up: so the truth and the render share one set of formulas
    cam = blender_to_camera(lens=lens, sensor_width=sensor_width, sensor_height=sensor_width,
                            sensor_fit="HORIZONTAL", shift_x=0.0, shift_y=0.0,
                            resolution_x=size[0], resolution_y=size[1],
                            matrix_world=extrinsics_to_matrix_world(R, t), name=name)
    return cam.replace(dist=dist)


def scene_cameras(scene: Scene) -> CameraSet:
    """The scene's cameras (OpenCV model, with the distortion the renders get)."""
    c = scene.cameras
    size, lens, sw = c["resolution"], c["lens"], c["sensor_width"]
    if "list" in c:
        cams = [_camera(e["name"], e["position"], e["target"], size, e["lens"] or lens, sw,
                        e["distortion"] if e["distortion"] is not None else c["distortion"])
                for e in c["list"]]
    else:
        ring = c["ring"]
        target = np.asarray(ring["target"])
        az = np.radians(ring["azimuth"]) + 2 * np.pi * np.arange(ring["count"]) / ring["count"]
        cams = [_camera(f"cam{i}", (target[0] + ring["radius"] * np.cos(a),
                                    target[1] + ring["radius"] * np.sin(a), ring["height"]),
                        target, size, lens, sw, c["distortion"]) for i, a in enumerate(az)]
    return CameraSet(tuple(cams), {"units": "m", "method": "ground truth", "scene": scene.name})


@dataclass(frozen=True, eq=False)
class ObjectMotion:
    """What the renderer places for one object over its frames.

    Attributes
    ----------
    names : tuple of str
        Marker names (``OBJECT.MARKER``).
    markers : (F, M, 3) float64
        Marker centres per frame (metres).
    radius : float
    parts : dict
        Black occluders: name → ``(shape, transforms (F, 4, 4))`` where ``shape`` is
        ``("box", (sx, sy, sz))`` (a box centred at the local origin) or
        ``("capsule", (length, r_head, r_tail))`` (local Y from 0 to ``length``).
    """

    names: tuple[str, ...]
    markers: np.ndarray
    radius: float
    parts: dict


def _rod(a, b):
    """(F, 4, 4) transforms whose local Y runs from ``a`` to ``b`` ``(F, 3)``; lengths (F,)."""
    d = b - a
    length = np.linalg.norm(d, axis=1)
    y = d / length[:, None]
    helper = np.where(np.abs(y[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    x = np.cross(y, helper)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    T = np.zeros((len(a), 4, 4))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2] = x, y, np.cross(x, y)
    T[:, :3, 3], T[:, 3, 3] = a, 1.0
    return T, length


def object_motion(scene: Scene, obj: SceneObject, cameras: CameraSet | None = None) -> ObjectMotion:
    """Marker centres and occluders of ``obj`` over its frames (deterministic)."""
    from . import volume

    p, n, seed = obj.params, obj.frames, obj.seed
    parts: dict = {}
    if obj.type == "ball":
        X = volume.ball_wave(n, extent=p["extent"], center=p["center"], seed=seed)
        local = ["m0"]
    elif obj.type == "wand":
        X = volume.wand_wave(n, positions=p["positions"], extent=p["extent"],
                             center=p["center"], seed=seed)
        local = [f"m{i}" for i in range(X.shape[1])]
        if p["rod_radius"] > 0:
            T, length = _rod(X[:, 0], X[:, -1])
            parts["rod"] = (("capsule", (float(length[0]), p["rod_radius"], p["rod_radius"])), T)
    elif obj.type == "plate":
        X, local, parts = _plate(scene, obj, cameras)
    elif obj.type == "lframe":
        X, local, parts = _lframe(obj)
    elif obj.type == "figure":
        X, local, parts = _figure(scene, obj)
    elif obj.type == "rotor":
        from ..rotor.scene import rotor_object_motion

        X, local, parts = rotor_object_motion(scene, obj)
    else:  # scatter
        rng = np.random.default_rng(seed)
        X = np.asarray(p["center"]) + rng.uniform(-0.5, 0.5, (n, p["count"], 3)) * p["extent"]
        local = [f"m{i:0{len(str(p['count'] - 1))}d}" for i in range(p["count"])]
    names = tuple(f"{obj.name}.{m}" for m in local)
    return ObjectMotion(names, np.ascontiguousarray(X, dtype=np.float64), obj.radius, parts)


def _plate(scene, obj, cameras):
    from ..calibration.grid import plate_coordinates
    from .rigs import plate_poses, plate_recording

    p = obj.params
    rig = cameras if cameras is not None else scene_cameras(scene)
    local = plate_coordinates(p["rows"], p["cols"], p["spacing"], offset=p["offset"])
    poses = plate_poses(rig, p["poses"], spread=p["spread"], tilt_deg=tuple(p["tilt"]),
                        near=p["near"], seed=obj.seed)
    _, X, _ = plate_recording(rig, local, poses, sigma_px=0.0)
    reps = p["frames_per_pose"]
    X = np.repeat(X, reps, axis=0)
    parts = {}
    if p["board"]:
        lo, hi = local.min(axis=0), local.max(axis=0)
        margin = p["spacing"] * 0.6
        board = np.eye(4)
        # board centred under the grid, its front face touching the markers (z = -radius)
        thick = 0.01
        centre_local = 0.5 * (lo + hi) - local.mean(axis=0) * (1, 1, 0)
        board[:3, 3] = centre_local + (0.0, 0.0, -obj.radius - thick / 2)
        size = (hi[0] - lo[0] + 2 * margin, hi[1] - lo[1] + 2 * margin, thick)
        parts["board"] = (("box", size), np.repeat(poses @ board, reps, axis=0))
    names = [f"m{i:02d}" for i in range(len(local))]
    return X, names, parts


def _lframe(obj):
    from .volume import lframe_local

    p = obj.params
    names, local = lframe_local()
    c, s = np.cos(np.radians(p["yaw"])), np.sin(np.radians(p["yaw"]))
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = p["position"]  # the origin marker's centre: the L-frame's frame is the world's
    X = np.repeat((local @ T[:3, :3].T + T[:3, 3])[None], obj.frames, axis=0)
    parts = {}
    if p["bar_radius"] > 0:
        origin = local[names.index("origin")]
        for arm in ("x_end", "y_end"):
            a = np.repeat([T[:3, :3] @ origin + T[:3, 3]], obj.frames, axis=0)
            b = np.repeat([T[:3, :3] @ local[names.index(arm)] + T[:3, 3]], obj.frames, axis=0)
            Tr, length = _rod(a, b)
            parts[f"arm_{arm[0]}"] = (("capsule", (float(length[0]),) + (p["bar_radius"],) * 2), Tr)
    return X, names, parts


def _figure(scene, obj):
    from ..rig.figure import load_figure, static_pose
    from ..rig.markerset import load_markerset, markers_world
    from .gait import walk

    p = obj.params
    figure = load_figure()
    markerset = load_markerset()
    if p["motion"] == "walk":
        motion = walk(figure, frames=obj.frames, rate=scene.rate, seed=obj.seed, turn=p["turn"],
                      heading=p["heading"], cadence=p["cadence"])
    else:
        motion = static_pose(figure, frames=obj.frames, rate=scene.rate)
    X = markers_world(markerset, figure, motion.transforms)
    parts = {}
    if p["body"]:
        for i, seg in enumerate(figure.segments):
            parts[seg.name] = (("capsule", (seg.length, *map(float, seg.radius))),
                               motion.transforms[:, i])
    return X, list(markerset.names), parts


def scene_markers(scene: Scene, cameras: CameraSet | None = None):
    """Every object's :class:`ObjectMotion`, in scene order: ``[(object, motion), ...]``."""
    cameras = cameras if cameras is not None else scene_cameras(scene)
    return [(o, object_motion(scene, o, cameras)) for o in scene.objects]


# --- the 3-D truth file -----------------------------------------------------------------------


def write_markers_csv(path, motions) -> None:
    """``markers.csv``: ``frame,marker,x,y,z`` (metres) for every marker at every frame of
    its object's run; ``motions`` as returned by :func:`scene_markers`."""
    from ..formats.files import atomic_write

    with atomic_write(path, newline="") as f:
        f.write("frame,marker,x,y,z\n")
        for obj, motion in motions:
            for i, frame in enumerate(obj.frame_range):
                for name, xyz in zip(motion.names, motion.markers[i], strict=True):
                    f.write(f"{frame},{name},{xyz[0]:.9f},{xyz[1]:.9f},{xyz[2]:.9f}\n")


def read_markers_csv(path) -> dict:
    """``markers.csv`` → ``{frame: (names (list of M str), centres (M, 3) float64)}``;
    FileFormatError naming the line of a malformed row (see :mod:`core.formats.files`)."""
    out: dict = {}
    path = Path(path)
    lines = read_text(path, "markers file").split("\n")
    if lines[-1] == "":
        lines.pop()
    header = lines[0].strip() if lines else ""
    if header != "frame,marker,x,y,z":
        raise FileFormatError(f"{path}, line 1: expected the header frame,marker,x,y,z; got "
                              f"{header!r}")
    for n, line in enumerate(lines[1:], start=2):
        try:
            frame, name, x, y, z = line.split(",")
            xyz = (float(x), float(y), float(z))
            frame = int(frame)
        except ValueError:
            raise FileFormatError(f"{path}, line {n}: expected frame,marker,x,y,z; "
                                  f"got {line.strip()!r}") from None
        names, points = out.setdefault(frame, ([], []))
        names.append(name)
        points.append(xyz)
    return {k: (v[0], np.array(v[1], dtype=np.float64)) for k, v in out.items()}
