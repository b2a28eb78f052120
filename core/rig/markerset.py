"""Marker sets: which marker sits where on which segment, read from TOML.

File layout (see ``assets/markersets/primas_body.toml``)::

    [markerset]
    name = "primas_body"          # optional
    figure = "primas_figure"      # optional: the figure the positions are for

    [segments.pelvis]             # every segment, parents before children
    solve = "rigid"               # rigid (default) | hinge | interpolate | fixed
    [segments.thigh_L]
    parent = "pelvis"
    [segments.hand_L]
    parent = "forearm_L"
    solve = "hinge"
    axis = "Z"                    # hinge: the local axis it turns about
    [segments.spine1]
    parent = "pelvis"
    solve = "interpolate"
    between = ["pelvis", "spine3"]   # an ancestor and a descendant-or-self with markers

    [markers.LASI]
    segment = "pelvis"
    position = [x, y, z]          # optional nominal centre in the segment's rest frame (m)

    [[distances]]                 # optional extra constraints
    a = "LASI"
    b = "RASI"
    distance = 0.24               # optional: defaults to the nominal positions' distance
    tolerance = 0.005

A ``rigid`` segment needs at least three markers (a rigid fit), a ``hinge`` segment at
least one, ``interpolate`` and ``fixed`` segments take their pose from their neighbours.
Positions are relative to the segment's head along its local axes (for the built-in figure
these are Blender's ``bone.matrix_local`` axes; see :mod:`core.rig.figure`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FileFormatError, InputError
from ..formats.files import ASSETS
from . import modes
from .modes import AXES, MARKERSET_MODES, solve_mode
from .reading import fail as _fail
from .reading import read_rig_file

__all__ = ["SOLVE_MODES", "MarkerSet", "load_markerset", "markers_world", "DEFAULT_MARKERSET"]

DEFAULT_MARKERSET = ASSETS / "markersets" / "primas_body.toml"
"""The built-in figure's marker set."""

SOLVE_MODES = {name: modes.SOLVE_MODES[name].least for name in MARKERSET_MODES}
"""Segment solve modes and the least number of markers each needs (from
:data:`core.rig.modes.SOLVE_MODES`)."""


