"""Gap filling of labelled trajectories: splines for short gaps, rigid bodies for long ones.

A marker hidden for a few frames is filled by a cubic spline through its own samples on
both sides of the gap. A longer gap is filled from the other markers of its segment: where
at least three of them are seen, the rigid transform (Kabsch, :func:`core.track.rigid_fit.rigid_fit`)
of the segment's marker template onto them places the missing marker. The template is
learnt from the take (the mean shape, after rigid alignment, of the frames where all of the
segment's markers are seen) or, failing that, the marker set's nominal positions. With the
figure, the joints a segment shares with its neighbours (placed by the neighbours' own
markers) count as points too, so segments of three markers can be filled as well.

Filled samples get ``residual = 0`` and no cameras (C3D's convention for "interpolated")
and ``metadata["processing"]["gap_fill"]`` records what was done.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.interpolate import CubicSpline

from ..errors import InputError
from .rigid_fit import joint_links, rigid_fit

__all__ = ["gap_runs", "spline_fill", "segment_template", "rigid_fill", "fill_gaps"]


def gap_runs(valid) -> list[tuple[int, int]]:
    """``(start, stop)`` frame ranges of the runs of False in a ``(F,)`` bool array.

    ``stop`` is exclusive; a run touching the first or last frame is included.
    """
    v = np.asarray(valid, bool)
    if v.ndim != 1:
        raise InputError(f"valid must be a (F,) bool array; got shape {v.shape}")
    edges = np.diff(np.concatenate([[1], v.astype(np.int8), [1]]))
    return list(zip(np.flatnonzero(edges == -1).tolist(), np.flatnonzero(edges == 1).tolist(),
                    strict=True))


def spline_fill(xyz, *, max_gap: int = 10, context: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Fill interior gaps of one trajectory up to ``max_gap`` frames by a cubic spline.

    Parameters
    ----------
    xyz : (F, 3) array_like
        One marker's positions, NaN where missing.
    max_gap : int
        Longest gap filled (frames).
    context : int
        Valid samples on each side of the gap the spline passes through (a not-a-knot
        cubic; linear with fewer than four samples in all).

    Returns
    -------
    filled : (F, 3) float64
    done : (F,) bool
        True at the samples filled here.
    """
    out = np.array(xyz, dtype=np.float64)
    if out.ndim != 2 or out.shape[1] != 3:
        raise InputError(f"xyz must be (F, 3); got shape {out.shape}")
    if int(context) < 1 or int(max_gap) < 0:
        raise InputError(f"context must be >= 1 sample and max_gap >= 0 frames; got {context} "
                         f"and {max_gap}")
    valid = np.isfinite(out).all(axis=1)
    done = np.zeros(len(out), bool)
    for start, stop in gap_runs(valid):
        if start == 0 or stop == len(out) or stop - start > max_gap:
            continue
        before = np.flatnonzero(valid[:start])[-context:]
        after = np.flatnonzero(valid[stop:])[:context] + stop
        known = np.concatenate([before, after])
        frames = np.arange(start, stop)
        if len(known) >= 4:
            out[frames] = CubicSpline(known, out[known], axis=0)(frames)
        else:
            out[frames] = np.stack([np.interp(frames, known, out[known, k]) for k in range(3)],
                                   axis=1)
        done[frames] = True
    return out, done


