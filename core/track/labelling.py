"""Automatic labelling of tracks from the rigid geometry of a marker set.

Tracks (:mod:`core.track.tracking`) carry identity over time but have no names. The labeller gives
each track the marker-set label it is, at the start of a take and whenever a marker comes
back after an occlusion, from what the marker set knows: the nominal positions of the
markers on each segment (so their pairwise distances, which no motion of a rigid segment
changes, :meth:`core.rig.markerset.MarkerSet.rigid_distances`) and the ``[[distances]]``
constraints.

Per frame (:meth:`Labeller.step`, online; :func:`label_tracks` runs it over a whole take)
----------------------------------------------------------------------------------------
1. *Carry.* A labelled track keeps its label.
2. *Check.* Every labelled pair on one rigid segment (and every ``[[distances]]`` pair)
   must be within ``check`` × its tolerance of its nominal distance; where one is broken
   (after a swap or a wrong reconnection) the whole segment loses its labels and is
   labelled afresh in the same frame.
3. *Predict.* On a segment with at least three of its markers labelled, the rigid
   transform of the nominal positions onto them (:func:`rigid_fit`, Kabsch) predicts the
   missing markers; an unlabelled track within ``tolerance`` of a prediction takes the
   label (the Hungarian method when several markers are missing).
4. *Search.* On a segment with fewer labelled, the labels are searched: a depth-first
   search assigns unlabelled tracks to the segment's missing markers so that every
   pairwise distance — to the labelled ones and among the new ones — is within tolerance
   of its nominal value, keeps the solutions with the most markers (at least three in
   all), and accepts the best only if the proper-rotation fit of the nominal positions has
   an RMS within tolerance (a mirror image of four or more markers fails it; the marker
   set's left-right asymmetry makes a left↔right labelling fail the distances already) and
   no other solution fits nearly as well (``ambiguity``); otherwise the segment waits for
   a later frame.
5. *Retries.* A track left unlabelled (a reflection, or a marker whose segment is too
   hidden to tell) is tried again after 1, 2, 4, 8 and then every 16 frames; a frame is
   tried when one of its unlabelled tracks is due, with all of them as candidates.
6. *Hinges.* A marker on a one-marker ``hinge`` segment lies, in its parent's frame, on a
   circle about the hinge axis through the joint; with the figure given, the unlabelled
   track nearest that circle (within ``tolerance``) takes its label.

:func:`label_tracks` labels every track, the tentative ones too, and gives each newly labelled
confirmed track its label back to the track's first frame; :func:`core.track.takes.
labelled_take` turns tracks and labels into a :class:`~core.take.Take`.
"""


from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..errors import InputError
from .rigid_fit import joint_links, rigid_fit, segment_groups

__all__ = ["Labeller", "label_tracks"]


