"""The rotor as an object of a synthetic capture scene (``core.synth.scene``, ``primas render``).

A scene object ``type = "rotor"`` has the keys :data:`ROTOR_KEYS` (in ``core.synth.scene``'s key
table form: ``name: (default, kind)``). :func:`rotor_object_motion` gives what the scene's
``object_motion`` returns for its other types — marker centres ``(F, M, 3)``, marker names
and black occluders (tower capsule, nacelle box, one flat box behind each blade's markers) —
so the scene code needs only::

    OBJECT_KEYS["rotor"] = ROTOR_KEYS                       # from .rotor.scene
    elif obj.type == "rotor":
        X, local, parts = rotor_object_motion(scene, obj)

:func:`model_from_params` turns the same keys into a :class:`RotorModel` (the CLI reads a
rendered folder's ``scene.toml`` with it), :func:`read_rotor_scene` reads the rotor object
of a scene file without the scene code.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import FileFormatError
from ..formats.files import read_toml
from .model import RotorModel, paper_blades, simulate

__all__ = ["ROTOR_KEYS", "model_from_params", "rotor_object_motion", "rotor_parts",
           "read_rotor_scene"]

ROTOR_KEYS = {
    "frames": (100, int), "diameter": (10.0, float), "blades": (2, int),
    "hub": ([0.0, 0.0, 20.0], "vec3"), "yaw": (0.0, float), "tilt": (4.0, float),
    "rotation_hz": (1.0, float), "azimuth0": (0.0, float),
    "stations": ([0.3, 0.5, 0.7, 0.9], "floats"), "chord": ([0.45, 0.25], "pair"),
    "hub_radius": (0.35, float), "hub_markers": (4, int), "tower_motion": (True, bool),
    "blade_boards": (True, bool),
}
"""Keys of a ``rotor`` scene object with defaults (``radius`` is the markers' radius)."""


def model_from_params(params: dict, marker_radius: float) -> RotorModel:
    """A :class:`RotorModel` (the paper's blades) from rotor-object keys (defaults filled)."""
    p = {k: params.get(k, d) for k, (d, _) in ROTOR_KEYS.items()}
    unknown = sorted(set(params) - set(ROTOR_KEYS) - {"type", "name", "radius", "seed",
                                                          "start"})
    if unknown:
        raise FileFormatError(f"rotor object: unknown key(s) {', '.join(unknown)}; known: "
                              f"{', '.join(sorted(ROTOR_KEYS))}")
    extra = {} if p["tower_motion"] else {"tower": ()}
    return RotorModel(diameter=float(p["diameter"]), blades=paper_blades(int(p["blades"])),
                      hub=tuple(map(float, p["hub"])), yaw_deg=float(p["yaw"]),
                      tilt_deg=float(p["tilt"]), rate_hz=float(p["rotation_hz"]),
                      azimuth0_deg=float(p["azimuth0"]), stations=tuple(p["stations"]),
                      chord=tuple(p["chord"]), hub_radius=float(p["hub_radius"]),
                      hub_markers=int(p["hub_markers"]), marker_radius=float(marker_radius),
                      **extra)


def _frame(x, y, origin):
    T = np.zeros((len(origin), 4, 4))
    T[:, :3, 0], T[:, :3, 1] = x, y
    T[:, :3, 2] = np.cross(x, y)
    T[:, :3, 3], T[:, 3, 3] = origin, 1.0
    return T


def rotor_parts(truth, *, blade_boards: bool = True) -> dict:
    """Black occluders ``name → (shape, transforms (F, 4, 4))`` of a :class:`RotorTruth`:
    the tower (capsule from the ground to under the nacelle), the nacelle (box behind the
    hub), and per blade a thin board just downwind of its markers (so it hides nothing
    in front of it but the sky behind)."""
    m = truth.model
    F = len(truth.time)
    a0, u0, v0 = m.plane_basis()
    Rn = truth.nacelle_R
    top = m.tower_top()
    parts = {}
    base = np.array([top[0], top[1], 0.0])
    tower_len = top[2] - 0.5
    parts["tower"] = (("capsule", (float(tower_len), 0.45, 0.45)),
                      _frame(np.tile([1.0, 0.0, 0.0], (F, 1)), np.tile([0.0, 0.0, 1.0], (F, 1)),
                             np.tile(base, (F, 1))))
    a = np.einsum("fij,j->fi", Rn, a0)
    v = np.einsum("fij,j->fi", Rn, v0)
    parts["nacelle"] = (("box", (2.5, 1.0, 1.0)), _frame(a, v, truth.centre - 1.95 * a))
    if blade_boards:
        R = m.radius
        s_in = 0.8 * m.stations[0] * R
        chord = max(m.chord)
        phi = np.abs(truth.chord_deg).max()
        thick = 0.03
        gap = m.marker_radius + 0.5 * chord * np.sin(np.radians(phi)) + 0.01 + thick / 2
        for b in range(m.n_blades):
            code = truth.markers[:, truth.names.index(f"blade{b + 1}_code")]
            d = code - truth.centre
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            n = truth.axis - np.sum(truth.axis * d, axis=1, keepdims=True) * d
            n /= np.linalg.norm(n, axis=1, keepdims=True)
            chord_dir = np.cross(n, d)
            mid = truth.centre + 0.5 * (s_in + R) * d - gap * n
            parts[f"blade{b + 1}"] = (("box", (float(R - s_in), 0.8 * chord, thick)),
                                      _frame(d, chord_dir, mid))
    return parts


def rotor_object_motion(scene, obj):
    """``(markers (F, M, 3), names, parts)`` of a scene's rotor object over its frames
    (time 0 at the object's first frame, the scene's rate)."""
    model = model_from_params(obj.params, obj.radius)
    truth = simulate(model, obj.frames, rate=scene.rate)
    return truth.markers, list(truth.names), rotor_parts(
        truth, blade_boards=obj.params.get("blade_boards", True))


def read_rotor_scene(path):
    """``(RotorModel, rate, first_frame, params)`` of the rotor object of scene file
    ``path`` (read directly, without the scene module's validation).

    Raises
    ------
    InputError
        The file does not exist or cannot be read (see :mod:`core.formats.files`).
    FileFormatError
        It is not TOML, has no or several rotor objects, or a key of ``[scene]`` or of the
        rotor object has a wrong value (the message names the file and the table).
    """
    path = Path(path)
    doc = read_toml(path, "scene file")
    head = doc.get("scene", {})
    objects = doc.get("objects", [])
    if not isinstance(head, dict) or not isinstance(objects, list):
        raise FileFormatError(f"{path}: [scene] must be a table and [[objects]] a list of "
                              "tables")
    rotors = [o for o in objects if isinstance(o, dict) and o.get("type") == "rotor"]
    if len(rotors) != 1:
        raise FileFormatError(f"{path}: expected one object of type 'rotor'; found {len(rotors)}")
    o = rotors[0]
    try:
        radius = o.get("radius", head.get("marker_radius", 0.02))
        rate = float(head.get("rate", 100.0))
        start = int(o.get("start", head.get("frame_start", 0)))
        return model_from_params(o, radius), rate, start, o
    except FileFormatError as exc:
        raise FileFormatError(f"{path}: {exc}") from exc
    except (TypeError, ValueError) as exc:  # a value of the wrong kind (InputError included)
        raise FileFormatError(f"{path}: the [scene] table or the rotor object has a wrong "
                              f"value: {exc}") from exc
