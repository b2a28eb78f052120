"""Stereometric matching of marker images (paper section 5).

The marker images of one frame set are unidentified: which image in camera *i* belongs to
which image in camera *j*? Four matchers of the paper propose candidate correspondences,
chosen by name from :data:`MATCHERS`:

- ``rays`` — inverse ray tracing: two observation rays whose shortest common
  perpendicular is shorter than a tolerance (mm) meet at a candidate marker (5.1, fig. 5);
- ``epipolar`` — a band of ``gate_px`` around the epipolar line in the other image, and a
  third camera's epipolar lines intersecting there (5.2, fig. 6);
- ``slope`` — classification by epipolar line slopes about the virtual image
  ``x_j in i`` of the other camera's projection centre, the slope conversion between the
  two pencils precomputed from the calibration (5.3, fig. 7);
- ``plane`` (default) — classification by epipolar plane angle (5.4).

Each matcher is ``f(prepared, frame, *, gate_px, **options) -> (K, C) int``: rows of
global point indices (``-1`` where a camera has no point in the hypothesis), at least two
per row. The **common stage** :func:`resolve` is the same for all:

1. every hypothesis is intersected (least squares on its rays) and projected into every
   other camera, where the nearest point within ``gate_px`` confirms it;
2. a camera whose ray disagrees (reprojection beyond ``gate_px``) is dropped;
3. hypotheses are ranked by quality — more rays, then lower RMS reprojection residual —
   and assigned greedily so that each 2-D point is used at most once (ghosts lose to real
   markers, which are confirmed by more cameras);
4. what is left with only two rays is accepted only where unambiguous: neither 2-D point
   has another candidate partner among the unused points.

:func:`match_frame` runs matcher and common stage in two passes for speed: first only the
disjoint *primary* camera pairs, keeping markers confirmed by at least four cameras, then
all pairs among the points left over (same rules, a fraction of the hypotheses).
``resolve(refine=...)`` lets the caller supply the intersection used to rank hypotheses —
:func:`core.reconstruct.reconstruct_frame` passes its image-space forward intersection, so
each marker is refined once per frame.

Conventions: raw pixels in, OpenCV convention; rays are unit world directions from the
camera centres (:meth:`core.camera.Camera.rays`); world units metres.

Adding a matcher is one function in a module of this package and one line in
:data:`MATCHERS`.
"""

from __future__ import annotations

import heapq
import importlib

import numpy as np

from ..errors import InputError
from .geometry import (
    FrameObservations,
    PreparedCameras,
    candidates_in_window,
    observe_frame,
    points_within,
    prepare_cameras,
)
from .triangulation import intersect_rays

__all__ = [
    "MATCHERS",
    "PreparedCameras",
    "FrameObservations",
    "prepare_cameras",
    "observe_frame",
    "matcher_names",
    "get_matcher",
    "intersect_rays",
    "points_within",
    "candidates_in_window",
    "resolve",
    "match_frame",
]

#: name → "module:function" of every matcher (resolved on first use).
MATCHERS = {
    "rays": "rays:match_rays",
    "epipolar": "epipolar:match_epipolar",
    "slope": "slope:match_slope",
    "plane": "plane:match_plane",
}


def matcher_names() -> list[str]:
    """Names accepted by ``reconstruct_frame(matcher=...)``."""
    return list(MATCHERS)


def get_matcher(name: str):
    """The matcher function called ``name`` (see :data:`MATCHERS`)."""
    try:
        target = MATCHERS[name]
    except (KeyError, TypeError):
        raise InputError(
            f"unknown matcher {name!r}; choose one of: {', '.join(MATCHERS)}"
        ) from None
    module_name, func_name = target.split(":")
    module = importlib.import_module(f"{__package__}.{module_name}")
    return getattr(module, func_name)


def _unique_rows(rows: np.ndarray, frame: FrameObservations):
    """``np.unique(rows, axis=0, return_index=True)``, fast through one integer key."""
    key = _row_keys(rows, frame)
    if key is None:
        return np.unique(rows, axis=0, return_index=True)
    _, first = np.unique(key, return_index=True)
    return rows[first], first


def _rays_of(frame, rows):
    mask = rows >= 0
    return frame.rays[np.where(mask, rows, 0)], mask


def _reprojection(prepared, frame, rows, X):
    """Squared reprojection distance ``(K, C)`` of each used point (inf where unused) and
    the projections ``(K, C, 2)`` into every camera."""
    proj = prepared.project(X)
    mask = rows >= 0
    obs = frame.uv[np.where(mask, rows, 0)]
    diff = proj - obs
    d2 = np.einsum("...i,...i->...", diff, diff)
    return np.where(mask, np.nan_to_num(d2, nan=np.inf), np.inf), proj


