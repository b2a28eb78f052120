"""Bone poses from marker trajectories: calibrate on a static frame, then solve every frame.

Conventions are :mod:`core.rig.figure`'s (Blender's): a skeleton's rest frames are
``bone.matrix_local`` (armature space, local Y along the bone), and a pose is the world
(armature-space) transform ``W_s`` of every bone, with ``W_s = W_parent @ offset_s @ [Q_s | 0]``
for a bone that inherits from its parent (``offset_s = rest_parent⁻¹ @ rest_s``) and
``W_root = [R_root @ Q_root | t]`` for the root. ``Q_s`` is Blender's pose-bone
``rotation_quaternion``, the root's pose location is ``R_root.T @ (t - head_root)``.

Calibration
-----------
On a static frame where the bones' world transforms ``S_s`` are known (by default the rest
pose: the subject stands in the rig's rest pose, with the rig placed on the markers) each
marker ``m`` a bone reads gets its local coordinates ``l = S_s⁻¹ m``.

Solve modes (per frame, vectorised over frames; see :mod:`core.rig.modes`)
--------------------------------------------------------------------------
* ``rigid`` (≥ 3 markers): the weighted Kabsch/Umeyama fit without scale: with centred
  local points ``l`` and markers ``m``, ``H = Σ w (l - l̄)(m - m̄)ᵀ = U Σ Vᵀ`` and
  ``R = V diag(1, 1, det(V Uᵀ)) Uᵀ``, ``t = m̄ - R l̄``; missing markers get weight 0 and
  the frame is solved when at least three remain (Kabsch 1976; Umeyama 1991).
* ``aim`` (two points and a neighbour): an orthonormal frame ``F(p0, p1, p2)`` with first
  axis along ``p1 - p0`` and second in the plane of ``p2``; ``R = F_world @ F_localᵀ``, so
  the aim line is matched exactly and the neighbour only sets the roll. With one marker,
  ``p0`` is the bone's head placed by its parent (a joint centre).
* ``hinge`` (one marker): with the parent's pose and ``Q = R_axis(θ)``, ``θ`` is the signed
  angle about the local axis between the calibrated and the observed marker direction.
* ``interpolate``: ``G_s = W_s R_rest_sᵀ``; the chain of ``n`` bones after ``between[0]`` up
  to ``between[1]`` shares ``A = (G_firstᵀ G_last)^(1/n)`` and ``G_s = G_parent @ A``.
* ``fixed``: ``Q = I``.

A bone whose markers (or whose parent, for the modes that need it) are missing in a frame is
not solved there: its transform is NaN and ``valid`` is False.

References: W. Kabsch, Acta Cryst. A32 (1976) 922–923; S. Umeyama, IEEE TPAMI 13 (1991)
376–380.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import InputError
from .mapping import Mapping, chain_between, check_mapping
from .modes import SOLVE_MODES

__all__ = ["Skeleton", "Calibration", "Solution", "calibrate", "solve", "local_pose",
           "kabsch", "aim_frames"]


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A rig's bones in hierarchy order (every parent before its children).

    Attributes
    ----------
    names : tuple of str
    parents : (S,) int
        Parent index, -1 for a root.
    rest : (S, 4, 4) float64
        Rest frames in armature space (Blender's ``bone.matrix_local``).
    """

    names: tuple[str, ...]
    parents: np.ndarray
    rest: np.ndarray

    def __post_init__(self):
        rest = np.asarray(self.rest, dtype=np.float64)
        parents = np.asarray(self.parents, dtype=np.int64)
        if rest.shape != (len(self.names), 4, 4) or parents.shape != (len(self.names),):
            raise InputError(f"a skeleton of {len(self.names)} bones needs rest (S, 4, 4) and "
                             f"parents (S,); got {rest.shape} and {parents.shape}")
        if np.any(parents >= np.arange(len(parents))):
            raise InputError("skeleton bones must be in hierarchy order (parents first)")
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "rest", rest)
        object.__setattr__(self, "parents", parents)

    @classmethod
    def from_figure(cls, figure) -> Skeleton:
        """The skeleton of a :class:`core.rig.figure.Figure`."""
        return cls(figure.names, figure.parents, figure.rest)

    @property
    def parent_names(self) -> tuple[str | None, ...]:
        return tuple(None if p < 0 else self.names[p] for p in self.parents)

    def check(self, mapping: Mapping, *, labels=None) -> None:
        """:func:`core.rig.mapping.check_mapping` of ``mapping`` against these bones (and a
        take's ``labels``)."""
        check_mapping(mapping, bones=self.names, parents=self.parent_names, labels=labels)

    def chain(self, first: str, last: str) -> list[int]:
        """Indices of the bones strictly between ``first`` and its descendant ``last``, from
        ``first``'s child on (an interpolated chain's inner bones)."""
        parent_of = dict(zip(self.names, self.parent_names, strict=True))
        chain = chain_between(parent_of, first, last)
        if chain is None:
            raise InputError(f"{first!r} is not an ancestor of {last!r} in the skeleton")
        return [self.names.index(n) for n in chain[:-1]]

    def offsets(self) -> np.ndarray:
        """(S, 4, 4) ``rest[parent]⁻¹ @ rest[s]`` (a root's is its rest frame)."""
        out = self.rest.copy()
        child = self.parents >= 0
        out[child] = np.linalg.inv(self.rest[self.parents[child]]) @ self.rest[child]
        return out


