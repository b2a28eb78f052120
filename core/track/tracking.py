"""Tracking: identity of unlabelled 3-D points over frames.

Reconstruction gives, per frame, an unordered set of points. The tracker links them into
tracks, frame after frame, so that each physical marker keeps one track id while it is seen
and through short occlusions. It runs online (:meth:`Tracker.step`, one call per frame, as the
live host needs) and offline (:func:`track`, which hands back every track, the tentative ones
too, each from its first frame).

Per frame
---------
1. *Prediction.* Each track predicts its position from its past frames: constant velocity,
   ``p̂ = p_last + v g`` with ``g`` the frames since it was last seen and ``v`` its last
   velocity (per frame), or constant acceleration ``p̂ = p_last + v g + a g² / 2``.
2. *The gate of each track* adapts to its own motion. A track keeps the RMS ``s`` of its
   recent prediction residuals (``|point - p̂|``; an exponentially weighted mean of their
   squares, weight 0.2 for the newest; a new track starts from the median of the
   established tracks', so one born into jittery data expects the jitter of the others).
   With the constant-velocity model the residual is the track's change of velocity per
   frame: its acceleration times ``Δt²``, plus the noise. Its gate is
   ``clip(max(2.5 s, 0.3 |v|), gate, max_gate)``: two and a half times its residual RMS,
   and at least 0.3 of its speed per frame ``|v|`` (a marker turning by 0.3 rad per frame
   lands that far off the straight line: a bat tip at 25 m/s on a circle of 0.85 m at
   100 Hz), never less than ``gate`` nor more than ``max_gate``. Clean markers (residuals
   of a millimetre) keep the ``gate`` of 2 cm; a hand at 10 m/s on a 0.5 m circle (2 cm
   residuals at 100 Hz) gets 5 cm; the keypoints of a markerless model, jittering by
   centimetres, get what their jitter needs, and a jump beyond it (a detection slipping
   to a wrong place for a frame or two) starts a short track of its own while the track
   carries on across it. A track lost for ``g - 1`` frames has its gate grown by
   ``max_accel (g Δt)² / 2`` (the distance a marker can stray from the constant-velocity
   prediction), still at most ``max_gate``; a young track without a velocity yet has
   ``max_speed g Δt``.
3. *Gated assignment, in three passes.* Tracks seen in the previous frame with a velocity
   are assigned first: the Hungarian method (:func:`scipy.optimize.linear_sum_assignment`)
   on the squared distances between predictions and points, pairs farther apart than the
   track's gate forbidden. This is how tracks resolve ambiguities a single frame cannot
   (section 5.1 of the paper): of two candidates, e.g. a marker and a ghost next to it,
   the track takes the one consistent with its past, and two markers passing close to each
   other keep their identities. The remaining points then go to the tracks lost for up to
   ``max_gap`` frames, and what is left to the young tracks, each pass by the Hungarian
   method on distances divided by each track's gate: a track that knows its velocity
   knows better where its marker is than one seen once (a jittering keypoint coming back
   from a slip goes back to its track, not to the slip's).
4. *Births and deaths.* A point left over starts a tentative track, confirmed after
   ``confirm`` consecutive frames (a ghost seen in one frame never is); a tentative track
   that misses a frame dies, and a confirmed one dies when unseen for more than
   ``max_gap`` frames. A marker reappearing later starts a new track; labelling
   (:mod:`core.track.labelling`) gives it its identity back.

Every point is on a track: :func:`track` keeps the tentative tracks that never got
confirmed (a ghost, a marker seen for a frame, the pieces of a bat tip too fast to link)
beside the confirmed ones (:attr:`Tracks.confirmed` tells them apart), and a confirmed
track holds its tentative frames from its first one, so the take built from the tracks
(:mod:`core.track.takes`) holds every reconstructed point.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..errors import InputError

__all__ = ["Tracker", "Tracks", "track"]

_FORBIDDEN = 1e12
_SIGMAS = 2.5  # a track's gate: this many times the RMS of its prediction residuals
_SPEED_SHARE = 0.3  # ... and at least this share of its speed per frame
_WEIGHT = 0.2  # weight of the newest squared residual in the track's running mean


def _points(xyz, residual, cameras):
    xyz = np.asarray(xyz, dtype=np.float64)
    if xyz.size == 0:
        xyz = xyz.reshape(0, 3)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise InputError(f"a frame's points must be an (N, 3) array; got shape {xyz.shape}")
    n = len(xyz)
    residual = np.full(n, np.nan) if residual is None else np.asarray(residual, np.float64)
    cameras = np.zeros(n, np.int64) if cameras is None else np.asarray(cameras)
    mask = None
    if cameras.ndim == 2 and len(cameras) == n:  # (N, C) bool: which cameras saw each point
        used = cameras[:, :7].astype(bool)
        mask = (used * (1 << np.arange(used.shape[1]))).sum(axis=1).astype(np.uint8)
        cameras = cameras.astype(bool).sum(axis=1)
    if residual.shape != (n,) or cameras.shape != (n,):
        raise InputError(f"residual and cameras must have one entry per point ({n}); got "
                         f"shapes {residual.shape} and {cameras.shape}")
    good = np.isfinite(xyz).all(axis=1)
    return xyz, residual, cameras.astype(np.int64), mask, good


def _gated_edges(pred, pts, radius, *, scaled: bool = True):
    """``(rows, cols, cost)`` of the pairs with ``|pred[row] - pts[col]| <= radius[row]``,
    ``cost = d² / radius²`` (``scaled``) or ``d²``; dense for small problems, k-d trees
    for large ones."""
    if len(pred) * len(pts) <= 4096:
        d2 = ((pred[:, None, :] - pts[None, :, :]) ** 2).sum(axis=2)
        norm = d2 / radius[:, None] ** 2
        rows, cols = np.nonzero(norm <= 1.0)
        return rows, cols, (norm if scaled else d2)[rows, cols]
    pairs = cKDTree(pred).sparse_distance_matrix(cKDTree(pts), float(radius.max()),
                                                 output_type="ndarray")
    rows, cols = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
    d2 = pairs["v"] ** 2
    norm = d2 / radius[rows] ** 2
    keep = norm <= 1.0
    return rows[keep], cols[keep], (norm if scaled else d2)[keep]


def _assign(rows, cols, cost, n_rows, n_cols):
    """Most pairs, then least total cost, on a gated (sparse) bipartite graph.

    Pairs alone in their row and column are taken as they are; every other connected
    component is solved by the Hungarian method (forbidden pairs at a prohibitive cost).
    """
    deg_r = np.bincount(rows, minlength=n_rows)
    deg_c = np.bincount(cols, minlength=n_cols)
    simple = (deg_r[rows] == 1) & (deg_c[cols] == 1)
    out_r, out_c = [rows[simple]], [cols[simple]]
    hard = ~simple
    if hard.any():
        r, c, w = rows[hard], cols[hard], cost[hard]
        n = n_rows + n_cols
        graph = coo_matrix((np.ones(len(r)), (r, n_rows + c)), shape=(n, n))
        _, component = connected_components(graph, directed=False)
        edge_component = component[r]
        for k in np.unique(edge_component):
            e = edge_component == k
            ur, ir = np.unique(r[e], return_inverse=True)
            uc, ic = np.unique(c[e], return_inverse=True)
            m = np.full((len(ur), len(uc)), _FORBIDDEN)
            m[ir, ic] = w[e]
            a, b = linear_sum_assignment(m)
            ok = m[a, b] < _FORBIDDEN
            out_r.append(ur[a[ok]])
            out_c.append(uc[b[ok]])
    return np.concatenate(out_r), np.concatenate(out_c)


class Tracker:
    """Online multi-target tracker of 3-D points (one :meth:`step` per frame).

    Parameters
    ----------
    rate : float
        Frames per second (gates are physical: metres, m/s, m/s²).
    gate : float
        Smallest gate (m): how far a track's point may lie from its prediction in the next
        frame, for a track whose residuals and speed ask for no more (see the module
        docstring).
    max_gate : float
        Largest gate (m) the track's residuals and speed may give it (before the growth of
        a lost track's gate).
    max_gap : int
        Frames a confirmed track may go unseen and still be continued.
    confirm : int
        Consecutive frames a new track needs before it is confirmed.
    max_speed : float
        Fastest marker (m/s): the gate of a track seen once (15 m/s: a hand or a prop at
        10 m/s links from its second frame on; at 100 Hz a 15 cm gate). A bat tip at
        25 m/s needs 30: with the default its points stay unlinked, one-sample tracks.
    max_accel : float
        Largest acceleration (m/s²): how fast the gate of a lost track grows.
    model : {"velocity", "acceleration"}
        Constant-velocity or constant-acceleration prediction.

    Notes
    -----
    State lives in arrays over the active tracks. Gated pairs come from dense distances
    (small frames) or k-d trees (large ones); a pair alone in its row and column is taken
    directly, and only the connected groups of competing pairs go to the Hungarian method,
    so the cost grows about as ``n log n`` with the markers, not ``n³``.
    """

    def __init__(self, *, rate: float, gate: float = 0.02, max_gate: float = 0.1,
                 max_gap: int = 5, confirm: int = 3, max_speed: float = 15.0,
                 max_accel: float = 40.0, model: str = "velocity"):
        if not (np.isfinite(rate) and rate > 0):
            raise InputError(f"rate must be a positive number of frames per second; got {rate}")
        if model not in ("velocity", "acceleration"):
            raise InputError(f"model must be 'velocity' or 'acceleration'; got {model!r}")
        if not gate > 0 or not max_speed > 0 or not max_accel >= 0:
            raise InputError(f"gate, max_speed must be > 0 and max_accel >= 0; got {gate}, "
                             f"{max_speed}, {max_accel}")
        if not max_gate >= gate:
            raise InputError(f"max_gate must be at least gate ({gate} m); got {max_gate}")
        if int(max_gap) < 0 or int(confirm) < 1:
            raise InputError(f"max_gap must be >= 0 and confirm >= 1; got {max_gap}, {confirm}")
        self.rate, self.gate, self.max_gate = float(rate), float(gate), float(max_gate)
        self.max_gap, self.confirm = int(max_gap), int(confirm)
        self.max_speed, self.max_accel, self.model = max_speed, max_accel, model
        self.frame = -1
        self._next_id = 0
        self._id = np.zeros(0, np.int64)
        self._last = np.zeros((0, 3))
        self._vel = np.zeros((0, 3))
        self._acc = np.zeros((0, 3))
        self._seen = np.zeros(0, np.int64)
        self._hits = np.zeros(0, np.int64)
        self._spread = np.zeros(0)  # running mean of the squared residuals (m²)
        self._own = np.zeros(0)  # gate from the residuals and the speed (m)
        self.last_ids = np.zeros(0, np.int64)
        """Track id of each point of the last step, tentative tracks included (-1: none)."""

    @property
    def ids(self) -> np.ndarray:
        """(T,) ids of the confirmed tracks alive now."""
        return self._id[self._hits >= self.confirm].copy()

    def predict(self, frame: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Ids ``(T,)`` and predicted positions ``(T, 3)`` of the active tracks at ``frame``.

        ``frame`` defaults to the next frame.
        """
        frame = self.frame + 1 if frame is None else frame
        g = (frame - self._seen).astype(np.float64)[:, None]
        pred = self._last + self._vel * g
        if self.model == "acceleration":
            pred = pred + 0.5 * self._acc * g * g
        return self._id.copy(), pred

    def gates(self, frame: int | None = None) -> np.ndarray:
        """``(T,)`` gate (m) of each active track at ``frame`` (default: the next one), in
        the order of :meth:`predict`: the adaptive gate of a track with a velocity (see the
        module docstring), grown by ``max_accel (g Δt)² / 2`` after ``g - 1`` unseen
        frames; ``max_speed g Δt`` for a track seen once."""
        frame = self.frame + 1 if frame is None else frame
        rows = np.arange(len(self._id))
        return self._lost_gates(rows, frame - self._seen, self._hits < 2)

    def _own_gates(self, spread, vel) -> np.ndarray:
        """The gate ``clip(max(2.5 s, 0.3 |v|), gate, max_gate)`` of tracks with running
        mean squared residuals ``spread`` (m²) and velocities ``vel`` (m per frame)."""
        own2 = np.maximum(_SIGMAS ** 2 * spread,
                          _SPEED_SHARE ** 2 * np.einsum("ij,ij->i", vel, vel))
        return np.sqrt(np.clip(own2, self.gate ** 2, self.max_gate ** 2))

    def _lost_gates(self, rows, gap, young) -> np.ndarray:
        """Gates of the tracks ``rows`` unseen for ``gap - 1`` frames; ``young`` (bool or
        per row): tracks seen once."""
        dt = 1.0 / self.rate
        gap = np.asarray(gap, np.float64)
        grown = np.minimum(self._own[rows] + 0.5 * self.max_accel * ((gap - 1) * dt) ** 2,
                           self.max_gate)
        return np.where(young, self.max_speed * dt * gap, grown)

    def _prior(self) -> float:
        """Squared residual RMS (m²) a new track starts from: the established tracks'
        median, else that of the smallest gate."""
        settled = self._spread[self._hits >= 4]
        return float(np.median(settled)) if len(settled) else (self.gate / _SIGMAS) ** 2

    def step(self, xyz, residual=None, cameras=None, *, include_tentative: bool = False
             ) -> np.ndarray:
        """Take the next frame's points; return the track id of each.

        Parameters
        ----------
        xyz : (N, 3) array_like
            The frame's points (metres), in any order; rows with NaN are ignored.
        residual, cameras : (N,) array_like, optional
            Not used for the assignment; accepted so that a ``Points3D``'s fields pass through.
        include_tentative : bool
            Also give the ids of tracks not yet confirmed (every finite point has one:
            :attr:`last_ids`).

        Returns
        -------
        (N,) int64
            Track id per point, -1 for points on no (confirmed) track.
        """
        xyz, _, _, _, good = _points(xyz, residual, cameras)
        self.frame += 1
        frame = self.frame
        ids, pred = self.predict(frame)
        gap = frame - self._seen
        moving = self._hits >= 2  # tracks with a velocity
        n_tracks, n_points = len(ids), len(xyz)
        point_track = np.full(n_points, -1, np.int64)  # index into the active arrays
        free = good.copy()

        if n_tracks and good.any():
            points = np.flatnonzero(good)
            first = np.flatnonzero(moving & (gap == 1))
            if len(first):  # the nearest point wins, whatever the gates
                r, c, w = _gated_edges(pred[first], xyz[points], self._own[first],
                                       scaled=False)
                r, c = _assign(r, c, w, len(first), len(points))
                point_track[points[c]] = first[r]
                free[points[c]] = False
            # then the lost tracks, then the young ones: a track with a velocity knows
            # where its marker is better than one seen once
            lost = np.flatnonzero(moving & (gap > 1) & (gap <= self.max_gap + 1))
            young = np.flatnonzero(~moving)
            for rows, seen_once in ((lost, False), (young, True)):
                if not len(rows):
                    continue
                cols = np.flatnonzero(free)
                if not len(cols):
                    break
                radius = self._lost_gates(rows, gap[rows], seen_once)
                r, c, w = _gated_edges(pred[rows], xyz[cols], radius)
                r, c = _assign(r, c, w, len(rows), len(cols))
                point_track[cols[c]] = rows[r]
                free[cols[c]] = False

        # update the assigned tracks
        hit = point_track >= 0
        t = point_track[hit]
        gt = gap[t]
        g = gt.astype(np.float64)[:, None]
        new_pos = xyz[hit]
        was_moving = moving[t]
        one = was_moving & (gt == 1)  # a residual of one frame's prediction
        steady = t[one]
        if len(steady):
            res = new_pos[one] - pred[steady]
            self._spread[steady] = ((1 - _WEIGHT) * self._spread[steady]
                                    + _WEIGHT * np.einsum("ij,ij->i", res, res))
        vel = np.where((self._hits[t] >= 1)[:, None], (new_pos - self._last[t]) / g, 0.0)
        acc = np.where(was_moving[:, None], (vel - self._vel[t]) / g, 0.0)
        self._last[t], self._vel[t], self._acc[t] = new_pos, vel, acc
        self._seen[t] = frame
        self._hits[t] += 1
        self._own[t] = self._own_gates(self._spread[t], vel)

        # deaths: tentative tracks that missed this frame, confirmed ones lost too long
        missed = np.ones(n_tracks, bool)
        missed[t] = False
        confirmed = self._hits >= self.confirm
        dead = missed & (~confirmed | (frame - self._seen > self.max_gap))
        keep = ~dead
        remap = np.cumsum(keep) - 1
        point_track[hit] = remap[point_track[hit]]
        self._id, self._last, self._vel = self._id[keep], self._last[keep], self._vel[keep]
        self._acc, self._seen, self._hits = self._acc[keep], self._seen[keep], self._hits[keep]
        self._spread, self._own = self._spread[keep], self._own[keep]

        # births
        born = np.flatnonzero(free)
        if len(born):
            new_ids = self._next_id + np.arange(len(born))
            self._next_id += len(born)
            base = len(self._id)
            prior = self._prior()
            self._spread = np.concatenate([self._spread, np.full(len(born), prior)])
            own = self._own_gates(np.array([prior]), np.zeros((1, 3)))[0]
            self._own = np.concatenate([self._own, np.full(len(born), own)])
            self._id = np.concatenate([self._id, new_ids])
            self._last = np.concatenate([self._last, xyz[born]])
            self._vel = np.concatenate([self._vel, np.zeros((len(born), 3))])
            self._acc = np.concatenate([self._acc, np.zeros((len(born), 3))])
            self._seen = np.concatenate([self._seen, np.full(len(born), frame)])
            self._hits = np.concatenate([self._hits, np.ones(len(born), np.int64)])
            point_track[born] = base + np.arange(len(born))

        out = np.full(n_points, -1, np.int64)
        on = point_track >= 0
        out[on] = self._id[point_track[on]]
        self.last_ids = out.copy()
        if not include_tentative:
            out[on] = np.where(self._hits[point_track[on]] >= self.confirm, out[on], -1)
        return out