def _drop_worst(rows, d2, gate_px):
    """Unset the worst ray of every row whose worst ray is beyond the gate."""
    used = rows >= 0
    worst = np.argmax(np.where(used, d2, -1.0), axis=1)
    hit = d2[np.arange(len(rows)), worst] > gate_px * gate_px
    if hit.any():
        rows = rows.copy()
        rows[np.flatnonzero(hit), worst[hit]] = -1
    return rows, hit.any()


def _pair_midpoints(prepared, frame, rows):
    """Midpoints ``(K, 3)`` of the common perpendicular of two-ray hypotheses (NaN where
    the rays are parallel or meet behind a camera)."""
    mask = rows >= 0
    C = rows.shape[1]
    k = np.arange(len(rows))
    c1 = mask.argmax(axis=1)
    c2 = C - 1 - mask[:, ::-1].argmax(axis=1)
    u, w = frame.rays[rows[k, c1]], frame.rays[rows[k, c2]]
    o1, o2 = prepared.centers[c1], prepared.centers[c2]
    d = o2 - o1
    a = (u * w).sum(axis=1)
    du, dw = (u * d).sum(axis=1), (w * d).sum(axis=1)
    den = 1.0 - a * a
    ok = den > 1e-12
    den = np.where(ok, den, np.nan)  # NaN propagates without floating-point warnings
    s_, t_ = (du - a * dw) / den, (a * du - dw) / den
    X = 0.5 * (o1 + s_[:, None] * u + o2 + t_[:, None] * w)
    X[~((s_ > 0) & (t_ > 0) & ok)] = np.nan
    return X


def _confirm(prepared, frame, rows, gate_px):
    """Check the hypotheses' own rays, then add the nearest point within the gate in every
    other camera (the projection of the hypothesis' linear intersection)."""
    if np.all((rows >= 0).sum(axis=1) == 2):
        X = _pair_midpoints(prepared, frame, rows)
    else:
        rays, mask = _rays_of(frame, rows)
        X = intersect_rays(prepared.centers, rays, mask)
    d2, proj = _reprojection(prepared, frame, rows, X)
    rows, _ = _drop_worst(rows, d2, gate_px)
    keep = ((rows >= 0).sum(axis=1) >= 2) & np.isfinite(X @ np.ones(3))
    rows, proj = rows[keep], proj[keep]
    free = rows < 0
    cams = np.broadcast_to(np.arange(rows.shape[1]), rows.shape)
    found = points_within(frame, cams[free], proj[free], gate_px)
    out = rows.copy()
    out[free] = found
    return out


def _settle(prepared, frame, rows, gate_px, rounds=2):
    """Intersect, drop rays beyond the gate (worst first); returns ``(rows, X, rms)``."""
    rays, mask = _rays_of(frame, rows)
    X = intersect_rays(prepared.centers, rays, mask)
    d2, _ = _reprojection(prepared, frame, rows, X)
    for _ in range(rounds):
        rows, changed = _drop_worst(rows, d2, gate_px)
        if not changed:
            break
        rays, mask = _rays_of(frame, rows)
        X = intersect_rays(prepared.centers, rays, mask)
        d2, _ = _reprojection(prepared, frame, rows, X)
    used = rows >= 0
    n = used.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt(np.where(used, d2, 0.0).sum(axis=1) / np.maximum(n, 1))
    ok = (n >= 2) & np.isfinite(X @ np.ones(3)) & np.all(~used | (d2 <= gate_px * gate_px), axis=1)
    return rows[ok], X[ok], rms[ok]