@dataclass(frozen=True, eq=False)
class Calibration:
    """What :func:`solve` needs: the skeleton, the mapping and per-bone local points.

    Attributes
    ----------
    skeleton : Skeleton
    mapping : Mapping
    labels : tuple of str
        The take's labels (columns of the ``xyz`` given to :func:`solve`).
    columns : dict
        Bone name → (K,) int columns of its markers (rigid, hinge: its markers; aim: the
        aim markers then the roll marker).
    local : dict
        Bone name → (K', 3) local coordinates; for a one-marker aim the first row is the
        head (0, 0, 0).
    """

    skeleton: Skeleton
    mapping: Mapping
    labels: tuple[str, ...]
    columns: dict
    local: dict


@dataclass(frozen=True, eq=False)
class Solution:
    """Solved bone poses over frames.

    Attributes
    ----------
    world : (F, S, 4, 4) float64
        Armature-space transforms ``W_s``; NaN where not solved.
    valid : (F, S) bool
    rotations : (F, S, 4) float64
        Local rotations ``Q_s`` as scipy quaternions ``(x, y, z, w)``, sign-continuous
        over each bone's solved frames; NaN where the bone or its parent is not solved.
    root_location : (F, 3) float64
        The root's pose location ``R_root.T @ (t - head_root)``; NaN where not solved.
    """

    world: np.ndarray
    valid: np.ndarray
    rotations: np.ndarray
    root_location: np.ndarray

    @property
    def posed(self) -> np.ndarray:
        """(F, S) bool: where the bone's local rotation is known (the bone and its parent
        are solved): the keys a bake writes."""
        return np.isfinite(self.rotations).all(axis=2)


def kabsch(local, observed, weights=None):
    """Rigid fits (no scale) of local points onto observed ones, for many frames at once.

    Parameters
    ----------
    local : (K, 3) array_like
        Points in the body frame.
    observed : (F, K, 3) array_like
        Their observed positions per frame (NaN where missing).
    weights : (F, K) array_like, optional
        Non-negative weights; default 1 where observed, 0 where NaN.

    Returns
    -------
    R : (F, 3, 3) float64
        Proper rotations minimising ``Σ w |R l + t - m|²``.
    t : (F, 3) float64
    ok : (F,) bool
        At least three points with weight > 0 (R, t are NaN elsewhere).
    """
    local = np.asarray(local, dtype=np.float64)
    observed = np.asarray(observed, dtype=np.float64)
    if observed.ndim != 3 or observed.shape[1:] != local.shape or local.shape[1:] != (3,):
        raise InputError(f"kabsch needs local (K, 3) and observed (F, K, 3); got "
                         f"{local.shape} and {observed.shape}")
    present = np.isfinite(observed).all(axis=2)
    w = present.astype(np.float64) if weights is None else np.asarray(weights, np.float64)
    w = np.where(present, w, 0.0)
    ok = (w > 0).sum(axis=1) >= 3
    m = np.where(present[..., None], observed, 0.0)
    total = np.where(ok, w.sum(axis=1), 1.0)
    m_bar = np.einsum("fk,fki->fi", w, m) / total[:, None]
    l_bar = np.einsum("fk,ki->fi", w, local) / total[:, None]
    h = np.einsum("fk,fki,fkj->fij", w, local[None] - l_bar[:, None], m - m_bar[:, None])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, 1, 2) @ np.swapaxes(u, 1, 2)))
    d = np.where(d == 0, 1.0, d)
    vt[:, 2] *= d[:, None]
    r = np.swapaxes(vt, 1, 2) @ np.swapaxes(u, 1, 2)
    t = m_bar - np.einsum("fij,fj->fi", r, l_bar)
    r[~ok], t[~ok] = np.nan, np.nan
    return r, t, ok


