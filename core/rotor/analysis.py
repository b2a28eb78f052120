"""Rotor axis, azimuth and blade angles from unlabelled 3-D markers (paper section 6).

Input: per frame the reconstructed points (unordered, unlabelled; ghosts and missing markers
allowed), and the marker layout (:class:`RotorLayout`: hub ring, chord-pair stations, one
code marker per blade). Steps of :func:`analyze_rotor`:

1. *Nacelle.* Points that stay put from one frame to the next (within ``static_tol``) are the
   nacelle's markers; their positions in the frame where most are seen are the reference and
   every frame's nacelle pose ``X = R_f Q + T_f`` is their least-squares rigid fit (Kabsch).
   All points are taken into this nacelle frame, which removes the tower's motion (and the
   yaw) — the shaft is fixed in the nacelle. Without nacelle markers the world is used.
2. *Rotor axis.* The hub-ring markers turn on one circle about the shaft: the plane fitted to
   all of them over the recording gives the axis ``a`` (its normal), a circle fit in it the
   centre ``c``. ``a`` points upwind (away from the nacelle markers).
3. *Azimuth.* The rotor-plane basis is ``u`` (the up direction projected on the plane) and
   ``v = ±u × a`` with the sign making the azimuth increase with the rotation. A point's
   cylindrical coordinates about the axis are ``(r, θ, z)``. With ``n`` equally spaced hub
   markers ``exp(i n θ_k)`` is the same for all of them, so the hub angle modulo ``360°/n``
   is ``arg Σ_k exp(i n θ_k) / n`` — no marker identity needed (a marker more than 1° off
   the others' common angle, a ghost, is left out); it is unwrapped through the recording
   into the hub's azimuth ``ψ_h`` (split into segments at long hub gaps).
4. *Blades.* Relative to ``ψ_h`` each blade's points stay at one angle: the ``B`` peaks of the
   histogram of ``θ − ψ_h``. The code markers (at each blade's own radius) vote which peak is
   which blade; segments are aligned on these peaks. A point within ``sector_deg`` of a peak
   belongs to that blade, to station ``j`` if ``|r − s_j| < station_tol`` (leading edge when
   ahead in the direction of rotation), or to the code marker.
5. *Angles.* Per frame and blade, the line fitted through the chord-pair midpoints and the
   code marker (all on the pitch axis) gives the blade direction ``d``:
   flap ``β = ∠(a, d) − 90°`` (positive downwind); lead-lag ``ζ = θ(d) − ψ_h − φ_b`` with
   ``φ_b`` the blade's mean position (so ζ has zero mean); chord angle at station ``j``
   ``φ_j = atan2(q·n, q·τ)`` of the chord ``q = p_LE − p_TE`` in the blade's frame (``n`` the
   axis made normal to ``d``, ``τ`` the direction of rotation); torsion = chord angle of the
   outermost minus the innermost station. The rotor azimuth is blade 1's mean position
   ``ψ_h + φ_1`` (0: up).

Gaps are NaN, never a guess: a blade with fewer than ``min_axis_points`` points on its pitch
axis (spanning at least a fifth of the radius) has no flap or lead-lag in that frame; a
station without both chord markers has no chord angle; frames without the hub ring have no
lead-lag; frames whose blades cannot be identified have nothing. :attr:`RotorAngles.notes`
says what is missing and why.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..errors import CalibrationError, InputError, ReconstructionError
from .nacelle import nacelle_poses, static_mask

__all__ = ["RotorLayout", "RotorAngles", "layout_from_model", "analyze_rotor", "wrap_deg",
           "nacelle_poses", "check_calibrated_volume"]


@dataclass(frozen=True)
class RotorLayout:
    """Where the markers are: ``stations`` and ``codes`` (one per blade) are radii (m) from
    the axis, ``hub_radius`` the hub ring's radius with ``hub_markers`` equally spaced;
    ``chords`` (optional) the distance (m) between each station's two chord markers."""

    stations: tuple
    codes: tuple
    hub_radius: float = 0.35
    hub_markers: int = 4
    station_tol: float = 0.15
    chords: tuple | None = None

    @property
    def n_blades(self) -> int:
        return len(self.codes)

    @property
    def radius(self) -> float:
        return float(max(max(self.stations), max(self.codes)))


def layout_from_model(model) -> RotorLayout:
    """The :class:`RotorLayout` of a :class:`core.rotor.model.RotorModel`."""
    R = model.radius
    st = [s * R for s in model.stations]
    chords = np.interp(st, [st[0], st[-1]], model.chord)
    return RotorLayout(tuple(st), tuple(b.code * R for b in model.blades), model.hub_radius,
                       model.hub_markers, chords=tuple(float(x) for x in chords))