def _greedy(rows, rms, n_points, min_rays):
    """Assign hypotheses (sorted best first) so each point is used once.

    A hypothesis whose points were partly taken keeps its free points and is re-queued
    with its fewer rays. Returns the accepted rows and the two-ray leftovers.
    """
    K, C = rows.shape
    if K == 0:
        return rows, rows
    used_rows = rows >= 0
    flat_pts = rows[used_rows]
    flat_row = np.nonzero(used_rows)[0]
    first = np.full(n_points, K, dtype=np.int64)
    np.minimum.at(first, flat_pts, flat_row)
    owner_ok = first[flat_pts] == flat_row
    clean = np.ones(K, bool)
    np.logical_and.at(clean, flat_row, owner_ok)
    nrays = used_rows.sum(axis=1)
    clean &= nrays >= max(min_rays, 3)
    taken = np.zeros(n_points, bool)
    taken[rows[clean][rows[clean] >= 0]] = True
    accepted = [rows[clean]]
    rest = np.flatnonzero(~clean)
    if len(rest):
        sub = rows[rest]
        free = (sub >= 0) & ~taken[np.where(sub >= 0, sub, 0)]
        sub = np.where(free, sub, -1)
        n = free.sum(axis=1)
        keep = n >= 2
        sub, n, r = sub[keep], n[keep], rms[rest][keep]
        heap = [(-k, e, i) for i, (k, e) in enumerate(zip(n.tolist(), r.tolist(), strict=True))]
        heapq.heapify(heap)
        lists = sub.tolist()
        pairs, won = [], []
        held = set()  # points taken in this loop (plain Python: faster than numpy scalars)
        while heap:
            neg_k, e, i = heapq.heappop(heap)
            pts = [p for p in lists[i] if p >= 0 and p not in held]
            if len(pts) < -neg_k:
                if len(pts) >= 2:
                    lists[i] = [p if p >= 0 and p not in held else -1 for p in lists[i]]
                    heapq.heappush(heap, (-len(pts), e, i))
                continue
            if len(pts) >= max(min_rays, 3):
                held.update(pts)
                won.append(lists[i])
            elif len(pts) == 2 and min_rays <= 2:
                pairs.append(lists[i])
        if won:
            accepted.append(np.array(won, dtype=np.int64))
            taken[list(held)] = True
        two = np.array(pairs, dtype=np.int64).reshape(-1, C)
        if len(two):
            free = (two >= 0) & ~taken[np.where(two >= 0, two, 0)]
            two = two[free.sum(axis=1) == 2]
    else:
        two = np.zeros((0, C), dtype=np.int64)
    return np.concatenate(accepted).reshape(-1, C), two


def _unambiguous(two: np.ndarray, n_points: int) -> np.ndarray:
    """Two-ray rows whose points have no other candidate partner ``(K2, C)``."""
    if len(two) == 0:
        return two
    two = np.unique(two, axis=0)
    pts = two[two >= 0].reshape(-1, 2)
    count = np.bincount(pts.ravel(), minlength=n_points)
    return two[(count[pts] == 1).all(axis=1)]


def _row_keys(rows: np.ndarray, frame: FrameObservations):
    """One integer per row (``None`` when the rows cannot be packed into int64)."""
    C = rows.shape[1]
    base = int(frame.counts().max(initial=0)) + 1
    if base ** C >= 2**62:
        return None
    local = np.where(rows >= 0, rows - frame.offsets[:-1], -1) + 1
    return local @ (base ** np.arange(C, dtype=np.int64))


def linear_refine(prepared, frame, rows, gate_px):
    """Default refinement for :func:`resolve`: linear intersection, rays beyond the gate
    dropped. Returns ``(rows, X, rms, None)``."""
    rows, X, rms = _settle(prepared, frame, rows, gate_px)
    return rows, X, rms, None