def aim_frames(p0, p1, p2) -> np.ndarray:
    """Orthonormal frames ``[e1 e2 e3]`` (columns): ``e1`` along ``p1 - p0``, ``e2`` toward ``p2``.

    Parameters
    ----------
    p0, p1, p2 : (..., 3) array_like

    Returns
    -------
    (..., 3, 3) float64
        ``e1 = (p1 - p0)/|p1 - p0|``, ``e2`` the unit part of ``p2 - p0`` normal to ``e1``,
        ``e3 = e1 × e2``; NaN where the points are missing or collinear.
    """
    p0, p1, p2 = (np.asarray(p, dtype=np.float64) for p in (p0, p1, p2))
    e1 = p1 - p0
    e1 = e1 / np.linalg.norm(e1, axis=-1, keepdims=True)
    side = p2 - p0
    e2 = side - np.sum(side * e1, axis=-1, keepdims=True) * e1
    norm = np.linalg.norm(e2, axis=-1, keepdims=True)
    e2 = np.where(norm > 1e-9, e2 / np.where(norm > 0, norm, 1.0), np.nan)
    return np.stack([e1, e2, np.cross(e1, e2)], axis=-1)


def _axis_rotation(axis: str, angle) -> np.ndarray:
    vec = np.zeros((np.size(angle), 3))
    vec[:, "XYZ".index(axis)] = np.ravel(angle)
    return Rotation.from_rotvec(vec).as_matrix()


def _plan(mapping: Mapping, skeleton: Skeleton):
    """Check the mapping's structure against the skeleton; return the world-solved bones."""
    skeleton.check(mapping)
    world = {b.bone for b in mapping.bones if SOLVE_MODES[b.solve].solved_alone(len(b.markers))}
    for s, name in enumerate(skeleton.names):
        if skeleton.parents[s] < 0 and name not in world:
            raise InputError(f"the root bone {name!r} is solved as "
                             f"{mapping.get(name).solve!r}; a root needs its own markers: "
                             "solve = \"rigid\" (3+) or \"aim\" with two markers and a roll")
    for b in mapping.bones:
        if "between" not in SOLVE_MODES[b.solve].needs:
            continue
        if b.between[1] not in world:
            raise InputError(f"bone {b.bone!r} interpolates up to {b.between[1]!r}, which is "
                             f"solved as {mapping.get(b.between[1]).solve!r}; the far end must "
                             "be rigid or a two-marker aim")
        for node in reversed(skeleton.chain(*b.between)):
            inner = mapping.get(skeleton.names[node])
            if inner.solve != "interpolate" or inner.between != b.between:
                raise InputError(f"bone {inner.bone!r} lies between {list(b.between)} but is "
                                 f"solved as {inner.solve!r}; every bone of an interpolated "
                                 f"chain must be interpolate with between = {list(b.between)}")
    return world