@dataclass(eq=False)
class RotorAngles:
    """Result of :func:`analyze_rotor` (angles in degrees, NaN = gap).

    Attributes
    ----------
    time : (F,) ; azimuth_deg : (F,)
        Seconds; blade 1's azimuth (0: up, increasing with the rotation).
    flap_deg, lead_lag_deg, torsion_deg : (F, B)
    chord_deg : (F, B, S)
        Chord angle per station.
    axis, centre : (F, 3)
        Rotor axis (upwind, unit) and hub centre in the world, per frame.
    nacelle_displacement : (F, 3)
        Motion of the nacelle markers' centroid about its mean position (m).
    rotation_hz : float
        Mean rotor speed (revolutions per second).
    blade_offset_deg : (B,)
        Mean azimuth of each blade relative to blade 1.
    stations : (S,) ; notes : list of str
    """

    time: np.ndarray
    azimuth_deg: np.ndarray
    flap_deg: np.ndarray
    lead_lag_deg: np.ndarray
    torsion_deg: np.ndarray
    chord_deg: np.ndarray
    axis: np.ndarray
    centre: np.ndarray
    nacelle_displacement: np.ndarray
    rotation_hz: float
    blade_offset_deg: np.ndarray
    stations: np.ndarray
    notes: list = field(default_factory=list)

    @property
    def n_blades(self) -> int:
        return self.flap_deg.shape[1]


def wrap_deg(x, period: float = 360.0):
    """``x`` wrapped to ``[−period/2, period/2)``."""
    return (np.asarray(x, float) + period / 2) % period - period / 2


def _plane_circle(X):
    """Normal ``(3,)``, centre ``(3,)``, radius and out-of-plane RMS of points ``(N, 3)``
    on one circle (SVD plane fit, then an algebraic circle fit in the plane)."""
    m = X.mean(0)
    _, s, Vt = np.linalg.svd(X - m, full_matrices=False)
    e1, e2, nrm = Vt
    xy = np.column_stack([(X - m) @ e1, (X - m) @ e2])
    A = np.column_stack([2 * xy, np.ones(len(xy))])
    sol = np.linalg.lstsq(A, (xy ** 2).sum(1), rcond=None)[0]
    centre = m + sol[0] * e1 + sol[1] * e2
    radius = float(np.sqrt(sol[2] + sol[0] ** 2 + sol[1] ** 2))
    return nrm, centre, radius, float(s[2] / np.sqrt(len(X)))


def check_calibrated_volume(points, volume, diameter: float, *, margin: float = 0.02,
                            max_outside: float = 0.01) -> float:
    """Fraction of ``points (N, 3)`` outside the calibrated box ``volume`` (``min``, ``max``)
    grown by ``margin`` × ``diameter``; raises :class:`CalibrationError` above
    ``max_outside``."""
    lo = np.asarray(volume["min"], float) - margin * diameter
    hi = np.asarray(volume["max"], float) + margin * diameter
    X = np.asarray(points, float).reshape(-1, 3)
    out = np.any((X < lo) | (X > hi), axis=1)
    frac = float(out.mean()) if len(X) else 0.0
    if frac > max_outside:
        far = X[out]
        raise CalibrationError(
            f"{frac:.0%} of the rotor's markers lie outside the calibrated volume "
            f"{np.round(lo, 2).tolist()} – {np.round(hi, 2).tolist()} m (they reach "
            f"{np.round(far.min(0), 2).tolist()} – {np.round(far.max(0), 2).tolist()} m); "
            "carry the calibration rod through the whole rotor disk, out to the blade tips")
    return frac


def _hub_angle(theta, n, *, tol_deg: float = 1.0):
    """Hub angle modulo 2π/n from the angles ``theta`` of one frame's hub markers; markers
    more than ``tol_deg`` off the others' common angle (ghosts) are left out, and a frame
    whose markers do not agree (two camps) has none (NaN)."""
    e = np.exp(1j * n * np.asarray(theta, float))
    keep = np.ones(len(e), bool)
    while keep.any():
        z = e[keep].sum()
        if abs(z) == 0:
            return np.nan
        off = np.abs(np.angle(e * np.conj(z))) / n
        off[~keep] = 0
        if off.max() <= np.radians(tol_deg):
            return np.angle(z) / n
        keep[np.argmax(off)] = False
        if keep.sum() * 2 < len(e):
            return np.nan
    return np.nan


