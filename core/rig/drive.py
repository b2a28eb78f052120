"""Markers driving a rig: what the add-on's rig operators compute, without Blender.

* :func:`solve_take`: a take's markers (world space) solved onto a skeleton, calibrated on
  a static sample (:func:`static_sample`), in the armature's own space;
* :func:`preview_plan`: how the live preview's constraints drive each bone;
* :func:`performance_take`: the built-in figure's markers over a performance, as a take.

The add-on (``primas_addon/rig.py``) gathers the positions and poses from Blender, calls
these, and builds the keyframes, constraints and objects.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..take import Take
from .markerset import markers_world
from .modes import SOLVE_MODES
from .solve import Skeleton, Solution, calibrate, solve

__all__ = [
    "select_columns",
    "sample_at",
    "static_sample",
    "to_armature",
    "solve_take",
    "PreviewBone",
    "spanning_triple",
    "preview_plan",
    "performance_take",
]


def select_columns(labels, xyz, want) -> np.ndarray:
    """The columns of ``want`` taken from ``xyz`` (columns ``labels``); NaN where absent.

    Parameters
    ----------
    labels : sequence of str, length K
    xyz : (..., K, 3) array_like
    want : sequence of str, length J

    Returns
    -------
    (..., J, 3) float64
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    column = {label: k for k, label in enumerate(labels)}
    out = np.full(xyz.shape[:-2] + (len(want), 3), np.nan)
    for j, label in enumerate(want):
        if label in column:
            out[..., j, :] = xyz[..., column[label], :]
    return out


def sample_at(frames, frame: float, *, name: str) -> int:
    """The row of ``frames`` (the frame number of every sample) at ``frame``.

    Raises
    ------
    InputError
        No sample lies within half a frame of ``frame`` (naming the take ``name`` and its
        frame range).
    """
    frames = np.asarray(frames, dtype=np.float64)
    if not len(frames):
        raise InputError(f"the static frame {frame} is outside {name!r}: it has no frames")
    row = int(np.argmin(np.abs(frames - frame)))
    if abs(frames[row] - frame) > 0.5:
        raise InputError(f"the static frame {frame} is outside {name!r} (frames "
                         f"{frames[0]:g}–{frames[-1]:g})")
    return row


def static_sample(frames, labels, xyz, frame: float, *, want, name: str):
    """The sample of a static trial at ``frame``, in the columns ``want``.

    Parameters
    ----------
    frames : (F,) array_like
        The frame of every sample of the static trial.
    labels : sequence of str, length K
    xyz : (F, K, 3) array_like
    frame : float
    want : sequence of str, length J
        The labels of the take to calibrate.
    name : str
        The static trial's name, for the error.

    Returns
    -------
    frame : int
        The trial's frame nearest ``frame`` (where the rig's static pose is read).
    xyz : (J, 3) float64
        NaN where the trial has no such marker or it is missing on that frame.
    """
    row = sample_at(frames, frame, name=name)
    return int(round(float(np.asarray(frames)[row]))), select_columns(labels, xyz[row], want)


def to_armature(matrix_world, xyz) -> np.ndarray:
    """Points ``xyz`` (..., 3) in the world seen from an object at ``matrix_world`` (4, 4)."""
    inverse = np.linalg.inv(np.asarray(matrix_world, dtype=np.float64))
    return np.asarray(xyz, dtype=np.float64) @ inverse[:3, :3].T + inverse[:3, 3]


def solve_take(mapping, skeleton: Skeleton, labels, xyz, static_xyz, *,
               static_transforms=None, matrix_world=None) -> Solution:
    """A take's markers solved onto a skeleton (:func:`core.rig.solve.calibrate`, then
    :func:`core.rig.solve.solve`).

    Parameters
    ----------
    mapping : core.rig.Mapping
    skeleton : Skeleton
    labels : sequence of str, length K
    xyz : (F, K, 3) array_like
        The take's marker positions (metres, world); NaN where missing.
    static_xyz : (K, 3) array_like
        The markers on the static frame (world), columns as ``labels``.
    static_transforms : (S, 4, 4) array_like, optional
        The bones' armature-space transforms on the static frame; default the rest pose.
    matrix_world : (4, 4) array_like, optional
        The armature's placement in the world (default: the identity).

    Raises
    ------
    InputError
        What :func:`core.rig.solve.calibrate` refuses (absent bones or markers, markers
        missing on the static frame, ...).
    """
    if matrix_world is not None:
        xyz, static_xyz = to_armature(matrix_world, xyz), to_armature(matrix_world, static_xyz)
    cal = calibrate(mapping, skeleton, labels, static_xyz, static_transforms=static_transforms)
    return solve(cal, xyz)