@dataclass(frozen=True, eq=False)
class Tracks:
    """Every track of a whole recording, packed into lanes.

    A lane (column) holds one track after another: tracks that never overlap in time share
    one, so there are about as many lanes as markers at any one time however many tracks
    the take has (every reappearance after a long occlusion is a new track). Every finite
    input point is on exactly one track: the tracks never confirmed (:attr:`confirmed`
    False: ghosts, markers seen for fewer than ``confirm`` frames, pieces of a path too fast
    to link) are kept beside the confirmed ones.

    Attributes
    ----------
    xyz : (F, L, 3) float64
        Position of the lane's track per frame (metres), NaN where none was seen.
    residual : (F, L) float64
        Residual of the point (px), NaN where not seen.
    cameras : (F, L) int64
        Camera count of the point, 0 where not seen.
    point : (F, L) int64
        Row of the point in the frame's input, -1 where not seen.
    track : (F, L) int64
        Tracker id of the track in the lane at each frame from its first to its last frame
        (also where it was briefly unseen), -1 between tracks.
    ids : (T,) int64
        Tracker ids of the tracks, in order of birth.
    first, last, lane : (T,) int64
        First and last frame of each track and its lane.
    rate : float
    camera_mask : (F, L) uint8 or None
        Bit ``i`` set when camera ``i + 1`` (of the first seven) saw the point, as C3D
        stores it; None unless the input gave ``(N, C)`` camera masks.
    confirmed : (T,) bool or None
        Whether each track reached ``confirm`` frames; None: all of them did.
    """

    xyz: np.ndarray
    residual: np.ndarray
    cameras: np.ndarray
    point: np.ndarray
    track: np.ndarray
    ids: np.ndarray
    first: np.ndarray
    last: np.ndarray
    lane: np.ndarray
    rate: float
    camera_mask: np.ndarray | None = None
    confirmed: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return self.xyz.shape[0]

    @property
    def n_lanes(self) -> int:
        return self.xyz.shape[1]

    def __len__(self) -> int:
        return len(self.ids)

    def valid(self) -> np.ndarray:
        """(F, L) bool: True where the lane's track was seen."""
        return self.point >= 0

    def valid_confirmed(self) -> np.ndarray:
        """(F, L) bool: True where the lane's track was seen and is a confirmed one."""
        valid = self.point >= 0
        if self.confirmed is None or self.confirmed.all():
            return valid
        on = np.flatnonzero(valid)
        t = np.searchsorted(self.ids, self.track.ravel()[on])
        out = np.zeros(valid.size, bool)
        out[on] = self.confirmed[t]
        return out.reshape(valid.shape)


