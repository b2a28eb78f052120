"""Kinematics of a wind-turbine rotor with markers, and its exact ground truth.

The paper's large-object application (sections 4.3 and 6): a 10 m rotor with retro-reflective
markers on its blades, seen from 30–60 m. :func:`simulate` turns a :class:`RotorModel` into
marker positions over time with the angles that produced them (:class:`RotorTruth`).

Geometry (world = Blender's, metres, Z up)
-----------------------------------------
* The tower stands at ``(hub[0], hub[1], 0)``; its top carries the nacelle, which carries the
  shaft. The *rest frame* is the world with the tower unbent.
* The rotor axis ``a`` (unit, pointing upwind, i.e. out of the rotor face) is the horizontal
  heading ``yaw_deg`` (0: facing −Y) tilted up by ``tilt_deg``. The rotor plane has the
  basis ``u`` (world Z projected on the plane: "up") and ``v = u × a``; a blade at azimuth
  ``ψ`` points along ``cos ψ u + sin ψ v``. The rotor turns with ψ increasing, i.e.
  clockwise seen from upwind, at ``rate_hz`` revolutions per second:
  ``ψ(t) = 360° rate_hz t + azimuth0_deg``; blade ``b`` has azimuth ``ψ_b = ψ + offset_b``.
* Each blade is a rigid line through the hub centre ``c`` (a teetering/flapping hinge at the
  centre), turned in the rotor plane by the lead-lag angle ``ζ_b`` (positive ahead, in the
  direction of rotation) and out of it by the flap angle ``β_b`` (positive downwind):
  ``e = cos(ψ_b + ζ_b) u + sin(ψ_b + ζ_b) v``, direction ``d = cos β e − sin β a``, so the
  angle between ``a`` and ``d`` is exactly ``90° + β`` (the paper's flap angle definition).
* Chord pairs: at span station ``s`` a leading-edge and a trailing-edge marker at
  ``c + s d ± (chord(s) / 2) q`` with ``q = cos φ τ + sin φ n``; ``τ`` the in-plane direction
  of rotation, ``n = sin β e + cos β a`` the blade's out-of-plane normal and
  ``φ(s, t) = pitch + (twist + θ(t)) (s − s_0) / (R − s_0)`` the chord angle (``θ`` the
  elastic tip torsion, ``s_0`` the innermost station). A *code marker* on the pitch axis at a
  radius of its own tells each blade apart.
* Hub: ``hub_markers`` markers equally spaced on a ring of ``hub_radius`` in the plane through
  ``c`` normal to ``a``, turning with ``ψ`` (not with the blades' lead-lag). Nacelle: four
  markers on brackets just upwind of the nacelle's front face, where the upwind cameras
  see them past the nacelle box (:meth:`RotorModel.nacelle_local`).
* Prescribed motions are sums of harmonics of the blade's own azimuth, ``Σ A_k cos(k ψ_b +
  φ_k)`` (degrees), i.e. peaks at ``k`` times the rotor frequency ("kP"). The tower top
  moves by ``δ(t) = Σ (A_fa f̂ + A_ss ŝ) cos(2π f t + φ)`` (fore-aft along the horizontal axis,
  side-side across), and the nacelle turns with the tower's top slope ``1.5 |δ| / H``
  (cantilever) about ``ẑ × δ``.

The default model is the paper's test turbine: two *different* blades, one with a larger
mean flap (the angular offset of fig. 8) and other harmonic amplitudes (the different
spectral peak heights of fig. 9), 180° apart.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError

__all__ = ["BladeSpec", "RotorModel", "RotorTruth", "paper_blades", "simulate", "harmonics",
           "rotation_vectors"]


@dataclass(frozen=True)
class BladeSpec:
    """One blade: azimuth offset and prescribed motions.

    Attributes
    ----------
    offset_deg : float
        Azimuth of the blade relative to blade 1.
    flap_mean_deg : float
        Static flap (coning) angle.
    flap, lead_lag, torsion : tuple of (k, amplitude_deg, phase_deg)
        Harmonics of the blade's azimuth; ``torsion`` is the elastic twist at the tip.
    pitch_deg, twist_deg : float
        Chord angle at the innermost station and the built-in twist to the tip.
    code : float
        Radius of the blade's code marker as a fraction of the rotor radius.
    """

    offset_deg: float = 0.0
    flap_mean_deg: float = 1.0
    flap: tuple = ((1, 0.30, 20.0), (2, 0.12, -40.0), (3, 0.05, 60.0))
    lead_lag: tuple = ((1, 0.10, 0.0),)
    torsion: tuple = ((1, 0.20, 0.0), (2, 0.10, 30.0))
    pitch_deg: float = 6.0
    twist_deg: float = -4.0
    code: float = 0.4


def paper_blades(n_blades: int = 2) -> tuple:
    """Blades as on the paper's test turbine: evenly spaced, each different in mean flap and
    harmonic amplitudes; code markers at 40, 60, 80 % of the radius."""
    if n_blades not in (2, 3):
        raise InputError(f"the rotor model has 2 or 3 blades; got {n_blades}")
    specs = [
        BladeSpec(0.0, 1.0, ((1, 0.30, 20.0), (2, 0.12, -40.0), (3, 0.05, 60.0)),
                  code=0.4),
        BladeSpec(360.0 / n_blades, 1.6, ((1, 0.45, 20.0), (2, 0.07, -40.0), (3, 0.08, 60.0)),
                  lead_lag=((1, 0.08, 10.0),), torsion=((1, 0.25, 10.0), (2, 0.05, 30.0)),
                  code=0.6),
        BladeSpec(720.0 / n_blades, 1.3, ((1, 0.38, 20.0), (2, 0.10, -40.0), (3, 0.06, 60.0)),
                  lead_lag=((1, 0.12, -10.0),), code=0.8),
    ]
    return tuple(specs[:n_blades])


@dataclass(frozen=True)
class RotorModel:
    """A turbine with markers (see the module docstring for the geometry).

    ``stations`` are the span stations with chord pairs as fractions of the radius;
    ``chord`` the pair spacing (m) at the innermost and outermost station (linear between);
    ``tower`` harmonics ``(frequency_hz, fore_aft_m, side_side_m, phase_deg)``;
    ``marker_radius`` the markers' radius (m; the renderer's spheres).
    """

    diameter: float = 10.0
    blades: tuple = field(default_factory=paper_blades)
    hub: tuple = (0.0, 0.0, 20.0)
    yaw_deg: float = 0.0
    tilt_deg: float = 4.0
    rate_hz: float = 1.0
    azimuth0_deg: float = 0.0
    stations: tuple = (0.3, 0.5, 0.7, 0.9)
    chord: tuple = (0.45, 0.25)
    hub_radius: float = 0.35
    hub_markers: int = 4
    overhang: float = 1.2
    tower: tuple = ((0.85, 0.010, 0.004, 0.0), (2.0, 0.004, 0.0, 45.0))
    marker_radius: float = 0.05

    def __post_init__(self):
        R = 0.5 * self.diameter
        if not (np.isfinite(self.diameter) and self.diameter > 0):
            raise InputError(f"diameter must be a positive number of metres; got {self.diameter}")
        if len(self.blades) not in (2, 3):
            raise InputError(f"the rotor model has 2 or 3 blades; got {len(self.blades)}")
        st = np.asarray(self.stations, float)
        if len(st) < 2 or np.any(np.diff(st) <= 0) or st[0] * R <= self.hub_radius or st[-1] > 1:
            raise InputError(f"stations must be at least 2 increasing fractions of the radius "
                             f"beyond the hub ring ({self.hub_radius} m) and at most 1; got "
                             f"{self.stations}")
        codes = [b.code for b in self.blades]
        gap = min(np.min(np.abs(np.subtract.outer(codes, codes))[~np.eye(len(codes), dtype=bool)]),
                  np.min(np.abs(np.subtract.outer(codes, st))))
        if gap * R < 0.3:
            raise InputError(f"the blades' code radii {codes} must differ from each other and from "
                             f"the stations {self.stations} by at least 0.3 m so the blades can "
                             "be told apart")
        if self.hub_markers < 1 or self.rate_hz <= 0 or self.hub[2] <= R:
            raise InputError(f"need hub_markers >= 1, rate_hz > 0 and a hub higher than the "
                             f"radius; got {self.hub_markers}, {self.rate_hz}, {self.hub}")

    @property
    def radius(self) -> float:
        return 0.5 * self.diameter

    @property
    def n_blades(self) -> int:
        return len(self.blades)

    def axis_rest(self) -> np.ndarray:
        """(3,) rotor axis (upwind) with the tower at rest."""
        y, t = np.radians(self.yaw_deg), np.radians(self.tilt_deg)
        return np.array([np.sin(y) * np.cos(t), -np.cos(y) * np.cos(t), np.sin(t)])

    def plane_basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(a, u, v)`` at rest: axis, up in the rotor plane, ``v = u × a``."""
        a = self.axis_rest()
        u = np.array([0.0, 0.0, 1.0]) - a[2] * a
        u /= np.linalg.norm(u)
        return a, u, np.cross(u, a)

    def tower_top(self) -> np.ndarray:
        """(3,) tower top (the nacelle's pivot) at rest: ``overhang`` downwind of the hub."""
        return np.asarray(self.hub, float) - [0.0, 0.0, 0.6] - self.overhang * \
            np.r_[self.axis_rest()[:2], 0.0]

    def nacelle_local(self) -> np.ndarray:
        """(4, 3) nacelle markers at rest (world coordinates): on brackets about 2 m × 1.1 m
        (across × up) just upwind of the nacelle box's front face (0.64 m behind the hub,
        so 6–19 cm before the face). There every upwind camera sees them past the box (on
        its sides or top, the box hides them from the cameras on the other side or below),
        and their spread measures the nacelle's small rotations (the tower top's slope, up
        to ~0.05°): with a 0.84 m square on the front face the flap error doubled. The
        layout is not symmetric, so two-camera matches of it are less often ambiguous."""
        a, u, v = self.plane_basis()
        c = np.asarray(self.hub, float)
        rel = [(-0.64, 1.0, 0.6), (-0.5, -0.95, 0.55), (-0.55, 0.9, -0.6), (-0.64, -1.0, -0.5)]
        return np.array([c + x * a + y * v + z * u for x, y, z in rel])

    def marker_layout(self):
        """Names, kinds, blade index (−1: none), span radius (m; NaN) and chord side
        (+1 leading edge, −1 trailing, 0 on the axis) of every marker, in output order."""
        names, kind, blade, radius, side = [], [], [], [], []
        for i in range(4):
            names.append(f"nacelle{i}"), kind.append("nacelle"), blade.append(-1)
            radius.append(np.nan), side.append(0)
        for k in range(self.hub_markers):
            names.append(f"hub{k}"), kind.append("hub"), blade.append(-1)
            radius.append(self.hub_radius), side.append(0)
        for b, spec in enumerate(self.blades):
            for j, s in enumerate(self.stations):
                for sd, tag in ((1, "le"), (-1, "te")):
                    names.append(f"blade{b + 1}_s{j}{tag}"), kind.append("blade")
                    blade.append(b), radius.append(s * self.radius), side.append(sd)
            names.append(f"blade{b + 1}_code"), kind.append("code"), blade.append(b)
            radius.append(spec.code * self.radius), side.append(0)
        return names, np.array(kind), np.array(blade), np.array(radius), np.array(side)