class Labeller:
    """Online labeller: one :meth:`step` per frame with the frame's tracked points.

    Parameters
    ----------
    markerset : MarkerSet
        Needs nominal positions on the segments to be labelled.
    figure : core.rig.figure.Figure, optional
        The figure the positions are for. Without it there are no joint points and no hinge
        circles: one-marker hinge segments, and segments whose markers map onto themselves
        under a half-turn (the four of the pelvis and of the head in ``primas_body``), stay
        unlabelled.
    tolerance : float
        Distance tolerance (metres) of the nominal distances and of the predictions;
        ``[[distances]]`` entries on one segment bring their own.
    check : float
        A labelled pair is broken when off by more than ``check`` × its tolerance.
    ambiguity : float
        A search's best solution is accepted only if the next different one has an RMS at
        least ``ambiguity`` times larger, or (solutions of a set symmetric under a
        rotation) is turned from the fitted neighbours by ``turn_margin`` degrees less.
    joint_tolerance : float
        How far (metres) a solution may put a joint from where a fitted neighbour has it
        (for neighbours joined through one moving marker-less segment, like the head
        through the neck: how far off that segment's length the joints may be).
    turn_margin : float
        Degrees; see ``ambiguity``.
    max_nodes : int
        Cap on one search's depth-first nodes (a search beyond it gives up for the frame).

    Notes
    -----
    Joint points need the figure: the joint of two segments joined directly or through
    ``fixed`` segments is one point, the child's head, known in both frames
    (``figure.offsets``), so two markers and the joint place a segment, and a mirror or
    upside-down labelling of a symmetric set puts its joints far off.
    """

    def __init__(self, markerset, figure=None, *, tolerance: float = 0.006,
                 check: float = 2.0, ambiguity: float = 2.0, joint_tolerance: float = 0.03,
                 turn_margin: float = 60.0, max_nodes: int = 20000):
        if not tolerance > 0 or not check >= 1 or not ambiguity >= 1:
            raise InputError(f"need tolerance > 0, check >= 1, ambiguity >= 1; got "
                             f"{tolerance}, {check}, {ambiguity}")
        self.markerset, self.tolerance, self.check = markerset, tolerance, check
        self.ambiguity, self.max_nodes = ambiguity, max_nodes
        self.joint_tolerance, self.turn_margin = joint_tolerance, turn_margin
        n = len(markerset)
        pos = markerset.positions
        self._groups = segment_groups(markerset)
        self._group_of = np.full(n, -1)
        tol = np.full((n, n), tolerance)
        nominal = np.linalg.norm(pos[:, None] - pos[None], axis=2)
        for (a, b), d, t in zip(markerset.pairs, markerset.distances, markerset.tolerances,
                               strict=True):
            nominal[a, b] = nominal[b, a] = d
            tol[a, b] = tol[b, a] = max(t, 1e-4)
        self._nominal, self._tol = nominal, tol
        pairs = set()
        for g, (_, idx) in enumerate(self._groups):
            self._group_of[idx] = g
            pairs |= {(a, b) for a in idx for b in idx if a < b}
        pairs |= {(min(a, b), max(a, b)) for a, b in markerset.pairs}
        self._pairs = np.array(sorted(pairs), dtype=int).reshape(-1, 2)
        self._hinges = self._hinge_circles(markerset, figure)
        self._links = joint_links(markerset, figure, self._groups)
        self._rest = [np.eye(3) if figure is None else figure.rest[figure.index(name)][:3, :3]
                      for name, _ in self._groups]
        self._fits: dict = {}
        self._label_of = np.full(0, -1, np.int64)  # by track id
        self._retry = np.zeros(0, np.int64)  # by track id: frame of the next try
        self._tries = np.zeros(0, np.int64)  # by track id: failed tries so far
        self._frame = -1
        self._holder = np.full(n, -1, np.int64)  # by marker
        self.new_labels: list[tuple[int, int]] = []
        """``(track id, marker)`` pairs labelled in the last step."""
        self._deferred = None  # (ids, xyz, on) of a step whose search is deferred

    def _hinge_circles(self, markerset, figure):
        """Per hinge marker: (marker, parent group, centre, axis, h0, r0) in the parent frame."""
        if figure is None:
            return []
        out = []
        groups = {name: g for g, (name, _) in enumerate(self._groups)}
        for seg, parent, mode in zip(markerset.segments, markerset.parents,
                                     markerset.solve, strict=True):
            if mode != "hinge" or parent not in groups:
                continue
            offset = figure.offsets[figure.index(seg)]
            axis = offset[:3, "XYZ".index(markerset.options[seg]["axis"])]
            centre = offset[:3, 3]
            for m in markerset.markers_of(seg):
                if not np.isfinite(markerset.positions[m]).all():
                    continue
                v = offset[:3, :3] @ markerset.positions[m]
                h0 = v @ axis
                out.append((int(m), groups[parent], centre, axis, h0,
                            np.linalg.norm(v - h0 * axis)))
        return out

    def _fit(self, g, pos):
        """Rigid fit ``(R, t)`` of group ``g`` from its labelled markers this frame, or None."""
        if g not in self._fits:
            idx = self._groups[g][1]
            have = np.isfinite(pos[idx, 0])
            fit = None
            if have.sum() >= 3:
                r, t, rms = rigid_fit(self.markerset.positions[idx[have]], pos[idx[have]])
                fit = (r, t) if rms <= self.tolerance else None
            self._fits[g] = fit
        return self._fits[g]

    def _joints_agree(self, g, r, t, pos):
        """Whether the fitted neighbours' joints agree with the pose ``(r, t)`` of ``g``, and
        the summed angle (degrees) of its rotations relative to them, from the rest pose."""
        angle = 0.0
        for other, own, theirs, length in self._links[g]:
            fit = self._fit(other, pos)
            if fit is None:
                continue
            gap = np.linalg.norm(r @ own + t - (fit[0] @ theirs + fit[1]))
            if abs(gap - length) > self.joint_tolerance:
                return False, angle
            rel = (r @ self._rest[g].T).T @ (fit[0] @ self._rest[other].T)
            angle += np.degrees(np.arccos(np.clip((np.trace(rel) - 1) / 2, -1.0, 1.0)))
        return True, angle

    def labels_of(self, ids) -> np.ndarray:
        """(N,) marker index currently given to each track id (-1: none)."""
        ids = np.asarray(ids, np.int64)
        out = np.full(len(ids), -1, np.int64)
        ok = (ids >= 0) & (ids < len(self._label_of))
        out[ok] = self._label_of[ids[ok]]
        return out

    def _give(self, track_id, marker):
        old = self._holder[marker]
        if old >= 0:
            self._label_of[old] = -1
            self._retry[old], self._tries[old] = self._frame, 0
        self._holder[marker] = track_id
        self._label_of[track_id] = marker
        self.new_labels.append((int(track_id), int(marker)))

    def _drop(self, track_id):
        m = self._label_of[track_id]
        if m >= 0:
            self._holder[m] = -1
            self._label_of[track_id] = -1
            self._retry[track_id], self._tries[track_id] = self._frame, 0

    def step(self, ids, xyz, *, defer: bool = False) -> np.ndarray:
        """Label the frame's tracked points.

        Parameters
        ----------
        ids : (N,) int
            Track id of each point (-1: on no track; such points are not labelled).
        xyz : (N, 3) array_like
            Positions (metres).
        defer : bool
            Carry and check the labels now, and leave the search for the unlabelled tracks
            that are due (steps 3 to 6) to :meth:`finish`, called once the frame has been
            used (a live host publishes first): what it finds counts from the next frame
            on, the labels returned being the carried and checked ones. The state after
            :meth:`finish` is the same as after an undeferred step.

        Returns
        -------
        (N,) int64
            Marker index (into ``markerset.names``) of each point, -1 where unlabelled.
        """
        self.finish()  # a deferred search not finished yet: its frame's state is unchanged
        ids = np.asarray(ids, np.int64)
        xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
        if ids.shape != (len(xyz),):
            raise InputError(f"ids must be (N,) for xyz of shape {xyz.shape}; got {ids.shape}")
        self.new_labels = []
        self._frame += 1
        grow = ids.max(initial=-1) + 1 - len(self._label_of)
        if grow > 0:
            self._label_of = np.concatenate([self._label_of, np.full(grow, -1, np.int64)])
            self._retry = np.concatenate([self._retry, np.full(grow, self._frame)])
            self._tries = np.concatenate([self._tries, np.zeros(grow, np.int64)])
        on = (ids >= 0) & np.isfinite(xyz).all(axis=1)
        self._check(ids, xyz, on)
        self._deferred = (ids, xyz, on)
        if not defer:
            self.finish()
        labels = self.labels_of(ids)
        labels[~on] = -1
        return labels

    def finish(self) -> None:
        """Run the search that :meth:`step` with ``defer=True`` left (nothing otherwise)."""
        if self._deferred is None:
            return
        ids, xyz, on = self._deferred
        self._deferred = None
        labels = self.labels_of(ids)
        # unlabelled tracks are tried when new, then after 1, 2, 4, ... 16 frames; a try
        # uses every unlabelled track of the frame
        eligible = on & (labels < 0)
        if np.any(self._retry[ids[eligible]] <= self._frame):
            self._label_groups(ids, xyz, on, eligible)
            free = np.flatnonzero(eligible & (self.labels_of(ids) < 0))
            if len(free) and self._hinges:
                self._fits = {}
                self._label_hinges(ids, xyz, self._positions(ids, xyz, on), free)
            failed = ids[eligible & (self.labels_of(ids) < 0)]
            self._tries[failed] += 1
            # the exponent capped before the power: 2 ** 63 and beyond overflow int64 (a
            # track failing 64 times would otherwise be retried every frame)
            wait = 2 ** np.minimum(self._tries[failed] - 1, 4)
            self._retry[failed] = self._frame + wait

    def _positions(self, ids, xyz, on):
        pos = np.full((len(self.markerset), 3), np.nan)
        lab = self.labels_of(ids)
        ok = on & (lab >= 0)
        pos[lab[ok]] = xyz[ok]
        return pos

    def _check(self, ids, xyz, on):
        """Drop every label of a segment with a broken pair (distances alone cannot always
        tell which marker is wrong: a swap of two of three breaks the third's pairs)."""
        if not len(self._pairs):
            return
        pos = self._positions(ids, xyz, on)
        a, b = self._pairs.T
        d = np.linalg.norm(pos[a] - pos[b], axis=1)
        bad = np.isfinite(d) & (np.abs(d - self._nominal[a, b]) > self.check * self._tol[a, b])
        if not bad.any():
            return
        suspects = np.concatenate([a[bad], b[bad]])
        groups = np.unique(self._group_of[suspects])
        members = [self._groups[g][1] for g in groups if g >= 0]
        loose = suspects[self._group_of[suspects] < 0]
        for m in np.unique(np.concatenate(members + [loose])):
            if self._holder[m] >= 0:
                self._drop(self._holder[m])

    def _label_groups(self, ids, xyz, on, eligible):
        """Rounds of prediction and search until no group gains a label."""
        while True:
            self._fits = {}
            pos = self._positions(ids, xyz, on)
            free = np.flatnonzero(eligible & (self.labels_of(ids) < 0))
            if not len(free):
                return
            proposals = []  # (rms, [(marker, point row)])
            cand = xyz[free]
            for g, (_, idx) in enumerate(self._groups):
                have = np.isfinite(pos[idx, 0])
                if have.all():
                    continue
                found = self._predict(g, idx, pos, cand, free)
                proposals += found
                if not found and have.sum() < 3:
                    found = self._search(g, idx, have, pos, cand, free)
                    if found is not None:
                        proposals.append(found)
            used, gained = set(), False
            for _, pairs in sorted(proposals, key=lambda p: p[0]):
                rows = {r for _, r in pairs}
                if rows & used or any(self._holder_present(m, ids) for m, _ in pairs):
                    continue
                used |= rows
                gained = True
                for m, r in pairs:
                    self._give(ids[r], m)
            if not gained:
                return

    def _holder_present(self, marker, ids):
        h = self._holder[marker]
        return h >= 0 and bool(np.any(ids == h))

    def _fit_with_joints(self, g, pos):
        """Rigid fit of group ``g`` from its labelled markers and the joint points its fitted
        neighbours give (shared joints only), or None with fewer than three points or a fit
        worse than the tolerance."""
        idx = self._groups[g][1]
        have = np.isfinite(pos[idx, 0])
        joint_local, joint_world = self._joint_anchors(g, pos)
        local = np.concatenate([self.markerset.positions[idx[have]], joint_local])
        world = np.concatenate([pos[idx[have]], joint_world])
        if len(local) < 3 or not have.any():
            return None
        r, t, rms = rigid_fit(local, world)
        return (r, t) if rms <= self.tolerance else None

    def _predict(self, g, idx, pos, cand, free):
        fit = self._fit(g, pos) if np.isfinite(pos[idx, 0]).sum() >= 3 else \
            self._fit_with_joints(g, pos)
        if fit is None:
            return []
        r, t = fit
        p = self.markerset.positions
        missing = idx[~np.isfinite(pos[idx, 0])]
        pred = p[missing] @ r.T + t
        d = np.linalg.norm(pred[:, None] - cand[None], axis=2)
        cost = np.where(d < self.tolerance, d, 1e9)
        rows, cols = linear_sum_assignment(cost)
        keep = cost[rows, cols] < 1e9
        return [(float(cost[i, j]), [(int(missing[i]), int(free[j]))])
                for i, j in zip(rows[keep], cols[keep], strict=True)]

    def _joint_anchors(self, g, pos):
        """Shared joint points of group ``g`` given by its fitted neighbours: local (J, 3)
        and world (J, 3)."""
        local, world = [], []
        for other, own, theirs, length in self._links[g]:
            fit = self._fit(other, pos) if length == 0.0 else None
            if fit is not None:
                local.append(own)
                world.append(fit[0] @ theirs + fit[1])
        return np.array(local).reshape(-1, 3), np.array(world).reshape(-1, 3)

    def _search(self, g, idx, have, pos, cand, free):
        anchors, missing = idx[have], idx[~have]
        p = self.markerset.positions
        joint_local, joint_world = self._joint_anchors(g, pos)
        need = 3 - len(anchors) - len(joint_local)
        nom, tol = self._nominal, self._tol
        d_ca = np.linalg.norm(cand[:, None] - pos[anchors][None], axis=2)  # (n, a)
        d_cj = np.linalg.norm(cand[:, None] - joint_world[None], axis=2)  # (n, j)
        d_cc = np.linalg.norm(cand[:, None] - cand[None], axis=2)
        allowed = []
        for m in missing:
            ok = np.all(np.abs(d_ca - nom[m, anchors]) < tol[m, anchors], axis=1)
            d_mj = np.linalg.norm(joint_local - p[m], axis=1)
            allowed.append(np.flatnonzero(ok & np.all(np.abs(d_cj - d_mj) < self.tolerance,
                                                      axis=1)))
        solutions = []
        nodes = 0

        def dfs(level, chosen):
            nonlocal nodes
            nodes += 1
            if nodes > self.max_nodes:
                return
            if level == len(missing):
                if len(chosen) >= max(need, 1):
                    solutions.append(list(chosen))
                return
            if len(chosen) + len(missing) - level - 1 >= need:
                dfs(level + 1, chosen)  # this marker hidden
            m = missing[level]
            # the candidates not chosen yet whose distances to the chosen ones fit (one
            # vectorised test per chosen marker, in the order of allowed[level])
            fits = allowed[level]
            for mm, cc in chosen:
                fits = fits[(fits != cc) & (np.abs(d_cc[fits, cc] - nom[m, mm]) < tol[m, mm])]
            for c in fits.tolist():
                chosen.append((m, c))
                dfs(level + 1, chosen)
                chosen.pop()

        dfs(0, [])
        if not solutions or nodes > self.max_nodes:
            return None
        most = max(len(s) for s in solutions)
        scored = []
        for s in solutions:
            if len(s) < most:
                continue
            markers = np.concatenate([anchors, [m for m, _ in s]]).astype(int)
            world = np.concatenate([pos[anchors], cand[[c for _, c in s]], joint_world])
            r, t, rms = rigid_fit(np.concatenate([p[markers], joint_local]), world)
            if rms <= self.tolerance:
                agree, angle = self._joints_agree(g, r, t, pos)
                if agree:
                    scored.append((float(rms), angle, s))
        if not scored:
            return None
        scored.sort(key=lambda x: x[0])
        close = [x for x in scored if x[0] < self.ambiguity * max(scored[0][0], 1e-4)]
        if len(close) > 1:  # symmetric under a rotation: the one turned least from its neighbours
            close.sort(key=lambda x: x[1])
            if close[1][1] - close[0][1] < self.turn_margin:
                return None
        best_rms, _, best = close[0]
        return best_rms, [(int(m), int(free[c])) for m, c in best]

    def _label_hinges(self, ids, xyz, pos, free):
        cand = xyz[free]
        taken = set()
        for m, g, centre, axis, h0, r0 in self._hinges:
            if np.isfinite(pos[m, 0]) or self._holder_present(m, ids):
                continue
            fit = self._fit(g, pos) or self._fit_with_joints(g, pos)
            if fit is None:
                continue
            r, t = fit
            q = (cand - t) @ r - centre  # parent frame, relative to the joint
            h = q @ axis
            radial = np.linalg.norm(q - h[:, None] * axis, axis=1)
            d = np.hypot(h - h0, radial - r0)
            d[[i for i in range(len(d)) if i in taken]] = np.inf
            order = np.argsort(d)
            if not len(order) or d[order[0]] > self.tolerance:
                continue
            if len(order) > 1 and d[order[1]] < self.ambiguity * max(d[order[0]], 1e-4):
                continue
            taken.add(int(order[0]))
            self._give(ids[free[order[0]]], m)