def _lanes(first, last):
    """Greedy interval packing: the lane of each track (sorted by first frame)."""
    lane = np.zeros(len(first), np.int64)
    free: list[tuple[int, int]] = []  # (last frame, lane) heap
    count = 0
    for t in np.argsort(first, kind="stable"):
        if free and free[0][0] < first[t]:
            _, lane[t] = heapq.heappop(free)
        else:
            lane[t] = count
            count += 1
        heapq.heappush(free, (int(last[t]), int(lane[t])))
    return lane, count


def track(frames, residual=None, cameras=None, *, rate: float, **options) -> Tracks:
    """Track a whole recording offline.

    Parameters
    ----------
    frames : sequence of (N_f, 3) array_like
        Each frame's points (metres), e.g. ``[p.xyz for p in points3d]``.
    residual, cameras : sequence of (N_f,) array_like, optional
        Per-point residuals (px) and camera counts, or ``(N_f, C)`` bool arrays of the
        cameras used (``Points3D.cameras``), which also give :attr:`Tracks.camera_mask`.
    rate : float
        Frames per second.
    **options
        Passed to :class:`Tracker` (``gate``, ``max_gap``, ``confirm``, ...).

    Returns
    -------
    Tracks
        Every track, the confirmed ones from their first (tentative) frame and the
        tentative ones that never got confirmed (:attr:`Tracks.confirmed`): every finite
        point of ``frames`` is in exactly one lane-frame.
    """
    tracker = Tracker(rate=rate, **options)
    n = len(frames)
    if residual is not None and len(residual) != n or cameras is not None and len(cameras) != n:
        raise InputError(f"residual and cameras need one entry per frame ({n})")
    rows, pts, res, cam, masks = [], [], [], [], []
    for f in range(n):
        xyz, r, c, m, _ = _points(frames[f], None if residual is None else residual[f],
                                  None if cameras is None else cameras[f])
        tracker.step(xyz)
        rows.append(tracker.last_ids)
        pts.append(xyz)
        res.append(r)
        cam.append(c)
        masks.append(m)
    every = np.concatenate(rows + [np.zeros(0, np.int64)])
    frame_of = np.repeat(np.arange(n), [len(r) for r in rows])
    on = every >= 0
    counts = np.bincount(every[on], minlength=tracker._next_id)
    kept = np.flatnonzero(counts >= 1)
    index = np.full(tracker._next_id, -1, np.int64)
    index[kept] = np.arange(len(kept))
    first = np.full(len(kept), n, np.int64)
    last = np.full(len(kept), -1, np.int64)
    k = index[every[on]]
    keep = k >= 0
    np.minimum.at(first, k[keep], frame_of[on][keep])
    np.maximum.at(last, k[keep], frame_of[on][keep])
    lane, n_lanes = _lanes(first, last)
    out_xyz = np.full((n, n_lanes, 3), np.nan)
    out_res = np.full((n, n_lanes), np.nan)
    out_cam = np.zeros((n, n_lanes), np.int64)
    out_pt = np.full((n, n_lanes), -1, np.int64)
    out_track = np.full((n, n_lanes), -1, np.int64)
    for t in range(len(kept)):
        out_track[first[t]:last[t] + 1, lane[t]] = kept[t]
    has_mask = any(m is not None for m in masks)
    out_mask = np.zeros((n, n_lanes), np.uint8) if has_mask else None
    for f in range(n):
        ids = rows[f]
        sel = np.flatnonzero(ids >= 0)
        t = index[ids[sel]]
        ok = t >= 0
        sel, col = sel[ok], lane[t[ok]]
        out_xyz[f, col] = pts[f][sel]
        out_res[f, col] = res[f][sel]
        out_cam[f, col] = cam[f][sel]
        out_pt[f, col] = sel
        if has_mask and masks[f] is not None:
            out_mask[f, col] = masks[f][sel]
    return Tracks(out_xyz, out_res, out_cam, out_pt, out_track, kept.astype(np.int64),
                  first, last, lane, float(rate), out_mask, counts[kept] >= tracker.confirm)
