"""Marker-to-bone mappings: for each bone of a rig, the markers that drive it and how.

File layout (TOML; see ``assets/mappings/primas_body.toml``)::

    [mapping]
    name = "primas_body"            # optional
    rig = "primas_figure"           # optional: the rig the bone names are for

    [bones.pelvis]
    solve = "rigid"                 # >= 3 markers, a rigid fit (Kabsch)
    markers = ["LASI", "RASI", "LPSI", "RPSI"]

    [bones.thigh_L]
    solve = "aim"                   # aim along one or two markers, roll from a neighbour
    markers = ["LKNE"]              # one: aim from the bone's head (placed by its parent)
    roll = "LTHI"                   # two: aim from markers[0] to markers[1]

    [bones.hand_L]
    solve = "hinge"                 # one marker: rotation about a local axis of the bone
    markers = ["LFIN"]
    axis = "Z"

    [bones.spine1]
    solve = "interpolate"           # no markers: the chain after between[0] up to and
    between = ["pelvis", "spine3"]  # including between[1] shares one joint rotation

    [bones.clavicle_L]
    solve = "fixed"                 # no markers: at rest relative to its parent

Bones of the rig that the file does not name are ``fixed``. The solve modes are those of
:mod:`core.rig.modes` (a marker set's ``rigid``, ``hinge``, ``interpolate``, ``fixed``, and
``aim``).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import FileFormatError, InputError
from ..formats.files import ASSETS, atomic_write
from . import modes
from .modes import AXES, solve_mode
from .reading import read_rig_file

__all__ = [
    "SOLVE_MODES",
    "BoneMapping",
    "Mapping",
    "MAPPINGS_DIR",
    "load_mapping",
    "save_mapping",
    "mapping_to_toml",
    "mapping_from_markerset",
    "check_mapping",
    "chain_between",
]

MAPPINGS_DIR = ASSETS / "mappings"
"""The ready mappings (``primas_body.toml``, ``plugin_gait.toml``)."""

SOLVE_MODES = {name: (mode.least, mode.most) for name, mode in modes.SOLVE_MODES.items()}
"""Solve modes and the least and most markers each takes (None: no upper limit; from
:data:`core.rig.modes.SOLVE_MODES`)."""


@dataclass(frozen=True)
class BoneMapping:
    """How one bone follows the markers.

    Attributes
    ----------
    bone : str
    solve : str
        One of :data:`SOLVE_MODES`.
    markers : tuple of str
        The markers on the bone (rigid: >= 3; aim: 1 or 2; hinge: 1).
    roll : str or None
        ``aim`` only: the neighbour marker that sets the rotation about the aim line.
    axis : str or None
        ``hinge`` only: the bone's local axis ``"X"``, ``"Y"`` or ``"Z"`` it turns about.
    between : tuple of str
        ``interpolate`` only: an ancestor and a descendant-or-self bone.
    """

    bone: str
    solve: str = "fixed"
    markers: tuple[str, ...] = ()
    roll: str | None = None
    axis: str | None = None
    between: tuple[str, ...] = ()

    def __post_init__(self):
        _check_entry(self, "mapping", InputError)

    def all_markers(self) -> tuple[str, ...]:
        """Every marker the bone reads (its markers, then the roll marker)."""
        return self.markers + ((self.roll,) if self.roll else ())


@dataclass(frozen=True)
class Mapping:
    """A marker-to-bone mapping (bones in file order).

    Attributes
    ----------
    name : str
    bones : tuple of BoneMapping
    rig : str
        Name of the rig it was written for (informative).
    """

    name: str
    bones: tuple[BoneMapping, ...]
    rig: str = ""
    _index: dict = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self):
        names = [b.bone for b in self.bones]
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise InputError(f"mapping {self.name!r} names the bones {repeated} twice; "
                             "give each bone one entry")
        object.__setattr__(self, "_index", {b.bone: b for b in self.bones})

    def get(self, bone: str) -> BoneMapping:
        """The bone's entry (``fixed`` for a bone the mapping does not name)."""
        return self._index.get(bone) or BoneMapping(bone)

    @property
    def markers(self) -> tuple[str, ...]:
        """Every marker named, in order of first use."""
        return tuple(dict.fromkeys(m for b in self.bones for m in b.all_markers()))


