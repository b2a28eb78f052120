"""Stick (wand) calibration, paper section 4.3: markers at known distances along a rod.

A rod carrying ``M ≥ 2`` markers at known positions ``a_1 = 0 < a_2 < … < a_M`` (metres,
the default wand 0, 0.2, 0.5 m) is waved through the volume while all cameras record it.
The known distances give the scale ("inherent scaling"). Steps of :func:`calibrate_stick`:

1. static reflections ignored with a warning (:func:`static_reflections`); marker
   identity in each image (unidentified blobs): for ``M ≥ 3`` from collinearity
   (the blobs of an image lie on one line, within ``line_tol_px``) and the unequal spacing
   — the blobs are ordered along the line and the order (forwards or backwards) whose gap
   ratios ``log(g_i / g_j)`` are nearest the rod's is taken when it is clearly nearer than
   the other (:func:`identify_wand_images`); for ``M = 2`` the two ends look alike, so each
   frame's images are made consistent with one another through the epipolar geometry of an
   initial estimate (:func:`pair_rod_markers`), which in turn comes from the image
   midpoints of the rod, treated as a single marker;
2. initial external parameters (:func:`.initial.initial_extrinsics`; or given), scaled so
   the triangulated rods have their known length;
3. the rod's pose per frame from its triangulated markers: ``X_m = τ + a_m d`` fitted by
   least squares (:func:`rod_poses`); the rod is a rigid object of the shared bundle
   adjustment with local coordinates ``(a_m, 0, 0)`` and 5 degrees of freedom per frame
   (position, direction; no roll);
4. the bundle adjustment (:class:`.bundle.Bundle`): external parameters of all cameras but
   the first (the gauge: the world is the first camera's frame), optionally focal length,
   principal point, k1, k2 and the tangential terms from nominal values (first a coarse
   pass with the focal length and k1 alone on at most 400 rod poses, then all), and the
   rod poses; outlier rejection;
5. blobs of images left out in step 1 (part of the rod hidden, a stray blob beside it)
   identified by projecting the adjusted rod poses (:func:`identify_by_prediction`), a
   two-marker rod's ends re-paired with the adjusted cameras, and, if that changed
   anything, the adjustment repeated;
6. the quality figures (:mod:`.report`) with the rod's distances re-measured by
   triangulation (length RMS, bias, 1 : N).

The same code serves very large and distant objects (markers on a 10 m rotor seen from
30–60 m): nothing depends on the absolute size.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..camera.model import CameraSet
from ..errors import CalibrationError, InputError
from ..reconstruct.triangulation import triangulate
from .bundle import Bundle, BundleResult, rodrigues_batch
from .initial import InitialResult, check_spread, initial_extrinsics
from .report import quality_metadata, rigid_length_errors

__all__ = ["DEFAULT_WAND", "INTRINSIC_FREE", "StickResult", "identify_wand_images",
           "pair_rod_markers", "rod_poses", "axis_rvecs", "calibrate_stick", "image_groups",
           "rescaled", "rejection_warnings", "identify_by_prediction", "world_reference",
           "static_reflections", "reflection_warnings"]

DEFAULT_WAND = (0.0, 0.2, 0.5)
INTRINSIC_FREE = ("focal", "principal_point", "k1", "k2", "tangential")


@dataclass
class StickResult:
    """Details of a stick calibration besides the :class:`CameraSet`.

    Attributes
    ----------
    bundle : BundleResult
    initial : InitialResult or None
        None when an initial estimate was given.
    marker : (N,) int
        Marker identity assigned to each input observation (−1: not used).
    frames : (F,) int
        Frame numbers of the rod poses, in pose order.
    unidentified : int
        Images (camera, frame) whose blobs could not be identified.
    """

    bundle: BundleResult
    initial: InitialResult | None
    marker: np.ndarray
    frames: np.ndarray
    unidentified: int = 0
    notes: list = field(default_factory=list)


def image_groups(frame, camera):
    """Group id ``(N,)`` of the (frame, camera) image of each observation and group sizes."""
    key = np.asarray(frame, np.int64) * (int(np.max(camera, initial=0)) + 1) + np.asarray(
        camera, np.int64)
    _, gid, counts = np.unique(key, return_inverse=True, return_counts=True)
    return gid, counts


def _normalized(cameras, camera, xy):
    out = np.full(np.shape(xy), np.nan)
    for ci, cam in enumerate(cameras):
        m = camera == ci
        if np.any(m):
            out[m] = cam.normalize(xy[m])
    return out


def identify_wand_images(cameras, frame, camera, xy, positions, *, line_tol_px: float = 2.0,
                         min_margin: float = 0.15, max_misfit: float = 0.3) -> np.ndarray:
    """Marker index ``(N,)`` along the rod of each blob (−1: its image is not identified).

    Only images (camera, frame) with exactly ``M = len(positions) ≥ 3`` blobs are
    identified: their undistorted positions must lie on a line (largest distance below
    ``line_tol_px`` + 1 % of their extent); ordered along the line, the order is chosen
    whose log gap fractions ``log(g_i / Σg)`` differ least (Euclidean norm) from the rod's,
    if that misfit is below ``max_misfit`` (perspective changes the fractions a little) and
    by ``min_margin`` less than the reverse order's.
    """
    pos = np.asarray(positions, float)
    M = len(pos)
    if M < 3:
        raise InputError(f"identify_wand_images needs at least 3 markers; got {M} "
                         "(use pair_rod_markers for a two-marker rod)")
    camera = np.asarray(camera, np.int64)
    out = -np.ones(len(camera), np.int64)
    gid, counts = image_groups(frame, camera)
    sel = np.flatnonzero(counts[gid] == M)
    if not len(sel):
        return out
    sel = sel[np.argsort(gid[sel], kind="stable")]
    f = np.array([c.K[0, 0] for c in cameras])[camera[sel]].reshape(-1, M)
    u = _normalized(cameras, camera[sel], xy[sel]).reshape(-1, M, 2)
    u = u * f[:, :, None]  # ideal pixels
    ok = np.all(np.isfinite(u), axis=(1, 2))
    c0 = u.mean(axis=1, keepdims=True)
    d = np.nan_to_num(u - c0)
    _, s, Vt = np.linalg.svd(d)
    direction = Vt[:, 0]
    along = np.einsum("gmk,gk->gm", d, direction)
    across = np.abs(np.einsum("gmk,gk->gm", d, Vt[:, 1]))
    extent = along.max(axis=1) - along.min(axis=1)
    ok &= across.max(axis=1) < line_tol_px + 0.01 * extent
    order = np.argsort(along, axis=1)
    gaps = np.diff(np.take_along_axis(along, order, axis=1), axis=1)
    ok &= np.all(gaps > 0, axis=1)
    true_gaps = np.diff(pos)
    with np.errstate(divide="ignore", invalid="ignore"):
        lg = np.log(gaps / gaps.sum(axis=1, keepdims=True))
    fwd = np.sum((lg - np.log(true_gaps / true_gaps.sum())) ** 2, axis=1)
    bwd = np.sum((lg - np.log(true_gaps[::-1] / true_gaps.sum())) ** 2, axis=1)
    ok &= np.abs(np.sqrt(fwd) - np.sqrt(bwd)) > min_margin
    ok &= np.sqrt(np.minimum(fwd, bwd)) < max_misfit
    rank = np.where((fwd <= bwd)[:, None], np.arange(M), np.arange(M)[::-1])
    marker = np.empty_like(order)
    np.put_along_axis(marker, order, rank, axis=1)
    ids = sel.reshape(-1, M)
    out[ids[ok]] = marker[ok]
    return out


def pair_rod_markers(cameras, frame, camera, xy, *, gate_px: float = 2.0) -> np.ndarray:
    """Marker index 0/1 ``(N,)`` of the blobs of a two-marker rod, consistent over cameras.

    Per frame the lowest-numbered camera with a two-blob image is the reference (its blobs
    are 0 and 1 in input order); in every other two-blob image the assignment with the
    smaller sum of epipolar distances (px, from the cameras' relative pose) to the
    reference blobs is taken when that sum is below ``gate_px`` and the crossed one exceeds
    it by ``gate_px``. Other blobs get −1.
    """
    camera = np.asarray(camera, np.int64)
    frame = np.asarray(frame, np.int64)
    out = -np.ones(len(camera), np.int64)
    gid, counts = image_groups(frame, camera)
    sel = np.flatnonzero(counts[gid] == 2)
    sel = sel[np.lexsort((sel, gid[sel]))]
    if not len(sel):
        return out
    pair = sel.reshape(-1, 2)
    pcam, pframe = camera[pair[:, 0]], frame[pair[:, 0]]
    u = _normalized(cameras, camera[sel], xy[sel]).reshape(-1, 2, 2)
    frames, finv = np.unique(pframe, return_inverse=True)
    C = len(cameras)
    img = -np.ones((len(frames), C), np.int64)  # image (pair row) per frame and camera
    img[finv, pcam] = np.arange(len(pair))
    has = img >= 0
    ref = np.argmax(has, axis=1)
    ref_img = img[np.arange(len(frames)), ref]
    out[pair[ref_img]] = (0, 1)
    for r in range(C):
        for c in range(C):
            rows = np.flatnonzero((ref == r) & has[:, c]) if c != r else np.zeros(0, int)
            if not len(rows):
                continue
            Rrc = cameras[c].R @ cameras[r].R.T
            trc = cameras[c].t - Rrc @ cameras[r].t
            E = _skew(trc) @ Rrc
            a = u[img[rows, r]]
            b = u[img[rows, c]]
            d = np.array([[_epi(E, a[:, i], b[:, j]) for j in range(2)] for i in range(2)])
            d *= cameras[c].K[0, 0]
            straight, crossed = d[0, 0] + d[1, 1], d[0, 1] + d[1, 0]
            best = np.minimum(straight, crossed)
            good = (best < gate_px) & (np.abs(straight - crossed) > gate_px)
            flip = crossed < straight
            idx = pair[img[rows, c]]
            lab = np.where(flip[:, None], [1, 0], [0, 1])
            out[idx[good]] = lab[good]
    return out


def _epi(E, a, b):
    ah = np.column_stack([a, np.ones(len(a))])
    bh = np.column_stack([b, np.ones(len(b))])
    lines = ah @ E.T
    return np.abs(np.einsum("ij,ij->i", bh, lines)) / np.hypot(lines[:, 0], lines[:, 1])


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def axis_rvecs(d: np.ndarray) -> np.ndarray:
    """Rodrigues vectors ``(F, 3)`` of rotations taking the x axis to unit directions ``(F, 3)``."""
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    axis = np.column_stack([np.zeros(len(d)), -d[:, 2], d[:, 1]])  # x × d
    s = np.linalg.norm(axis, axis=1)
    ang = np.arctan2(s, d[:, 0])
    with np.errstate(invalid="ignore", divide="ignore"):
        rv = axis / s[:, None] * ang[:, None]
    rv[s < 1e-12] = np.where(d[s < 1e-12, :1] > 0, [[0.0, 0.0, 0.0]], [[0.0, 0.0, np.pi]])
    return rv


def rod_poses(cameras, pose, camera, marker, xy, n_poses: int, positions):
    """Rod poses from triangulated markers: ``X_m = τ + a_m d`` (least squares per pose).

    Returns ``rvecs (F, 3)``, ``tvecs (F, 3)`` (the rod's marker 0 at ``τ``) and ``ok (F,)``
    (at least two of its markers triangulated).
    """
    a = np.asarray(positions, float) - positions[0]
    M = len(a)
    X, n = triangulate(cameras, camera, np.asarray(pose) * M + np.asarray(marker), xy,
                       n_poses * M)
    X = X.reshape(n_poses, M, 3)
    w = (n.reshape(n_poses, M) >= 2).astype(float)
    sw, sa, saa = w.sum(1), (w * a).sum(1), (w * a * a).sum(1)
    Xz = np.nan_to_num(X)
    sx = np.einsum("fm,fmk->fk", w, Xz)
    sax = np.einsum("fm,m,fmk->fk", w, a, Xz)
    det = sw * saa - sa * sa
    ok = (w.sum(1) >= 2) & (det > 1e-12 * np.maximum(saa, 1e-300) * np.maximum(sw, 1))
    det = np.where(ok, det, 1.0)
    tau = (saa[:, None] * sx - sa[:, None] * sax) / det[:, None]
    d = (sw[:, None] * sax - sa[:, None] * sx) / det[:, None]
    d[~ok] = (1.0, 0.0, 0.0)
    return axis_rvecs(d), tau, ok


def identify_by_prediction(result: BundleResult, pose_frames, positions, frame, camera, xy,
                           marker, *, gate_px: float = 1.0) -> np.ndarray:
    """``marker`` with unidentified blobs (−1) identified by the adjusted rod poses.

    Each such blob of a frame with a pose (``pose_frames``, the frames of
    ``result.poses[0]`` in order) takes the marker whose projection by its camera is
    nearer than ``gate_px`` while every other marker is farther than ``3 gate_px``; two
    blobs of one image taking the same marker are both left out.
    """
    out = np.array(marker, np.int64, copy=True)
    frame = np.asarray(frame, np.int64)
    camera = np.asarray(camera, np.int64)
    cand = np.flatnonzero((out < 0) & np.isin(frame, pose_frames))
    if not len(cand):
        return out
    rv, tv = result.poses[0]
    a = np.asarray(positions, float) - positions[0]
    d = rodrigues_batch(rv)[:, :, 0]
    pi = np.searchsorted(pose_frames, frame[cand])
    X = tv[pi][:, None, :] + a[None, :, None] * d[pi][:, None, :]  # (n, M, 3)
    dist = np.full((len(cand), len(a)), np.inf)
    for ci, cam in enumerate(result.cameras):
        m = camera[cand] == ci
        if np.any(m):
            uv = cam.project(X[m].reshape(-1, 3)).reshape(-1, len(a), 2)
            dist[m] = np.linalg.norm(uv - xy[cand[m]][:, None, :], axis=2)
    dist = np.nan_to_num(dist, nan=np.inf)
    best = np.argmin(dist, axis=1)
    ordered = np.sort(dist, axis=1)
    ok = (ordered[:, 0] < gate_px) & ((ordered[:, 1] if len(a) > 1 else np.inf) > 3 * gate_px)
    key = (frame[cand] * (int(camera.max()) + 1) + camera[cand]) * len(a) + best
    _, inv, cnt = np.unique(key[ok], return_inverse=True, return_counts=True)
    good = np.flatnonzero(ok)[cnt[inv] == 1]
    out[cand[good]] = best[good]
    return out


def rejection_warnings(result: BundleResult, cameras, *, max_fraction: float = 0.1) -> list:
    """Warnings for cameras that lost more than ``max_fraction`` of their observations to
    the outlier rejection (a camera noisier than the others, moved, or out of focus)."""
    out = []
    n = np.bincount(result.camera, minlength=len(cameras))
    bad = np.bincount(result.camera[~result.inlier], minlength=len(cameras))
    for ci, cam in enumerate(cameras):
        if n[ci] and bad[ci] > max_fraction * n[ci]:
            out.append(f"camera {cam.name}: {bad[ci]} of its {n[ci]} observations "
                       f"({bad[ci] / n[ci]:.0%}) were rejected as outliers; check its focus and "
                       "marker centres, whether it moved during the recording, and reflections"
                       " in its view")
    return out


def static_reflections(frame, camera, xy, *, tol_px: float = 0.5, min_fraction: float = 0.2,
                       shared_fraction: float = 0.5) -> np.ndarray:
    """Mask ``(N,)`` of blobs that are static reflections rather than the moving markers.

    A blob is one when its camera sees a blob within ``tol_px`` of the same place (a grid
    cell of that size) in at least ``min_fraction`` of the camera's frames, and in at
    least ``shared_fraction`` of those frames the image holds other blobs as well (a
    marker held still shows no such company).
    """
    frame = np.asarray(frame, np.int64)
    camera = np.asarray(camera, np.int64)
    out = np.zeros(len(frame), bool)
    gid, counts = image_groups(frame, camera)
    multi = (counts[gid] > 1).astype(float)
    for ci in np.unique(camera):
        m = np.flatnonzero(camera == ci)
        n_frames = len(np.unique(frame[m]))
        for offset in (0.0, 0.5):  # two staggered grids: a blob on a cell border counts too
            cell = np.floor(xy[m] / tol_px + offset).astype(np.int64)
            _, inv, cnt = np.unique(cell, axis=0, return_inverse=True, return_counts=True)
            inv = inv.ravel()
            company = np.bincount(inv, weights=multi[m], minlength=len(cnt)) / cnt
            static = (cnt >= max(5, min_fraction * n_frames)) & (company >= shared_fraction)
            out[m[static[inv]]] = True
    return out


def reflection_warnings(camera, xy, mask, names) -> list:
    """One warning per camera with blobs of ``mask`` (:func:`static_reflections`)."""
    out = []
    for ci in np.unique(np.asarray(camera)[mask]):
        m = mask & (camera == ci)
        x, y = np.mean(xy[m], axis=0)
        out.append(f"camera {names[ci]}: a static blob near ({x:.0f}, {y:.0f}) px in "
                   f"{m.sum()} frames was taken for a reflection and ignored; cover the "
                   "reflecting object or mask that image area")
    return out


def world_reference(first: str, initial: bool) -> str:
    """The ``reference`` entry of a ball or stick calibration's metadata."""
    where = (f"the initial estimate's world (camera {first} held at its initial pose)"
             if initial else f"camera {first}")
    return where + " (no floor set; run `primas calibrate floor` with an L-frame recording)"


def rescaled(cameras, s: float):
    """Cameras with the world scaled by ``s`` about the first camera's centre ``c0``.

    A point ``X`` becomes ``X' = c0 + s (X − c0)``; projections are unchanged when
    ``t' = s t + (s − 1) R c0`` (the first camera keeps its pose).
    """
    c0 = cameras[0].center
    return [c.replace(t=s * c.t + (s - 1.0) * (c.R @ c0)) for c in cameras]


def _scale_to_length(cameras, pose, camera, marker, xy, n_poses, positions):
    a = np.asarray(positions, float)
    M = len(a)
    X, _ = triangulate(cameras, camera, pose * M + marker, xy, n_poses * M)
    X = X.reshape(n_poses, M, 3)
    i, j = np.triu_indices(M, 1)
    meas = np.linalg.norm(X[:, i] - X[:, j], axis=2)
    true = np.abs(a[i] - a[j])
    ratio = (true[None] / meas)[np.isfinite(meas)]
    if not len(ratio):
        raise CalibrationError("no rod was seen by two cameras at once; wave the rod where "
                               "several cameras see it together")
    return float(np.median(ratio))


def _check_frames(cameras, frame, camera, ok_obs, min_frames, what):
    for ci, cam in enumerate(cameras):
        n = len(np.unique(frame[ok_obs & (camera == ci)]))
        if n < min_frames:
            seen = len(np.unique(frame[camera == ci]))
            extra = "" if seen == n else (f" ({seen} frames had blobs, but only {n} showed the "
                                          "whole rod, its markers on one line at the given "
                                          "spacing)")
            raise CalibrationError(
                f"camera {cam.name} saw {what} in {n} frames{extra}; at least {min_frames} "
                f"are needed: wave it in front of {cam.name}")


def calibrate_stick(cameras, frame, camera, xy, *, positions=DEFAULT_WAND,
                    intrinsics: bool = True, initial: bool = False, free_intrinsics=INTRINSIC_FREE,
                    loss: str = "soft_l1", f_scale: float = 1.0, reject_k: float | None = 5.0,
                    min_frames: int = 30, line_tol_px: float = 2.0,
                    what: str = "the wand") -> tuple[CameraSet, StickResult]:
    """Calibrate all cameras from a recording of a rod with markers at ``positions``.

    Parameters
    ----------
    cameras : sequence of Camera
        One per camera index: the internal parameters (known, or nominal ones — focal
        length, principal point at the image centre, no distortion — when
        ``intrinsics=False``). With ``initial`` their ``R``, ``t`` are the initial estimate.
    frame, camera : (N,) int
        Frame and camera index of each blob (unidentified).
    xy : (N, 2)
        Raw pixel coordinates.
    positions : (M,) float
        Marker positions along the rod (metres, increasing; any origin), ``M ≥ 2``, with
        unequal gaps for ``M ≥ 3``.
    intrinsics : bool
        True: the internal parameters are known and held; False: ``free_intrinsics`` are
        adjusted for every camera.
    initial : bool
        True: use the ``R``, ``t`` of ``cameras`` as the initial estimate (world and scale
        are then theirs, the first camera held).

    Returns
    -------
    CameraSet, StickResult
        World = the first camera's frame (or its initial pose); metres.
    """
    cameras = list(cameras)
    pos = np.asarray(positions, float)
    if pos.ndim != 1 or len(pos) < 2 or np.any(np.diff(pos) <= 0):
        raise InputError(f"the rod needs at least 2 marker positions in increasing order "
                         f"(metres); got {positions!r}")
    if len(pos) >= 3:
        g = np.diff(pos)
        if np.min(np.abs(np.log(g[:, None] / g[None, :])[~np.eye(len(g), dtype=bool)])) < 0.1:
            raise InputError(f"the gaps between the rod's markers {g.tolist()} must differ by "
                             "more than 10 % so the markers can be told apart; move a marker")
    frame = np.asarray(frame, np.int64)
    camera = np.asarray(camera, np.int64)
    xy = np.asarray(xy, float)
    n_input = len(xy)
    fin = np.all(np.isfinite(xy), axis=1)
    frame, camera, xy = frame[fin], camera[fin], xy[fin]
    refl = static_reflections(frame, camera, xy)
    refl_warnings = reflection_warnings(camera, xy, refl, [c.name for c in cameras])
    frame, camera, xy = frame[~refl], camera[~refl], xy[~refl]
    index = np.flatnonzero(fin)[~refl]  # of the input observations
    notes = []
    M = len(pos)
    init = None
    if M >= 3:
        marker = identify_wand_images(cameras, frame, camera, xy, pos, line_tol_px=line_tol_px
                                      if intrinsics else 3 * line_tol_px)
        _check_frames(cameras, frame, camera, marker >= 0, min_frames, what)
        use = marker >= 0
        frames, pose = np.unique(frame[use], return_inverse=True)
        if not initial:
            init = initial_extrinsics(cameras, camera[use], pose * M + marker[use], xy[use],
                                      frame=frame[use], min_frames=min_frames,
                                      ransac_px=1.0 if intrinsics else 8.0, what=what)
            cams = init.cameras
        else:
            cams = cameras
    else:
        cams = cameras
        if not initial:
            cams, init = _initial_from_midpoints(cameras, frame, camera, xy, min_frames,
                                                 intrinsics, what)
        marker = pair_rod_markers(cams, frame, camera, xy, gate_px=10.0)
        _check_frames(cameras, frame, camera, marker >= 0, min_frames, what)
    free = {c.name: (() if i == 0 else ("extrinsics",)) + (() if intrinsics else
            tuple(free_intrinsics)) for i, c in enumerate(cams)}
    stages = [dict(reject_k=reject_k)]
    if not intrinsics:  # a coarse pass (no rejection: the model is still far off) first
        coarse = ("focal", "k1", "extrinsics")
        stages.insert(0, dict(reject_k=None, max_nfev=30, poses=400,
                              free={n: tuple(g for g in gs if g in coarse)
                                    for n, gs in free.items()}))
    for round_ in range(2):
        use = marker >= 0
        frames, pose = np.unique(frame[use], return_inverse=True)
        cams = rescaled(cams, _scale_to_length(cams, pose, camera[use], marker[use], xy[use],
                                               len(frames), pos))
        for st in stages if round_ == 0 else stages[-1:]:
            sub = pose % max(1, len(frames) // st.get("poses", len(frames))) == 0
            res, kept = _adjust(cams, st.get("free", free), pose[sub], camera[use][sub],
                                marker[use][sub], xy[use][sub], len(frames), pos, loss,
                                f_scale, st["reject_k"], st.get("max_nfev"))
            cams = res.cameras
        if round_ == 1:
            break
        # with the adjusted cameras: re-pair a two-marker rod's ends (a tighter gate) and
        # identify the blobs of images left out (part of the rod hidden, stray blobs) by
        # projecting the adjusted rod poses; adjust again if anything changed
        new = pair_rod_markers(cams, frame, camera, xy, gate_px=2.0) if M == 2 else marker
        new = identify_by_prediction(res, frames[kept], pos, frame, camera, xy, new)
        if np.array_equal(new, marker):
            break
        marker = new
    frames = frames[kept]
    local = np.column_stack([pos - pos[0], np.zeros((M, 2))])
    err, center = rigid_length_errors(res.cameras, res, local, np.asarray(res.frame, np.int64),
                                      len(frames))
    md = quality_metadata(res.cameras, res, method="stick", length_err_m=err, center=center)
    md["warnings"] += rejection_warnings(res, res.cameras) + refl_warnings
    n_img = len(np.unique(image_groups(frame, camera)[0]))
    n_id = len(np.unique(image_groups(frame[marker >= 0], camera[marker >= 0])[0]))
    if n_img > n_id:
        notes.append(f"{n_img - n_id} of {n_img} images were not used (blobs not identified as "
                     "the rod's markers)")
    md.update(units="m", reference=world_reference(cams[0].name, initial),
              rod_positions_m=pos.tolist(),
              rod_poses=len(frames), unidentified_images=n_img - n_id)
    cs = CameraSet(tuple(res.cameras), md)
    marker_in = -np.ones(n_input, np.int64)
    marker_in[index] = marker
    return cs, StickResult(res, init, marker_in, frames, n_img - n_id, notes)


def _initial_from_midpoints(cameras, frame, camera, xy, min_frames, intrinsics, what):
    gid, counts = image_groups(frame, camera)
    two = counts[gid] == 2
    idx = np.flatnonzero(two)
    idx = idx[np.argsort(gid[idx], kind="stable")].reshape(-1, 2)
    mid = xy[idx].mean(axis=1)
    fr, cm = frame[idx[:, 0]], camera[idx[:, 0]]
    frames, pt = np.unique(fr, return_inverse=True)
    init = initial_extrinsics(cameras, cm, pt, mid, frame=fr, min_frames=min_frames,
                              ransac_px=4.0 if intrinsics else 10.0, what=what)
    return init.cameras, init


def _adjust(cams, free, pose, camera, marker, xy, n_poses, pos, loss, f_scale, reject_k,
            max_nfev):
    """One bundle adjustment of cameras + rigid rod poses; returns (result, kept poses)."""
    local = np.column_stack([pos - pos[0], np.zeros((len(pos), 2))])
    rv, tv, ok = rod_poses(cams, pose, camera, marker, xy, n_poses, pos)
    if ok.sum() < 4:
        raise CalibrationError("fewer than 4 rod positions could be triangulated; wave the "
                               "rod where several cameras see it together")
    check_spread(np.concatenate([tv[ok], tv[ok] + rodrigues_batch(rv[ok])[:, :, 0] *
                                 local[-1, 0]]), what="the rod")
    keep = ok[pose]
    new_index = np.cumsum(ok) - 1
    b = Bundle(cams, free=free)
    blk = b.add_rigid(local, rv[ok], tv[ok])
    b.observe_rigid(blk, camera[keep], new_index[pose[keep]], marker[keep], xy[keep],
                    frame=new_index[pose[keep]], marker=marker[keep])
    res = b.solve(loss=loss, f_scale=f_scale, reject_k=reject_k, max_nfev=max_nfev)
    return res, ok