def _unwrap_segments(alpha, n, max_gap):
    """Unwrapped hub azimuth (rad) and segment id (−1: none) from per-frame ``alpha`` mod
    ``2π/n``; segments break at gaps longer than ``max_gap`` frames."""
    s = 2 * np.pi / n
    idx = np.flatnonzero(np.isfinite(alpha))
    psi = np.full(len(alpha), np.nan)
    seg = -np.ones(len(alpha), np.int64)
    if len(idx) < 2:
        return psi, seg, 0.0
    d = (np.diff(alpha[idx]) + s / 2) % s - s / 2
    step = np.diff(idx)
    rate = float(np.median(d[step == 1])) if np.any(step == 1) else float(np.median(d / step))
    cur, sid = alpha[idx[0]], 0
    psi[idx[0]], seg[idx[0]] = cur, 0
    for i in range(1, len(idx)):
        g = idx[i] - idx[i - 1]
        if g > max_gap:
            sid += 1
            cur = alpha[idx[i]]
        else:
            pred = cur + rate * g
            cur = pred + ((alpha[idx[i]] - pred + s / 2) % s - s / 2)
        psi[idx[i]], seg[idx[i]] = cur, sid
    for k in range(sid + 1):  # short hub gaps inside a segment: interpolated
        m = np.flatnonzero(seg == k)
        inside = np.arange(m[0], m[-1] + 1)
        psi[inside] = np.interp(inside, m, psi[m])
        seg[inside] = k
    return psi, seg, rate


def _segment_peaks(cyl, psi, frames, layout, inner, sector_deg):
    """Mean angle (deg) of each blade relative to the hub azimuth over the ``frames`` of one
    segment, ``(B,)`` (NaN: blade not seen or not identified), and a note or None."""
    B = layout.n_blades
    out = np.full(B, np.nan)
    rel = np.concatenate([wrap_deg(np.degrees(cyl[i][1][cyl[i][0] > inner] - psi[i]))
                          for i in frames] + [np.zeros(0)])
    rr = np.concatenate([cyl[i][0][cyl[i][0] > inner] for i in frames] + [np.zeros(0)])
    if len(rel) < 5 * B:
        return out, "too few blade markers to find the blades"
    hist, edges = np.histogram(rel, bins=360, range=(-180, 180))
    centres = 0.5 * (edges[:-1] + edges[1:])
    sm = np.convolve(np.r_[hist[-5:], hist, hist[:5]], np.ones(5), "same")[5:-5].astype(float)
    peaks, heights = [], []
    for _ in range(B):
        j = int(np.argmax(sm))
        peaks.append(centres[j])
        heights.append(sm[j])
        sm[np.abs(wrap_deg(centres - centres[j])) < 180.0 / B] = -1
    peaks = np.array(peaks)
    seen = np.array(heights) > 0.1 * max(heights)
    near = np.argmin(np.abs(wrap_deg(rel[:, None] - peaks[None])), axis=1)
    close = np.abs(wrap_deg(rel - peaks[near])) < sector_deg
    for j in range(B):  # refine: circular mean of the points near each peak
        m = close & (near == j)
        if m.any():
            peaks[j] = np.degrees(np.angle(np.mean(np.exp(1j * np.radians(rel[m])))))
    votes = np.zeros((B, B))
    for b, code in enumerate(layout.codes):
        m = close & (np.abs(rr - code) < layout.station_tol)
        np.add.at(votes[:, b], near[m], 1)
    votes[~seen] = 0
    if votes.sum() == 0:
        return out, "no code marker seen; the blades are not identified (no angles)"
    rows, cols = linear_sum_assignment(-votes)
    note = None
    for rj, b in zip(rows, cols, strict=True):
        if seen[rj] and (votes[rj, b] > 0 or votes[seen].sum() > 0 and seen.sum() == B):
            out[b] = peaks[rj]
    missing = [b + 1 for b in range(B) if not np.isfinite(out[b])]
    if missing:
        note = f"blade(s) {missing} not seen or not identified (no angles)"
    return out, note