def _check_entry(entry: BoneMapping, where: str, error) -> None:
    name = entry.bone
    mode = solve_mode(entry.solve, subject=f"{where}: bone {name!r}", error=error)
    count = len(entry.markers)
    if not mode.takes(count):
        raise error(f"{where}: bone {name!r} is solved as {mode.name!r}, which takes "
                    f"{mode.count_text} marker(s); it names {count} {list(entry.markers)}")
    if len(set(entry.all_markers())) != len(entry.all_markers()):
        raise error(f"{where}: bone {name!r} names a marker twice: {list(entry.all_markers())}")
    if "roll" in mode.needs and not entry.roll:
        raise error(f"{where}: aimed bone {name!r} needs roll = a neighbour marker that sets "
                    "its rotation about the aim line")
    if "roll" not in mode.needs and entry.roll:
        rolling = " or ".join(f'"{m.name}"' for m in modes.SOLVE_MODES.values()
                              if "roll" in m.needs)
        raise error(f"{where}: bone {name!r} has roll = {entry.roll!r}, which only aim bones "
                    f"take; remove it or set solve = {rolling}")
    if "axis" in mode.needs and entry.axis not in AXES:
        raise error(f"{where}: hinge bone {name!r} needs axis = \"X\", \"Y\" or \"Z\" (local); "
                    f"got {entry.axis!r}")
    if "between" in mode.needs and len(entry.between) != 2:
        raise error(f"{where}: interpolated bone {name!r} needs between = [ancestor, "
                    f"descendant]; got {list(entry.between)}")


def _strings(value, what: str, path, bone: str) -> tuple[str, ...]:
    if value is None:
        return ()
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise FileFormatError(f"{path}: bones.{bone} {what} must be a list of names; "
                              f"got {value!r}")
    return tuple(value)


def load_mapping(path) -> Mapping:
    """Read a mapping file (TOML); a bare name such as ``"plugin_gait"`` is a ready one.

    Raises
    ------
    InputError
        The file does not exist or cannot be read (naming it; for a bare name that is no
        ready mapping, naming the ready ones).
    FileFormatError
        With the file name and what to fix: not TOML, no ``[bones.NAME]`` tables, an unknown
        solve mode or key, the wrong number of markers for the mode, a hinge without an axis,
        an aimed bone without a roll marker, ``between`` not two bones.
    """
    path = Path(path)
    if not path.suffix and not path.exists():
        ready = MAPPINGS_DIR / f"{path.name}.toml"
        if not ready.is_file():
            names = ", ".join(sorted(p.stem for p in MAPPINGS_DIR.glob("*.toml")))
            raise InputError(f"mapping file {path} does not exist, and {path.name!r} is no "
                             f"ready mapping; give a mapping file or one of: {names}")
        path = ready
    doc = read_rig_file(path, "mapping file", hint="(a bone defined twice?)")
    table = doc.get("bones")
    if not isinstance(table, dict) or not table:
        raise FileFormatError(f"{path}: no [bones.NAME] tables; give each driven bone its "
                              "markers, e.g. [bones.pelvis] solve = \"rigid\" markers = [...]")
    known = {"solve", "markers", *(k for mode in modes.SOLVE_MODES.values() for k in mode.needs)}
    bones = []
    for name, entry in table.items():
        if not isinstance(entry, dict):
            raise FileFormatError(f"{path}: bones.{name} must be a table ([bones.{name}])")
        unknown = sorted(set(entry) - known)
        if unknown:
            raise FileFormatError(f"{path}: bones.{name} has unknown keys {unknown}; the keys "
                                  f"are {', '.join(sorted(known))}")
        roll, axis = entry.get("roll"), entry.get("axis")
        for key, value in (("roll", roll), ("axis", axis)):
            if value is not None and not isinstance(value, str):
                raise FileFormatError(f"{path}: bones.{name} {key} must be a name; "
                                      f"got {value!r}")
        try:
            bones.append(BoneMapping(name, str(entry.get("solve", "rigid")),
                                     _strings(entry.get("markers"), "markers", path, name), roll,
                                     None if axis is None else axis.upper(),
                                     _strings(entry.get("between"), "between", path, name)))
        except InputError as e:
            raise FileFormatError(f"{path}: {str(e).removeprefix('mapping: ')}") from None
    meta = doc.get("mapping", {})
    return Mapping(str(meta.get("name", path.stem)), tuple(bones), str(meta.get("rig", "")))


def _toml_string(text: str) -> str:
    return json.dumps(text, ensure_ascii=False)  # JSON strings are TOML basic strings