def harmonics(terms, angle_rad) -> np.ndarray:
    """``Σ A_k cos(k angle + φ_k)`` in degrees for ``terms`` ``((k, A_deg, φ_deg), ...)``."""
    out = np.zeros(np.shape(angle_rad))
    for k, amp, phase in terms:
        out = out + amp * np.cos(k * angle_rad + np.radians(phase))
    return out


def rotation_vectors(rv: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(F, 3, 3)`` of rotation vectors ``(F, 3)`` (Rodrigues)."""
    th = np.linalg.norm(rv, axis=1)
    k = rv / np.where(th > 0, th, 1.0)[:, None]
    K = np.zeros((len(rv), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K = K - K.transpose(0, 2, 1)
    s, c = np.sin(th)[:, None, None], np.cos(th)[:, None, None]
    return np.eye(3) + s * K + (1 - c) * K @ K


@dataclass(frozen=True, eq=False)
class RotorTruth:
    """Marker positions and the angles that produced them.

    Attributes
    ----------
    time : (F,) float64
        Seconds from the first frame.
    names : list of str, length M
    kind, blade, radius, side : (M,)
        As :meth:`RotorModel.marker_layout`.
    markers : (F, M, 3) float64
        World positions (m).
    azimuth_deg : (F,) float64
        Blade 1's azimuth (0: up, increasing with the rotation), wrapped to [0, 360).
    flap_deg, lead_lag_deg, torsion_deg : (F, B) float64
        Flap angle, lead-lag angle and the chord angle of the outermost minus the innermost
        station (built-in twist + elastic torsion).
    chord_deg : (F, B, S) float64
        Chord angle at each station.
    axis : (F, 3), centre : (F, 3)
        Rotor axis (upwind) and hub centre.
    tower : (F, 3)
        Tower-top displacement (m).
    nacelle_R : (F, 3, 3)
        Nacelle rotation (rest → now).
    """

    model: RotorModel
    time: np.ndarray
    names: list
    kind: np.ndarray
    blade: np.ndarray
    radius: np.ndarray
    side: np.ndarray
    markers: np.ndarray
    azimuth_deg: np.ndarray
    flap_deg: np.ndarray
    lead_lag_deg: np.ndarray
    torsion_deg: np.ndarray
    chord_deg: np.ndarray
    axis: np.ndarray
    centre: np.ndarray
    tower: np.ndarray
    nacelle_R: np.ndarray

    @property
    def rate(self) -> float:
        return 1.0 / float(self.time[1] - self.time[0]) if len(self.time) > 1 else 1.0


def simulate(model: RotorModel, n_frames: int, *, rate: float = 50.0) -> RotorTruth:
    """Marker positions of ``model`` over ``n_frames`` frames at ``rate`` frames per second."""
    if int(n_frames) < 1 or not rate > 0:
        raise InputError(f"need n_frames >= 1 and a positive rate; got {n_frames}, {rate}")
    F = int(n_frames)
    t = np.arange(F) / float(rate)
    a, u, v = model.plane_basis()
    c0 = np.asarray(model.hub, float)
    R = model.radius
    psi = np.radians(360.0 * model.rate_hz * t + model.azimuth0_deg)
    st = np.asarray(model.stations, float) * R
    s0 = st[0]
    chords = np.interp(st, [st[0], st[-1]], model.chord)
    rest = [model.nacelle_local()]
    ring = 2 * np.pi * np.arange(model.hub_markers) / model.hub_markers
    ang = psi[:, None] + ring[None]
    rest_f = [np.repeat(rest[0][None], F, axis=0),
              c0 + model.hub_radius * (np.cos(ang)[..., None] * u + np.sin(ang)[..., None] * v)]
    B = model.n_blades
    flap = np.zeros((F, B))
    lag = np.zeros((F, B))
    chord_deg = np.zeros((F, B, len(st)))
    for b, spec in enumerate(model.blades):
        pb = psi + np.radians(spec.offset_deg)
        flap[:, b] = spec.flap_mean_deg + harmonics(spec.flap, pb)
        lag[:, b] = harmonics(spec.lead_lag, pb)
        tors = harmonics(spec.torsion, pb)
        inplane = pb + np.radians(lag[:, b])
        e = np.cos(inplane)[:, None] * u + np.sin(inplane)[:, None] * v
        tau = -np.sin(inplane)[:, None] * u + np.cos(inplane)[:, None] * v
        be = np.radians(flap[:, b])[:, None]
        d = np.cos(be) * e - np.sin(be) * a
        n = np.sin(be) * e + np.cos(be) * a
        frac = (st - s0) / (R - s0)
        phi = spec.pitch_deg + (spec.twist_deg + tors[:, None]) * frac[None]
        chord_deg[:, b] = phi
        q = (np.cos(np.radians(phi))[..., None] * tau[:, None] +
             np.sin(np.radians(phi))[..., None] * n[:, None])  # (F, S, 3)
        centre_line = c0 + st[None, :, None] * d[:, None]
        pts = np.stack([centre_line + 0.5 * chords[None, :, None] * q,
                        centre_line - 0.5 * chords[None, :, None] * q], axis=2)  # (F,S,2,3)
        rest_f.append(pts.reshape(F, -1, 3))
        rest_f.append((c0 + spec.code * R * d)[:, None])
    P = np.concatenate(rest_f, axis=1)
    # tower motion: top displacement and the nacelle's rotation with the top slope
    fa = np.r_[a[:2], 0.0] / np.linalg.norm(a[:2])
    ss = np.cross([0.0, 0.0, 1.0], fa)
    delta = np.zeros((F, 3))
    for f_hz, amp_fa, amp_ss, ph in model.tower:
        w = np.cos(2 * np.pi * f_hz * t + np.radians(ph))[:, None]
        delta += w * (amp_fa * fa + amp_ss * ss)
    top = model.tower_top()
    H = top[2]
    Rn = rotation_vectors(1.5 / H * np.cross([0.0, 0.0, 1.0], delta))
    P = np.einsum("fij,fmj->fmi", Rn, P - top) + top + delta[:, None]
    names, kind, blade, radius, side = model.marker_layout()
    az = np.mod(np.degrees(psi) + model.blades[0].offset_deg, 360.0)
    return RotorTruth(model, t, names, kind, blade, radius, side, P, az, flap, lag,
                      chord_deg[:, :, -1] - chord_deg[:, :, 0], chord_deg,
                      np.einsum("fij,j->fi", Rn, a), np.einsum("fij,j->fi", Rn, c0 - top) + top
                      + delta, delta, Rn)