def _blade_frame(p, r, rel, psi_deg, peak, b, *, layout, c, a, u, v, inner, sector_deg,
                 min_axis_points, line_tol):
    """Flap, in-plane angle (deg) and chord angles ``(S,)`` of blade ``b`` in one frame from
    the frame's moving points ``p (N, 3)`` (``r`` radius, ``rel`` angle to the hub, deg), or
    None when too few of its markers are on its pitch axis."""
    sel = (r > inner) & (np.abs(wrap_deg(rel - peak)) < sector_deg)
    if not sel.any():
        return None
    pb, rb = p[sel], r[sel]
    tb = np.radians(psi_deg + peak)
    tau = -np.sin(tb) * u + np.cos(tb) * v
    st = np.asarray(layout.stations, float)
    axis_pts, pairs = [], {}
    code = np.abs(rb - layout.codes[b]) < layout.station_tol
    if code.sum() == 1:
        axis_pts.append(pb[code][0])
    j_of = np.argmin(np.abs(rb[:, None] - st[None]), axis=1)
    at = np.abs(rb - st[j_of]) < layout.station_tol
    for j in range(len(st)):
        m = np.flatnonzero(at & (j_of == j))
        if len(m) != 2:
            continue
        side = (pb[m] - pb[m].mean(0)) @ tau
        length = np.linalg.norm(pb[m[0]] - pb[m[1]])
        if np.sign(side[0]) == np.sign(side[1]) or (
                layout.chords is not None and abs(length - layout.chords[j]) > line_tol):
            continue
        le, te = (m[0], m[1]) if side[0] > 0 else (m[1], m[0])
        pairs[len(axis_pts)] = (j, pb[le], pb[te])
        axis_pts.append(0.5 * (pb[le] + pb[te]))
    A = np.array(axis_pts).reshape(-1, 3)
    keep = np.ones(len(A), bool)
    while keep.sum() >= min_axis_points:  # line fit; drop the worst point beyond line_tol
        mA = A[keep].mean(0)
        d = np.linalg.svd(A[keep] - mA)[2][0]
        w = A - mA
        off = np.linalg.norm(w - np.outer(w @ d, d), axis=1)
        off[~keep] = 0
        if off.max() <= line_tol:
            break
        keep[np.argmax(off)] = False
    else:
        return None
    rad = (A[keep] - c) @ (np.cos(tb) * u + np.sin(tb) * v)
    if rad.max() - rad.min() < 0.2 * layout.radius:
        return None
    if d @ (mA - c) < 0:
        d = -d
    n = a - (a @ d) * d
    n /= np.linalg.norm(n)
    tp = tau - (tau @ d) * d - (tau @ n) * n
    tp /= np.linalg.norm(tp)
    chord = np.full(len(st), np.nan)
    for k, (j, le, te) in pairs.items():
        if keep[k]:
            q = le - te
            chord[j] = np.degrees(np.arctan2(q @ n, q @ tp))
    return (np.degrees(np.arccos(np.clip(a @ d, -1, 1))) - 90.0,
            np.degrees(np.arctan2(d @ v, d @ u)), chord)