def resolve(prepared: PreparedCameras, frame: FrameObservations, hypotheses: np.ndarray, *,
            gate_px: float, min_rays: int = 2, refine=None):
    """The common stage: confirm, drop disagreeing rays, assign greedily, accept pairs.

    Parameters
    ----------
    prepared : PreparedCameras
    frame : FrameObservations
    hypotheses : (K, C) int
        Candidate correspondences from a matcher (global point indices, ``-1`` unused).
    gate_px : float
        Confirmation and reprojection gate (px).
    min_rays : int
        Minimum rays per point; two-ray points are accepted only where unambiguous.
    refine : callable, optional
        ``refine(frame, rows) -> (rows, X, rms, extra)``: intersects hypotheses ``(K, C)``,
        drops rays beyond the gate (returning the rows without them), gives the points
        ``(K, 3)`` (NaN: failed), their RMS reprojection error ``(K,)`` and optionally an
        ``extra`` per-row array (e.g. covariances). Default :func:`linear_refine`;
        :func:`core.reconstruct.reconstruct_frame` passes the image-space forward
        intersection, whose result for the accepted rows is then returned as it is.

    Returns
    -------
    rows : (M, C) int64
        Global point index used in each camera per reconstructed marker (``-1`` unused).
    X : (M, 3)
    rms : (M,)
    extra : (M, ...) or None
        ``None`` also when there is nothing to refine.
    """
    if refine is None:
        def refine(fr, r):
            return linear_refine(prepared, fr, r, gate_px)
    C = len(prepared)
    rows = np.asarray(hypotheses, dtype=np.int64).reshape(-1, C)
    rows = rows[(rows >= 0).sum(axis=1) >= 2]
    if len(rows) == 0:
        return np.zeros((0, C), np.int64), np.zeros((0, 3)), np.zeros(0), None
    rows = _confirm(prepared, frame, rows, gate_px)
    rows, _ = _unique_rows(rows, frame)
    rows, X, rms, extra = refine(frame, rows)
    ok = ((rows >= 0).sum(axis=1) >= 2) & np.isfinite(X @ np.ones(3))
    rows, first = _unique_rows(rows[ok], frame)
    sel = np.flatnonzero(ok)[first]
    X, rms = X[sel], rms[sel]
    extra = None if extra is None else extra[sel]
    nrays = (rows >= 0).sum(axis=1)
    order = np.lexsort((rms, -nrays))
    accepted, two = _greedy(rows[order], rms[order], len(frame), min_rays)
    if min_rays <= 2:
        accepted = np.concatenate([accepted, _unambiguous(two, len(frame))])
    # reuse the refinement of the rows accepted unchanged; refine the stripped ones again
    where = np.full(len(accepted), -1, dtype=np.int64)
    keys, acc_keys = _row_keys(rows, frame), _row_keys(accepted, frame)
    if len(rows) and len(accepted) and keys is not None:
        srt = np.argsort(keys)
        pos = np.minimum(np.searchsorted(keys[srt], acc_keys), len(keys) - 1)
        hit = keys[srt][pos] == acc_keys
        where[hit] = srt[pos[hit]]
    elif len(rows) and len(accepted):
        lookup = {k: i for i, k in enumerate(map(tuple, rows.tolist()))}
        where[:] = [lookup.get(tuple(r), -1) for r in accepted.tolist()]
    again = where < 0
    out_X = np.zeros((len(accepted), 3))
    out_rms = np.zeros(len(accepted))
    out_extra = None if extra is None else np.zeros((len(accepted),) + extra.shape[1:])
    known = ~again
    out_X[known], out_rms[known] = X[where[known]], rms[where[known]]
    if extra is not None:
        out_extra[known] = extra[where[known]]
    if again.any():
        r2, X2, rms2, extra2 = refine(frame, accepted[again])
        accepted[again] = r2
        out_X[again], out_rms[again] = X2, rms2
        if extra is not None:
            out_extra[again] = extra2
    good = ((accepted >= 0).sum(axis=1) >= min(min_rays, 2)) & np.isfinite(out_X @ np.ones(3))
    return (accepted[good], out_X[good], out_rms[good],
            None if out_extra is None else out_extra[good])


def match_frame(prepared: PreparedCameras, frame: FrameObservations, matcher: str = "plane",
                *, gate_px: float, min_rays: int = 2, two_pass: bool = True, refine=None,
                **options):
    """Match one frame set with the named matcher and the common stage, in two passes.

    The first pass matches only the disjoint :attr:`PreparedCameras.primary` pairs and
    keeps the markers confirmed by at least four cameras (with many cameras almost all;
    no ghost gathers four rays by chance). The second pass matches all camera pairs among
    the points left over. Both passes use :func:`resolve`, so the rules are those of a
    single pass over all pairs — at a fraction of the cost. ``two_pass=False`` runs the
    single pass over all pairs instead.

    ``matcher`` is a name of :data:`MATCHERS` or a matcher function.

    Returns
    -------
    rows : (M, C) int64
        Global point indices of each marker's images (``-1`` where unused).
    X, rms, extra
        As :func:`resolve` (``refine``'s results for the accepted rows).
    """
    match = matcher if callable(matcher) else get_matcher(matcher)
    C = len(prepared)
    parts = []
    rest = np.arange(len(frame))
    if two_pass and C >= 5:
        hyp = match(prepared, frame, gate_px=gate_px, pairs=prepared.primary, **options)
        part = resolve(prepared, frame, hyp, gate_px=gate_px, min_rays=max(min_rays, 4),
                       refine=refine)
        parts.append(part)
        used = np.zeros(len(frame), bool)
        used[part[0][part[0] >= 0]] = True
        rest = np.flatnonzero(~used)
    sub = frame.subset(rest)
    if np.count_nonzero(sub.counts()) >= 2:
        hyp = match(prepared, sub, gate_px=gate_px, **options)
        rows, X, rms, extra = resolve(prepared, sub, hyp, gate_px=gate_px, min_rays=min_rays,
                                      refine=refine)
        parts.append((np.where(rows >= 0, rest[np.maximum(rows, 0)], -1), X, rms, extra))
    parts = [p for p in parts if len(p[0])]
    if not parts:
        return np.zeros((0, C), np.int64), np.zeros((0, 3)), np.zeros(0), None
    extras = [p[3] for p in parts]
    return (np.concatenate([p[0] for p in parts]).reshape(-1, C),
            np.concatenate([p[1] for p in parts]).reshape(-1, 3),
            np.concatenate([p[2] for p in parts]),
            None if any(e is None for e in extras) else np.concatenate(extras))