def calibrate(mapping: Mapping, skeleton: Skeleton, labels, static_xyz, *,
              static_transforms=None) -> Calibration:
    """Local marker coordinates of every mapped bone from one static frame.

    Parameters
    ----------
    mapping : Mapping
    skeleton : Skeleton
    labels : sequence of str, length K
        Labels of the columns of ``static_xyz`` (and of the ``xyz`` given to :func:`solve`).
    static_xyz : (K, 3) array_like
        Marker positions (armature space, metres) on the static frame; NaN where missing.
    static_transforms : (S, 4, 4) array_like, optional
        The bones' armature-space transforms on that frame; default ``skeleton.rest``.

    Raises
    ------
    InputError
        Absent bones or markers (all named), markers missing on the static frame, a rigid
        bone whose markers are collinear there, a root without its own markers.
    """
    labels = tuple(str(label) for label in labels)
    static_xyz = np.asarray(static_xyz, dtype=np.float64)
    if static_xyz.shape != (len(labels), 3):
        raise InputError(f"static_xyz must be (K, 3) with K = {len(labels)} labels; got "
                         f"{static_xyz.shape}")
    skeleton.check(mapping, labels=labels)
    _plan(mapping, skeleton)
    pose = skeleton.rest if static_transforms is None else np.asarray(static_transforms, float)
    if pose.shape != skeleton.rest.shape:
        raise InputError(f"static_transforms must be {skeleton.rest.shape}; got {pose.shape}")
    column = {label: i for i, label in enumerate(labels)}
    missing = [m for m in mapping.markers if not np.isfinite(static_xyz[column[m]]).all()]
    if missing:
        raise InputError(f"the static frame lacks the markers {missing}; calibrate on a frame "
                         "where every mapped marker is visible")
    columns, local = {}, {}
    for b in mapping.bones:
        if SOLVE_MODES[b.solve].most == 0:  # no markers: posed from other bones
            continue
        s = skeleton.names.index(b.bone)
        cols = np.array([column[m] for m in b.all_markers()], dtype=np.int64)
        inv = np.linalg.inv(pose[s])
        pts = static_xyz[cols] @ inv[:3, :3].T + inv[:3, 3]
        if b.solve == "aim" and len(b.markers) == 1:
            pts = np.vstack([np.zeros(3), pts])
        if b.solve == "rigid" and np.linalg.matrix_rank(pts[1:] - pts[0], tol=1e-3) < 2:
            raise InputError(f"the markers {list(b.markers)} of the rigid bone {b.bone!r} are "
                             "(nearly) collinear on the static frame; add a marker off the line "
                             "or solve it as \"aim\"")
        if b.solve == "aim" and not np.isfinite(aim_frames(*pts)).all():
            raise InputError(f"the aim and roll points of bone {b.bone!r} are collinear on the "
                             "static frame; choose a roll marker off the aim line")
        columns[b.bone], local[b.bone] = cols, pts
    return Calibration(skeleton, mapping, labels, columns, local)


def solve(calibration: Calibration, xyz) -> Solution:
    """Every bone's pose on every frame (see the module docstring for the modes).

    Parameters
    ----------
    calibration : Calibration
    xyz : (F, K, 3) array_like
        Marker positions in armature space (metres), columns as ``calibration.labels``;
        NaN where missing.

    Returns
    -------
    Solution
    """
    cal, skel = calibration, calibration.skeleton
    xyz = np.asarray(xyz, dtype=np.float64)
    if xyz.ndim != 3 or xyz.shape[1:] != (len(cal.labels), 3):
        raise InputError(f"xyz must be (F, {len(cal.labels)}, 3) for the calibrated labels; "
                         f"got {xyz.shape}")
    frames, count = len(xyz), len(skel.names)
    world = np.full((frames, count, 4, 4), np.nan)
    world[..., 3, :] = [0.0, 0.0, 0.0, 1.0]
    offsets, rest_r = skel.offsets(), skel.rest[:, :3, :3]
    world_solved = _plan(cal.mapping, skel)

    def place(s, rotation, translation):
        world[:, s, :3, :3], world[:, s, :3, 3] = rotation, translation

    def aim(s, pts):
        frame_w = aim_frames(*pts)
        frame_l = aim_frames(*cal.local[skel.names[s]])
        r = frame_w @ frame_l.T
        place(s, r, pts[0] - r @ cal.local[skel.names[s]][0])

    for s, name in enumerate(skel.names):  # markers alone
        if name not in world_solved:
            continue
        b, obs = cal.mapping.get(name), xyz[:, cal.columns[name]]
        if b.solve == "rigid":
            r, t, _ = kabsch(cal.local[name], obs)
            place(s, r, t)
        else:
            aim(s, [obs[:, 0], obs[:, 1], obs[:, 2]])
    done = set(world_solved)
    for s, name in enumerate(skel.names):  # then down the hierarchy
        if name in done:
            continue
        b, parent = cal.mapping.get(name), world[:, skel.parents[s]]
        base = parent @ offsets[s]
        if b.solve == "interpolate":
            _interpolate(cal, world, offsets, rest_r, b, done)
            continue
        if b.solve == "fixed":
            world[:, s] = base
        elif b.solve == "aim":
            obs = xyz[:, cal.columns[name]]
            aim(s, [base[:, :3, 3], obs[:, 0], obs[:, 1]])
        else:  # hinge
            obs = xyz[:, cal.columns[name][0]]
            seen = np.einsum("fji,fj->fi", base[:, :3, :3], obs - base[:, :3, 3])
            axis = np.eye(3)["XYZ".index(b.axis)]
            u = cal.local[name][0] - axis * (cal.local[name][0] @ axis)
            v = seen - np.outer(seen @ axis, axis)
            angle = np.arctan2(np.cross(u, v) @ axis, v @ u)
            rot = np.full((frames, 3, 3), np.nan)
            good = np.isfinite(angle)
            rot[good] = _axis_rotation(b.axis, angle[good])
            place(s, base[:, :3, :3] @ rot, base[:, :3, 3])
        done.add(name)
    valid = np.isfinite(world[..., :3, :]).all(axis=(2, 3))
    world[~valid] = np.nan
    rotations, root_location = local_pose(skel, world)
    return Solution(world, valid, rotations, root_location)