def segment_template(xyz, nominal=None) -> np.ndarray | None:
    """The rigid shape of a segment's markers, learnt from the frames where all are seen.

    Parameters
    ----------
    xyz : (F, K, 3) array_like
        The segment's K markers over the take (NaN where missing).
    nominal : (K, 3) array_like, optional
        Returned when no frame has every marker.

    Returns
    -------
    (K, 3) float64 or None
        Positions in the frame of the first complete frame: the mean of every complete frame
        rigidly aligned onto it (two rounds), or ``nominal`` (None if not given or not finite).
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    full = np.isfinite(xyz).all(axis=(1, 2))
    if not full.any():
        if nominal is None or not np.isfinite(nominal).all():
            return None
        return np.array(nominal, dtype=np.float64)
    frames = xyz[full]
    template = frames[0]
    for _ in range(2):
        r, t, _ = rigid_fit(frames, np.broadcast_to(template, frames.shape))
        template = (np.einsum("fij,fkj->fki", r, frames) + t[:, None]).mean(axis=0)
    return template


def rigid_fill(xyz, template, *, frames=None, marker: int, joints=None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Place ``marker`` from the segment's other markers where at least three are seen.

    Parameters
    ----------
    xyz : (F, K, 3) array_like
        The segment's markers.
    template : (K, 3) array_like
        Their rigid shape (:func:`segment_template`).
    frames : (G,) int array_like, optional
        The frames to fill (default: every frame where ``marker`` is missing).
    marker : int
        Column of the marker to fill.
    joints : tuple of (J, 3) and (F, J, 3) array_like, optional
        Joint points in the template's frame and in the world per frame (NaN where
        unknown), which count like markers; then one other marker and two joints, or two
        and one, are enough.

    Returns
    -------
    (G, 3) float64
        Positions, NaN where fewer than three points (at least one a marker) are seen.
    (G,) int
        The frames.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    template = np.asarray(template, dtype=np.float64)
    if xyz.ndim != 3 or template.shape != (xyz.shape[1], 3):
        raise InputError(f"xyz must be (F, K, 3) and template (K, 3); got shapes {xyz.shape} "
                         f"and {template.shape}")
    if frames is None:
        frames = np.flatnonzero(~np.isfinite(xyz[:, marker]).all(axis=1))
    frames = np.asarray(frames, dtype=int)
    local, world = template, xyz[frames]
    seen = np.isfinite(world).all(axis=2)
    seen[:, marker] = False
    markers_seen = seen.sum(axis=1)
    if joints is not None:
        joint_local = np.asarray(joints[0], np.float64).reshape(-1, 3)
        joint_world = np.asarray(joints[1], np.float64)[frames]
        local = np.concatenate([template, joint_local])
        world = np.concatenate([world, joint_world], axis=1)
        seen = np.concatenate([seen, np.isfinite(joint_world).all(axis=2)], axis=1)
    out = np.full((len(frames), 3), np.nan)
    ok = (seen.sum(axis=1) >= 3) & (markers_seen >= 1)
    if ok.any():
        r, t, _ = rigid_fit(np.broadcast_to(local, world[ok].shape), world[ok], seen[ok])
        out[ok] = r @ template[marker] + t
    return out, frames


def _segment_poses(xyz, template):
    """Per frame ``(R, t, ok)`` of a segment from its own markers (three or more seen)."""
    seen = np.isfinite(xyz).all(axis=2)
    r, t, _ = rigid_fit(np.broadcast_to(template, xyz.shape), xyz, seen)
    return r, t, seen.sum(axis=1) >= 3


def _fill_rigid(take, markerset, figure, xyz, filled, report):
    """Rigid fills in place (``xyz``, ``filled``, ``report``); returns the samples filled."""
    column = {label: k for k, label in enumerate(take.labels)}
    groups, templates, framed = [], [], []
    for seg in markerset.segments:
        members = [m for m in markerset.markers_of(seg) if markerset.names[m] in column]
        if len(members) < 3:
            continue
        cols = [column[markerset.names[m]] for m in members]
        nominal = markerset.positions[members]
        template = segment_template(take.xyz[:, cols], nominal)
        if template is None:
            continue
        framed.append(bool(np.isfinite(nominal).all()))
        if framed[-1]:  # express the learnt shape in the segment's frame
            r, t, _ = rigid_fit(template, nominal)
            template = template @ r.T + t
        groups.append((seg, np.array(members), cols))
        templates.append(template)
    links = joint_links(markerset, figure, [(seg, m) for seg, m, _ in groups])
    poses = {}
    count = 0
    for g, (_, _, cols) in enumerate(groups):
        shared = [(o, own, theirs) for o, own, theirs, length in links[g]
                  if length == 0.0 and framed[g] and framed[o]]
        if len(cols) < 4 and not shared:
            continue  # three markers and no joints: two are left when one is missing
        joints = None
        if shared:
            world = []
            for o, _, theirs in shared:
                if o not in poses:
                    poses[o] = _segment_poses(take.xyz[:, groups[o][2]], templates[o])
                r, t, ok = poses[o]
                world.append(np.where(ok[:, None], r @ theirs + t, np.nan))
            joints = (np.array([own for _, own, _ in shared]), np.stack(world, axis=1))
        for j, col in enumerate(cols):
            gaps = np.flatnonzero(~np.isfinite(xyz[:, col]).all(axis=1))
            if not len(gaps):
                continue
            pos, frames = rigid_fill(take.xyz[:, cols], templates[g], frames=gaps, marker=j,
                                     joints=joints)
            ok = np.isfinite(pos).all(axis=1)
            xyz[frames[ok], col] = pos[ok]
            filled[frames[ok], col] = True
            if ok.any():
                report.setdefault(take.labels[col], {})["rigid"] = int(ok.sum())
                count += int(ok.sum())
    return count


def fill_gaps(take, markerset=None, *, figure=None, max_spline_gap: int = 10,
              rigid: bool = True, context: int = 3):
    """Fill the gaps of a take: splines for short ones, the segment's rigid body for the rest.

    Parameters
    ----------
    take : core.take.Take
    markerset : MarkerSet, optional
        Needed for rigid filling: which labels share a segment (segments with at least
        four markers in the take, so that three remain when one is missing) and, where no
        frame shows a whole segment, the nominal positions.
    figure : core.rig.figure.Figure, optional
        The figure of the marker set: the joints a segment shares with its neighbours
        (:func:`core.track.rigid_fit.joint_links`), placed by the neighbours' own markers, count
        as points of the rigid fit, so three-marker segments are filled too (two markers
        and a joint, or one marker and two joints).
    max_spline_gap : int
        Interior gaps up to this many frames are filled by :func:`spline_fill`.
    rigid : bool
        Fill the other gaps (longer ones and those at the ends of the take) by
        :func:`rigid_fill` where three other markers of the segment are seen.
    context : int
        Valid samples on each side a spline passes through.

    Returns
    -------
    core.take.Take
        Filled samples have residual 0 and camera count 0;
        ``metadata["processing"]["gap_fill"]`` has the settings and, per label, the samples
        filled by each method.
    """
    if int(max_spline_gap) < 0:
        raise InputError(f"max_spline_gap must be >= 0 frames; got {max_spline_gap}")
    xyz = take.xyz.copy()
    filled = np.zeros(take.valid().shape, bool)
    report = {}
    for k, label in enumerate(take.labels):
        xyz[:, k], done = spline_fill(take.xyz[:, k], max_gap=max_spline_gap, context=context)
        filled[:, k] |= done
        if done.any():
            report.setdefault(label, {})["spline"] = int(done.sum())
    rigid_count = 0
    if rigid and markerset is not None:
        rigid_count = _fill_rigid(take, markerset, figure, xyz, filled, report)
    residual = np.where(filled, 0.0, take.residual)
    cameras = np.where(filled, 0, take.cameras)
    mask = None if take.camera_mask is None else np.where(filled, 0, take.camera_mask)
    meta = dict(take.metadata)
    processing = dict(meta.get("processing", {}))
    processing["gap_fill"] = {
        "max_spline_gap": int(max_spline_gap),
        "rigid": bool(rigid and markerset is not None),
        "figure": None if figure is None else figure.name,
        "context": int(context),
        "spline_samples": int(filled.sum() - rigid_count),
        "rigid_samples": rigid_count,
        "unfilled_samples": int((~np.isfinite(xyz).all(axis=2)).sum()),
        "markers": report,
    }
    meta["processing"] = processing
    return replace(take, xyz=xyz, residual=residual, cameras=cameras, camera_mask=mask,
                   metadata=meta)