@dataclass(frozen=True)
class PreviewBone:
    """How the live preview's constraints drive one bone.

    Attributes
    ----------
    bone : str
    kind : {"markers", "aim", "hinge", "follow"}
        ``markers``: a frame carried by three markers (at the first, local Y toward the
        second, X toward the third); ``aim``: the bone's joint under its parent aimed at
        the first marker, rolled toward the second; ``hinge``: the joint turned about
        ``axis`` toward the marker; ``follow``: Copy Rotation of ``target``'s frame with
        ``influence`` (an interpolated chain).
    markers : tuple of str
    parent : str or None
        ``aim`` and ``hinge``: the parent bone carrying the joint.
    axis : str or None
        ``hinge``: the local axis.
    target : str or None
        ``follow``: the bone at the far end of the chain.
    influence : float
        ``follow``: ``1 / (n + 2 - i)`` for bone ``i`` (1-based) of a chain of ``n`` inner
        bones (for rest frames that agree along the chain, the slerp of the solver).
    """

    bone: str
    kind: str
    markers: tuple[str, ...] = ()
    parent: str | None = None
    axis: str | None = None
    target: str | None = None
    influence: float = 1.0


def spanning_triple(points) -> tuple[int, int, int]:
    """The three of ``points`` (K, 3), K >= 3, that span the largest triangle (in order)."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 3:
        raise InputError(f"spanning_triple needs (K, 3) points with K >= 3; got {points.shape}")
    triples = [(i, j, k) for i in range(len(points)) for j in range(i + 1, len(points))
               for k in range(j + 1, len(points))]
    area = [np.linalg.norm(np.cross(points[j] - points[i], points[k] - points[i]))
            for i, j, k in triples]
    return triples[int(np.argmax(area))]


def preview_plan(mapping, skeleton: Skeleton, positions) -> list[PreviewBone]:
    """What the live preview drives: every bone with markers, then the interpolated ones.

    Parameters
    ----------
    mapping : core.rig.Mapping
    skeleton : Skeleton
    positions : dict
        Marker label → (3,) current position (world, metres) of every marker of the take.

    Returns
    -------
    list of PreviewBone
        Bones solved from their markers alone get the three markers that span the largest
        triangle; one-marker aims and hinges are carried by their parent (a root is left
        out); interpolated bones follow their chain's far end when that is driven.

    Raises
    ------
    InputError
        The mapping does not fit the skeleton or the take (:func:`check_mapping`).
    """
    skeleton.check(mapping, labels=list(positions))
    plan = []
    for s, name in enumerate(skeleton.names):
        entry = mapping.get(name)
        if not entry.markers:
            continue  # fixed bones follow their parents; interpolated ones below
        markers = entry.all_markers()
        if SOLVE_MODES[entry.solve].solved_alone(len(entry.markers)):
            triple = spanning_triple([positions[m] for m in markers])
            plan.append(PreviewBone(name, "markers", tuple(markers[i] for i in triple)))
        elif skeleton.parents[s] >= 0:
            parent = skeleton.names[skeleton.parents[s]]
            plan.append(PreviewBone(name, entry.solve, markers, parent, entry.axis))
    driven = {p.bone for p in plan}
    for entry in mapping.bones:
        if "between" in SOLVE_MODES[entry.solve].needs and entry.between[1] in driven:
            chain = skeleton.chain(*entry.between)
            i = chain.index(skeleton.names.index(entry.bone)) + 1
            plan.append(PreviewBone(entry.bone, "follow", target=entry.between[1],
                                    influence=1.0 / (len(chain) + 2 - i)))
    return plan


def performance_take(figure, motion, markerset) -> Take:
    """The marker set's markers over a performance of the figure, as a take.

    Parameters
    ----------
    figure : core.rig.figure.Figure
    motion : core.rig.figure.Motion
    markerset : core.rig.markerset.MarkerSet

    Returns
    -------
    Take
        :func:`core.rig.markerset.markers_world` in Blender's axes (``up_axis = "+Z"``) at
        the motion's rate.
    """
    return Take(xyz=markers_world(markerset, figure, motion.transforms), labels=markerset.names,
                rate=motion.rate, metadata={"up_axis": "+Z", "source_file": "built-in figure"})