def _interpolate(cal, world, offsets, rest_r, entry, done):
    """Fill the whole interpolated chain ``between[0] → between[1]`` (once)."""
    skel = cal.skeleton
    first, last = (skel.names.index(n) for n in entry.between)
    chain = skel.chain(*entry.between)
    g_first = world[:, first, :3, :3] @ rest_r[first].T
    g_last = world[:, last, :3, :3] @ rest_r[last].T
    rel = np.swapaxes(g_first, 1, 2) @ g_last
    good = np.isfinite(rel).all(axis=(1, 2))
    step = np.full_like(rel, np.nan)
    if good.any():
        rotvec = Rotation.from_matrix(rel[good]).as_rotvec() / (len(chain) + 1)
        step[good] = Rotation.from_rotvec(rotvec).as_matrix()
    g = g_first
    for s in chain:
        g = g @ step
        parent = world[:, skel.parents[s]]
        world[:, s, :3, :3] = g @ rest_r[s]
        world[:, s, :3, 3] = parent[:, :3, :3] @ offsets[s, :3, 3] + parent[:, :3, 3]
        done.add(skel.names[s])


def local_pose(skeleton: Skeleton, world):
    """Pose-bone rotations and the root location from armature-space transforms.

    Parameters
    ----------
    skeleton : Skeleton
    world : (F, S, 4, 4) array_like
        ``W_s`` per frame; NaN where not known.

    Returns
    -------
    rotations : (F, S, 4) float64
        ``Q_s = (offset_s[:3, :3])ᵀ W_parentᵀ W_s`` (the root: ``R_rootᵀ W_root``) as scipy
        quaternions ``(x, y, z, w)``, sign-continuous over each bone's known frames.
    root_location : (F, 3) float64
        ``R_rootᵀ (t - head_root)`` of the first bone.
    """
    world = np.asarray(world, dtype=np.float64)
    frames, count = world.shape[:2]
    offsets = skeleton.offsets()
    local = np.empty((frames, count, 3, 3))
    for s in range(count):
        p = skeleton.parents[s]
        parent = np.eye(3) if p < 0 else world[:, p, :3, :3]
        local[:, s] = (offsets[s, :3, :3].T @ np.swapaxes(parent, -1, -2)) @ world[:, s, :3, :3]
    rotations = np.full((frames, count, 4), np.nan)
    for s in range(count):
        good = np.flatnonzero(np.isfinite(local[:, s]).all(axis=(1, 2)))
        if not len(good):
            continue
        q = Rotation.from_matrix(local[good, s]).as_quat()
        flips = np.einsum("fi,fi->f", q[1:], q[:-1]) < 0
        q *= np.concatenate([[1.0], np.cumprod(np.where(flips, -1.0, 1.0))])[:, None]
        rotations[good, s] = q
    root = skeleton.rest[0]
    root_location = (world[:, 0, :3, 3] - root[:3, 3]) @ root[:3, :3]
    return rotations, root_location