def mapping_to_toml(mapping: Mapping) -> str:
    """The TOML text of ``mapping`` (what :func:`save_mapping` writes; one table per bone)."""
    lines = ["[mapping]", f"name = {_toml_string(mapping.name)}"]
    if mapping.rig:
        lines.append(f"rig = {_toml_string(mapping.rig)}")
    for b in mapping.bones:
        key = b.bone if re.fullmatch(r"[A-Za-z0-9_-]+", b.bone) else _toml_string(b.bone)
        lines += ["", f"[bones.{key}]", f"solve = {_toml_string(b.solve)}"]
        for key, names in (("markers", b.markers), ("between", b.between)):
            if names:
                lines.append(f"{key} = [{', '.join(_toml_string(n) for n in names)}]")
        for key, value in (("roll", b.roll), ("axis", b.axis)):
            if value:
                lines.append(f"{key} = {_toml_string(value)}")
    return "\n".join(lines) + "\n"


def save_mapping(path, mapping: Mapping, *, header: str = "") -> None:
    """Write ``mapping`` as TOML (through :func:`core.formats.files.atomic_write`: a
    temporary file, synced, then renamed over ``path``; a failed write leaves an existing
    file as it was).

    ``header`` lines are written first as ``#`` comments.
    """
    comments = "".join(f"# {line}".rstrip() + "\n" for line in header.splitlines())
    text = comments + ("\n" if comments else "") + mapping_to_toml(mapping)
    with atomic_write(path) as f:
        f.write(text)


def mapping_from_markerset(markerset, *, rig: str = "") -> Mapping:
    """The mapping a :class:`core.rig.markerset.MarkerSet` implies (its segments are the bones).

    ``rigid``, ``hinge``, ``interpolate`` and ``fixed`` segments keep their mode, axis and
    ``between``, and the modes that take markers their markers.
    """
    bones = []
    for seg, mode in zip(markerset.segments, markerset.solve, strict=True):
        markers = tuple(markerset.names[i] for i in markerset.markers_of(seg))
        opts = markerset.options.get(seg, {})
        bones.append(BoneMapping(seg, mode, markers if modes.SOLVE_MODES[mode].most != 0 else (),
                                 axis=opts.get("axis"),
                                 between=tuple(opts.get("between", ()))))
    return Mapping(markerset.name, tuple(bones), rig)


def check_mapping(mapping: Mapping, *, bones, parents=None, labels=None) -> None:
    """Check a mapping against a rig's bones and a take's marker labels.

    Parameters
    ----------
    mapping : Mapping
    bones : sequence of str
        The rig's bone names.
    parents : sequence of (str or None), optional
        Each bone's parent, to check ``between`` (an ancestor, then a descendant-or-self).
    labels : sequence of str, optional
        The take's marker labels.

    Raises
    ------
    InputError
        Naming every absent bone and marker at once, and any ``between`` that is not an
        ancestor/descendant pair.
    """
    bones = list(bones)
    problems = []
    absent_bones = [b.bone for b in mapping.bones if b.bone not in bones]
    absent_bones += [n for b in mapping.bones for n in b.between
                     if n not in bones and n not in absent_bones]
    if absent_bones:
        problems.append(f"the rig has no bones {absent_bones} (its bones: {', '.join(bones)})")
    if labels is not None:
        have = set(labels)
        absent = [m for m in mapping.markers if m not in have]
        if absent:
            problems.append(f"the take has no markers {absent}; rename them in the mapping or "
                            "relabel the take")
    if parents is not None and not absent_bones:
        parent_of = dict(zip(bones, parents, strict=True))
        for b in mapping.bones:
            if "between" not in modes.SOLVE_MODES[b.solve].needs:
                continue
            chain = chain_between(parent_of, *b.between)
            if chain is None or b.bone not in chain:
                problems.append(f"bone {b.bone!r} interpolates between {list(b.between)}, but "
                                f"{b.between[0]!r} is not an ancestor of {b.between[1]!r} with "
                                f"{b.bone!r} on the way")
    if problems:
        raise InputError(f"mapping {mapping.name!r} does not fit: " + "; ".join(problems))


def chain_between(parent_of, first: str, last: str) -> tuple[str, ...] | None:
    """The bones after ``first`` down to and including ``last``, from ``first``'s child on.

    Parameters
    ----------
    parent_of : mapping of str to (str or None)
        Each bone's parent (None for a root).
    first, last : str

    Returns
    -------
    tuple of str or None
        The chain an interpolation ``between = [first, last]`` turns (``last`` is its last
        bone; ``()`` when ``first == last``); None when ``first`` is not an ancestor of
        ``last``.
    """
    chain, node = [], last
    while node is not None and node != first:
        chain.append(node)
        node = parent_of.get(node)
    return None if node is None else tuple(reversed(chain))