def label_tracks(tracks, markerset, figure=None, **options) -> np.ndarray:
    """Label every track of a take, frame by frame, with labels carried back.

    Parameters
    ----------
    tracks : core.track.tracking.Tracks
    markerset : MarkerSet
    figure : core.rig.figure.Figure, optional
        For markers on one-marker hinge segments (see :class:`Labeller`).
    **options
        Passed to :class:`Labeller` (``tolerance``, ``check``, ``ambiguity``, ...).

    Returns
    -------
    (F, L) int64
        Marker index of the point in each lane of ``tracks`` per frame, -1 where unlabelled
        or not seen. Every track is labelled, the tentative ones never confirmed
        (:attr:`~core.track.tracking.Tracks.confirmed`) too: a marker seen for one frame is
        identified by the same geometry as any other. A confirmed track labelled at frame
        ``f`` also gets the label at its earlier frames where no other track had it; a
        tentative one only where it was identified (its first sample may be a ghost that
        the young track took before the marker).
    """
    labeller = Labeller(markerset, figure, **options)
    valid = tracks.valid()
    confirmed = np.ones(len(tracks.ids), bool) if tracks.confirmed is None else tracks.confirmed
    labels = np.full(valid.shape, -1, np.int64)
    for f in range(len(valid)):
        on = valid[f]
        labels[f, on] = labeller.step(tracks.track[f, on], tracks.xyz[f, on])
        for tid, m in labeller.new_labels:
            t = int(np.searchsorted(tracks.ids, tid))
            start, lane = int(tracks.first[t]), int(tracks.lane[t])
            if start >= f or not confirmed[t]:
                continue
            span = slice(start, f)
            held = (labels[span] == m).any(axis=1)
            back = valid[span, lane] & (labels[span, lane] < 0) & ~held
            labels[span, lane][back] = m
    return labels