@dataclass(frozen=True, eq=False)
class MarkerSet:
    """Markers on the segments of a figure.

    Attributes
    ----------
    name : str
    names : tuple of str
        Marker names in file order (M of them).
    segment_of : tuple of str
        The segment carrying each marker.
    positions : (M, 3) float64
        Nominal positions in the segment frames (NaN where the file gives none).
    segments : tuple of str
        Segment names, parents first.
    parents : tuple of (str or None)
    solve : tuple of str
        Solve mode of each segment (see :data:`SOLVE_MODES`).
    options : dict
        Per segment, its extra keys (``axis`` for hinges, ``between`` for interpolation).
    pairs : (D, 2) int
        Marker indices of the ``[[distances]]`` constraints.
    distances, tolerances : (D,) float64
        Their distances and tolerances (metres).
    """

    name: str
    names: tuple[str, ...]
    segment_of: tuple[str, ...]
    positions: np.ndarray
    segments: tuple[str, ...]
    parents: tuple[str | None, ...]
    solve: tuple[str, ...]
    options: dict
    pairs: np.ndarray
    distances: np.ndarray
    tolerances: np.ndarray

    def __len__(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Position of the marker called ``name``."""
        try:
            return self.names.index(name)
        except ValueError:
            raise InputError(f"the marker set {self.name!r} has no marker {name!r}") from None

    def markers_of(self, segment: str) -> np.ndarray:
        """(K,) indices of the markers on ``segment``, in file order."""
        if segment not in self.segments:
            raise InputError(f"the marker set {self.name!r} has no segment {segment!r}")
        return np.array([i for i, s in enumerate(self.segment_of) if s == segment], dtype=int)

    def rigid_distances(self, segment: str) -> np.ndarray:
        """(K, K) distances between the nominal positions of the markers on ``segment``.

        These are constant under any motion of the segment: the labelling's fingerprint.
        """
        p = self.positions[self.markers_of(segment)]
        return np.linalg.norm(p[:, None] - p[None], axis=2)

    def rigid_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """Every pair of markers on one segment and its nominal distance.

        Returns
        -------
        pairs : (P, 2) int
            Marker indices ``i < j`` on the same segment, segment by segment.
        distances : (P,) float64
            Their constant distances (metres).
        """
        pairs = [
            (i, j)
            for seg in self.segments
            for a, i in enumerate(self.markers_of(seg))
            for j in self.markers_of(seg)[a + 1 :]
        ]
        pairs = np.array(pairs, dtype=int).reshape(-1, 2)
        p = self.positions
        return pairs, np.linalg.norm(p[pairs[:, 0]] - p[pairs[:, 1]], axis=1)


def _parse_segments(path, table):
    if not isinstance(table, dict) or not table:
        _fail(path, "no [segments.NAME] tables; list every segment with its parent")
    names, parents, solve, options = [], [], [], {}
    for name, seg in table.items():
        if not isinstance(seg, dict):
            _fail(path, f"segments.{name} must be a table ([segments.{name}])")
        parent = seg.get("parent")
        if parent is not None and parent not in names:
            _fail(
                path,
                f"segment {name!r} names the parent {parent!r}, which is not defined "
                "before it; list every parent before its children",
            )
        mode = seg.get("solve", "rigid")
        needs = solve_mode(
            mode, subject=f"{path}: segment {name!r}", error=FileFormatError, markerset=True
        ).needs
        extra = {k: v for k, v in seg.items() if k not in ("parent", "solve")}
        if "axis" in needs and extra.get("axis") not in AXES:
            _fail(
                path,
                f'hinge segment {name!r} needs axis = "X", "Y" or "Z" (local); '
                f"got {extra.get('axis')!r}",
            )
        names.append(name)
        parents.append(parent)
        solve.append(mode)
        options[name] = extra
    roots = [n for n, p in zip(names, parents, strict=True) if p is None]
    if len(roots) != 1:
        _fail(path, f"exactly one segment must have no parent (the root); found {roots}")
    for name, mode in zip(names, solve, strict=True):
        if "between" not in modes.SOLVE_MODES[mode].needs:
            continue
        between = options[name].get("between")
        if (
            not isinstance(between, list)
            or len(between) != 2
            or any(b not in names for b in between)
        ):
            _fail(
                path,
                f"interpolated segment {name!r} needs between = [ancestor, descendant] "
                f"naming two segments of the set; got {between!r}",
            )
    return names, parents, solve, options


def _parse_markers(path, table, segments):
    if not isinstance(table, dict) or not table:
        _fail(path, "no [markers.NAME] tables; define the markers with their segment")
    names, segment_of, positions = [], [], []
    for name, marker in table.items():
        if not isinstance(marker, dict):
            _fail(
                path,
                f"markers.{name} must be a table ([markers.{name}]) with a segment; "
                "is the marker defined twice?",
            )
        seg = marker.get("segment")
        if seg not in segments:
            _fail(
                path,
                f"marker {name!r} is on the unknown segment {seg!r}; add "
                f"[segments.{seg}] or use one of {', '.join(segments)}",
            )
        pos = marker.get("position")
        if pos is None:
            pos = [np.nan] * 3
        try:
            pos = np.asarray(pos, dtype=np.float64)
        except (TypeError, ValueError):
            pos = np.zeros(0)
        if pos.shape != (3,) or (not np.all(np.isnan(pos)) and not np.all(np.isfinite(pos))):
            _fail(
                path,
                f"marker {name!r} position must be [x, y, z] in metres; "
                f"got {marker.get('position')!r}",
            )
        names.append(name)
        segment_of.append(seg)
        positions.append(pos)
    return names, segment_of, np.array(positions).reshape(-1, 3)


def _parse_distances(path, entries, names, positions):
    if not isinstance(entries, list):
        _fail(path, "distances must be an array of tables ([[distances]])")
    pairs, distances, tolerances = [], [], []
    for k, entry in enumerate(entries):
        where = f"[[distances]] entry {k + 1}"
        a, b = entry.get("a"), entry.get("b")
        if a not in names or b not in names or a == b:
            _fail(path, f"{where} needs a and b naming two different markers; got {a!r}, {b!r}")
        i, j = names.index(a), names.index(b)
        tol = entry.get("tolerance")
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not tol >= 0:
            _fail(
                path, f"{where} ({a}-{b}) needs tolerance = a distance >= 0 in metres; got {tol!r}"
            )
        dist = entry.get("distance")
        if dist is None:
            dist = float(np.linalg.norm(positions[i] - positions[j]))
            if not np.isfinite(dist):
                _fail(
                    path,
                    f"{where} ({a}-{b}) has no distance and the markers have no "
                    "nominal positions; give distance = metres",
                )
        if isinstance(dist, bool) or not isinstance(dist, (int, float)) or not dist > 0:
            _fail(path, f"{where} ({a}-{b}) distance must be > 0 metres; got {dist!r}")
        pairs.append((i, j))
        distances.append(float(dist))
        tolerances.append(float(tol))
    return (
        np.array(pairs, dtype=int).reshape(-1, 2),
        np.array(distances, dtype=np.float64),
        np.array(tolerances, dtype=np.float64),
    )


def load_markerset(path=None) -> MarkerSet:
    """Read a marker set from TOML (the built-in ``primas_body`` when ``path`` is None).

    Raises
    ------
    InputError
        The file does not exist or cannot be read (naming it).
    FileFormatError
        With the file name and what to fix: not TOML, a duplicate marker or segment, a
        marker on an unknown segment, a malformed position, an unknown parent or a parent
        after its child, an unknown solve mode, too few markers for a segment's solve mode
        (a ``rigid`` one needs 3), bad ``[[distances]]``.
    """
    path = Path(DEFAULT_MARKERSET if path is None else path)
    doc = read_rig_file(
        path, "marker-set file", hint="(a marker or segment defined twice?)", hint_if="twice"
    )
    segments, parents, solve, options = _parse_segments(path, doc.get("segments"))
    names, segment_of, positions = _parse_markers(path, doc.get("markers"), segments)
    for seg, mode in zip(segments, solve, strict=True):
        count = segment_of.count(seg)
        if count < SOLVE_MODES[mode]:
            fits = [f'"{m}"' for m, least in SOLVE_MODES.items() if least <= count and m != mode]
            _fail(
                path,
                f"segment {seg!r} is solved as {mode!r}, which needs at least "
                f"{SOLVE_MODES[mode]} markers, but it has {count}; add markers or set "
                f"solve = {', '.join(fits[:-1])} or {fits[-1]}",
            )
        if mode == "rigid" and np.isfinite(positions[[s == seg for s in segment_of]]).all():
            p = positions[[s == seg for s in segment_of]]
            if np.linalg.matrix_rank(p[1:] - p[0], tol=1e-3) < 2:
                _fail(
                    path,
                    f"the markers on the rigid segment {seg!r} are (nearly) collinear; "
                    "its rotation about that line cannot be solved: move one off it",
                )
    pairs, distances, tolerances = _parse_distances(
        path, doc.get("distances", []), names, positions
    )
    meta = doc.get("markerset", {})
    return MarkerSet(
        str(meta.get("name", path.stem)),
        tuple(names),
        tuple(segment_of),
        positions,
        tuple(segments),
        tuple(parents),
        tuple(solve),
        options,
        pairs,
        distances,
        tolerances,
    )


def markers_world(markerset: MarkerSet, figure, transforms) -> np.ndarray:
    """World positions of every marker per frame: the ground truth of a performance.

    Parameters
    ----------
    markerset : MarkerSet
        Every marker needs a nominal position.
    figure : core.rig.figure.Figure
        Must have every segment the markers are on.
    transforms : (F, S, 4, 4) array_like
        World transforms of the figure's segments (``Motion.transforms``).

    Returns
    -------
    (F, M, 3) float64
        ``W_seg[:3, :3] @ position + W_seg[:3, 3]`` for each marker.
    """
    transforms = np.asarray(transforms, dtype=np.float64)
    if transforms.ndim != 4 or transforms.shape[1:] != (len(figure), 4, 4):
        raise InputError(
            f"transforms must be (F, {len(figure)}, 4, 4) for the figure "
            f"{figure.name!r}; got shape {transforms.shape}"
        )
    if not np.all(np.isfinite(markerset.positions)):
        missing = [
            n
            for n, p in zip(markerset.names, markerset.positions, strict=True)
            if np.isnan(p).any()
        ]
        raise InputError(
            f"markers without a nominal position cannot be placed: "
            f"{', '.join(missing)}; give them position = [x, y, z]"
        )
    seg = np.array([figure.index(s) for s in markerset.segment_of], dtype=int)
    placed = transforms[:, seg]
    return np.einsum("fmij,mj->fmi", placed[..., :3, :3], markerset.positions) + placed[..., :3, 3]