def analyze_rotor(frames, rate: float, layout: RotorLayout, *, up=(0.0, 0.0, 1.0),
                  static_tol: float = 0.01, sector_deg: float = 20.0, min_axis_points: int = 3,
                  max_hub_gap: float = 0.2, line_tol: float = 0.02, calibrated_volume=None,
                  diameter: float | None = None) -> RotorAngles:
    """Rotor axis, azimuth and blade angles from per-frame 3-D points (see the module doc).

    Parameters
    ----------
    frames : sequence of (N_f, 3) array_like
        Each frame's points (metres), any order; NaN rows ignored.
    rate : float
        Frames per second.
    layout : RotorLayout
    up : (3,)
        World up (the azimuth's zero).
    static_tol : float
        Largest frame-to-frame motion (m) of a nacelle marker.
    sector_deg : float
        Largest angle (about the axis) of a blade's point from the blade's mean position.
    min_axis_points : int
        Points on a blade's pitch axis (chord-pair midpoints, code marker) for its angles.
    max_hub_gap : float
        Longest gap (s) of the hub ring bridged by the predicted rotation; longer gaps start
        a new segment, identified again by the code markers.
    line_tol : float
        Largest distance (m) of a pitch-axis point from the blade's fitted line, and largest
        error of a chord pair's length (with ``layout.chords``): points beyond are dropped
        (ghosts, merged or misplaced markers).
    calibrated_volume : dict, optional
        ``{"min", "max"}`` of the calibration (``CameraSet.metadata["calibrated_volume"]``):
        a rotor reaching outside it raises :class:`CalibrationError`.
    """
    if not rate > 0:
        raise InputError(f"rate must be a positive number of frames per second; got {rate}")
    frames = [np.asarray(f, float).reshape(-1, 3) for f in frames]
    frames = [f[np.all(np.isfinite(f), axis=1)] for f in frames]
    F, B, S = len(frames), layout.n_blades, len(layout.stations)
    if F < 3:
        raise InputError(f"the rotor analysis needs at least 3 frames; got {F}")
    notes = []
    static = static_mask(frames, static_tol)
    Rn, Tn, n_ok, Q = nacelle_poses(frames, static)
    if not len(Q):
        notes.append("no nacelle markers found (points that stay put): the world is taken as "
                     "the nacelle frame, tower motion is not removed")
    elif not n_ok.all():
        notes.append(f"nacelle pose not measured in {np.sum(~n_ok)} frames (fewer than 3 "
                     "consistent nacelle markers): interpolated")
    local = [(f - Tn[i]) @ Rn[i] for i, f in enumerate(frames)]  # Rᵀ (X − T)
    moving = [p[~m] for p, m in zip(local, static, strict=True)]
    allm = np.concatenate(moving + [np.zeros((0, 3))])
    if len(allm) < 10:
        raise ReconstructionError(f"only {len(allm)} moving markers in {F} frames; is the rotor "
                                  "turning and in view of at least two cameras?")
    if calibrated_volume is not None:
        world = np.concatenate([f[~m] for f, m in zip(frames, static, strict=True)])
        frac = check_calibrated_volume(world, calibrated_volume,
                                       diameter or 2 * layout.radius)
        if frac > 0:
            notes.append(f"{frac:.1%} of the rotor markers lie just outside the calibrated volume")
    # --- rotor axis from the hub ring (iterated: the first centre is the points' mean) ---
    c = np.median(allm, axis=0)
    inner = 0.5 * (layout.hub_radius + min(min(layout.stations), min(layout.codes)))
    a = None
    for _ in range(3):
        hub = allm[np.linalg.norm(allm - c, axis=1) < inner]
        if a is not None:
            z = (hub - c) @ a
            r = np.linalg.norm(hub - c - z[:, None] * a, axis=1)
            hub = hub[(np.abs(z) < 0.1) & (np.abs(r - layout.hub_radius) < 0.1)]
        if len(hub) < 10:
            raise ReconstructionError(
                f"the hub ring was seen {len(hub)} times; the rotor axis comes from the hub "
                f"markers (radius {layout.hub_radius} m): make them visible to two cameras")
        a, c, radius, flat = _plane_circle(hub)
        res = np.abs((hub - c) @ a)
        far = res > max(5 * np.sqrt(np.mean(res ** 2)), 1e-3)
        if far.any() and (~far).sum() >= 10:  # strays in the ring's band: fit without them
            a, c, radius, flat = _plane_circle(hub[~far])
    if abs(radius - layout.hub_radius) > 0.05 * layout.hub_radius or flat > 0.01:
        notes.append(f"the hub ring fits a circle of radius {radius:.3f} m (layout "
                     f"{layout.hub_radius} m) with {flat * 1e3:.1f} mm out of plane; check the "
                     "layout")
    if len(Q):
        if a @ (c - Q.mean(0)) < 0:
            a = -a
    upwind_unknown = not len(Q)
    upv = np.asarray(up, float)
    u = upv - (upv @ a) * a
    u /= np.linalg.norm(u)
    v = np.cross(u, a)
    # --- hub azimuth ---
    cyl = []
    alpha = np.full(F, np.nan)
    for i, p in enumerate(moving):
        w = p - c
        z = w @ a
        rho = w - z[:, None] * a
        r = np.linalg.norm(rho, axis=1)
        th = np.arctan2(rho @ v, rho @ u)
        cyl.append((r, th, z))
        h = (np.abs(r - layout.hub_radius) < 0.08) & (np.abs(z) < 0.1)
        if h.any():
            alpha[i] = _hub_angle(th[h], layout.hub_markers)
    max_gap = max(1, int(round(max_hub_gap * rate)))
    psi, seg, step = _unwrap_segments(alpha, layout.hub_markers, max_gap)
    if step < 0:  # turning the other way: mirror v so that the azimuth increases
        v = -v
        alpha = -alpha
        cyl = [(r, -th, z) for r, th, z in cyl]
        psi, seg, step = _unwrap_segments(alpha, layout.hub_markers, max_gap)
    rotation_hz = step * rate / (2 * np.pi)
    if np.sum(seg < 0):
        notes.append(f"{np.sum(seg < 0)} frames without the hub ring: no angles there")
    # --- blade peaks relative to the hub, identified by the code markers ---
    s_deg = 360.0 / layout.hub_markers
    n_seg = int(seg.max()) + 1
    peaks_all = np.full((max(n_seg, 1), B), np.nan)
    for k in range(n_seg):
        peaks_all[k], note = _segment_peaks(cyl, psi, np.flatnonzero(seg == k), layout, inner,
                                            sector_deg)
        if note:
            notes.append(f"frames {np.flatnonzero(seg == k)[0]}–{np.flatnonzero(seg == k)[-1]}"
                         f": {note}")
    good = np.flatnonzero(np.any(np.isfinite(peaks_all), axis=1))
    if not len(good):
        raise ReconstructionError("no blade could be identified: the code markers (at radii "
                                  f"{[round(x, 2) for x in layout.codes]} m) were not seen")
    main = good[np.argmax([np.sum(seg == k) for k in good])]
    peaks = peaks_all[main].copy()
    for k in range(n_seg):  # align each segment's hub azimuth on the main segment's peaks
        both = np.isfinite(peaks_all[k]) & np.isfinite(peaks)
        if k == main:
            continue
        if not both.any():
            seg[seg == k] = -1
            continue
        b0 = int(np.flatnonzero(both)[0])
        delta = wrap_deg(peaks_all[k, b0] - peaks[b0])
        psi[seg == k] += np.radians(s_deg * np.round(delta / s_deg))
        peaks = np.where(np.isfinite(peaks), peaks, peaks_all[k] - s_deg * np.round(
            delta / s_deg))
    # --- per frame and blade ---
    flap = np.full((F, B), np.nan)
    inplane = np.full((F, B), np.nan)
    chord = np.full((F, B, S), np.nan)
    short_axis = np.zeros(B, np.int64)
    frame_ctx = dict(layout=layout, c=c, a=a, u=u, v=v, inner=inner, sector_deg=sector_deg,
                     min_axis_points=min_axis_points, line_tol=line_tol)
    for i in range(F):
        if seg[i] < 0:
            continue
        r, th, _ = cyl[i]
        rel = wrap_deg(np.degrees(th - psi[i]))
        for b in range(B):
            if not np.isfinite(peaks_all[seg[i], b]):
                short_axis[b] += 1
                continue
            got = _blade_frame(moving[i], r, rel, np.degrees(psi[i]), peaks[b], b, **frame_ctx)
            if got is None:
                short_axis[b] += 1
                continue
            flap[i, b], inplane[i, b], chord[i, b] = got
    for b in range(B):
        if short_axis[b]:
            notes.append(f"blade {b + 1}: no flap angle in {short_axis[b]} frames (fewer than "
                         f"{min_axis_points} markers on its pitch axis, or too short a span)")
    rel_lag = wrap_deg(inplane - np.degrees(psi)[:, None])
    offs = np.array([np.degrees(np.angle(np.mean(np.exp(1j * np.radians(x[np.isfinite(x)])))))
                     if np.isfinite(x).any() else np.nan for x in rel_lag.T])
    lag = wrap_deg(rel_lag - offs[None])
    no_hub = ~np.isfinite(alpha)
    lag[no_hub] = np.nan  # the hub's own azimuth was interpolated there
    torsion = chord[:, :, -1] - chord[:, :, 0]
    for b in range(B):
        miss = np.isfinite(flap[:, b]) & ~np.isfinite(torsion[:, b])
        if miss.any():
            notes.append(f"blade {b + 1}: no torsion in {miss.sum()} frames (a chord pair of the "
                         "innermost or outermost station incomplete)")
    azimuth = np.mod(np.degrees(psi) + offs[0], 360.0)
    if upwind_unknown:
        if np.nanmean(flap) < 0:
            a, flap = -a, -flap
        notes.append("rotor axis direction (upwind) taken from the blades' mean coning "
                     "(no nacelle markers)")
    axis_w = np.einsum("fij,j->fi", Rn, a)
    centre_w = np.einsum("fij,j->fi", Rn, c) + Tn
    disp = np.zeros((F, 3)) if not len(Q) else (
        np.einsum("fij,j->fi", Rn, Q.mean(0)) + Tn)
    disp = disp - disp.mean(axis=0)
    return RotorAngles(np.arange(F) / float(rate), azimuth, flap, lag, torsion, chord, axis_w,
                       centre_w, disp, float(rotation_hz), wrap_deg(offs - offs[0]) % 360.0,
                       np.asarray(layout.stations, float), notes)
