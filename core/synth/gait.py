"""A procedural walk of the built-in figure (:mod:`core.rig.figure`): deterministic, smooth
and with the feet planted, for synthetic takes, tests and the demo.

Gait angle curves after D. A. Winter, *Biomechanics and Motor Control of Human Movement*,
4th ed. (2009), ch. 4 and appendix A (typical sagittal joint angles of normal walking).
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d

from ..errors import InputError
from ..rig.figure import (
    Figure,
    Motion,
    _check_frames_rate,
    _motion,
    _rot,
    contact_points,
    forward_kinematics,
)

__all__ = ["walk"]

_FLOOR_TAU = 0.002  # m: soft minimum of the contact heights that sets the figure's height
_SUPPORT_TAU = 0.003  # m: softmax width of the contact weights that keep the support still
_SMOOTH = 0.02  # s: Gaussian smoothing of the figure's height and velocity (soft landings)

# Sagittal joint angles (degrees) of normal walking at key fractions of the gait cycle
# (0 = heel strike), after Winter (2009): thigh flexion from the vertical, knee flexion,
# and ankle dorsiflexion, interpolated by periodic cubic splines (C2). The stance values
# were then adjusted (by < 6°, Powell's method) to minimise the pelvis's speed fluctuation
# and the supporting contact's creep under this module's contact model.
# fmt: off
_GAIT_KEYS = {  # name: (cycle fractions, degrees)
    "hip": ((0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.87, 0.95),
            (22, 18.9, 10.5, -0.5, -9.9, -13.7, -12.9, -9.9, -1, 8, 17, 23, 25, 23)),
    "knee": ((0.0, 0.06, 0.15, 0.25, 0.35, 0.42, 0.5, 0.55, 0.6, 0.66, 0.71, 0.8, 0.85, 0.9,
              0.95),
             (4, 9.3, 14.1, 10.8, 5.6, 6.2, 15.2, 25.1, 35.7, 56, 62, 54, 40, 20, 7)),
    "ankle": ((0.0, 0.06, 0.12, 0.25, 0.4, 0.48, 0.55, 0.62, 0.67, 0.72, 0.78, 0.85, 0.92, 0.97),
              (0, -1.2, 1.8, 7.9, 6.7, 10.1, 5.5, -15, -10, 0, 6, 7, 4, 1)),
}
# fmt: on


def _leg_angles(phase, scale):
    """Hip (thigh), knee, ankle and toe angles in radians at gait-cycle fractions ``phase``.

    The toe (MTP) extension keeps the toes flat on the floor from heel rise to toe-off: it
    follows the foot's pitch ``knee - hip - ankle`` (a smooth max with 0), faded in over
    0.30-0.38 of the cycle and out over 0.60-0.70, so the foot rolls over the ball.
    """
    out = []
    for name in ("hip", "knee", "ankle"):
        fractions, degrees = _GAIT_KEYS[name]
        x = np.append(fractions, 1.0)
        y = np.append(degrees, degrees[0]).astype(np.float64)
        out.append(np.radians(scale * CubicSpline(x, y, bc_type="periodic")(phase)))
    hip, knee, ankle = out
    pitch = knee - hip - ankle
    sharp = 1.0 / np.radians(4.0)
    heel_up = np.logaddexp(0.0, sharp * pitch) / sharp
    window = _smoothstep5((phase - 0.30) / 0.08)[0] * (1 - _smoothstep5((phase - 0.60) / 0.1)[0])
    return hip, knee, ankle, window * heel_up


def _smoothstep5(u):
    """C2 ramp 0 → 1 on [0, 1] (zero first and second derivatives at both ends) and its slope."""
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10 - 15 * u + 6 * u**2), 30 * u**2 * (1 - u) ** 2


def _joint_rotations(figure: Figure, phase, scale):
    """Rest-aligned joint rotations ``A`` (N, S, 3, 3) of the gait, heading excluded.

    ``A_s`` rotates segment s relative to its parent, in world axes of the rest pose:
    ``W_s = W_parent @ R_parent.T @ A_s @ R_s``, so the local rotation is ``R_s.T @ A_s @ R_s``.
    """
    n = len(phase)
    a = np.broadcast_to(np.eye(3), (n, len(figure), 3, 3)).copy()
    idx = figure.index
    two_pi_phase = 2 * np.pi * phase
    pelvis_rot = np.radians(-5.0 * scale) * np.cos(two_pi_phase)  # left hip forward at its strike
    pelvis_list = np.radians(4.0 * scale) * np.sin(2 * two_pi_phase)  # swing side drops
    pelvis_tilt = np.radians(2.0 + 1.0 * scale * np.cos(2 * two_pi_phase))
    pelvis = _rot("z", pelvis_rot) @ _rot("y", -pelvis_list) @ _rot("x", pelvis_tilt)
    a[:, idx("pelvis")] = pelvis
    # the legs are sagittal in the heading frame: the hips undo the pelvis's own rotation
    undo_pelvis = np.swapaxes(pelvis, -1, -2)
    for side, sign, offset in (("L", 1.0, 0.0), ("R", -1.0, 0.5)):
        hip, knee, ankle, toe = _leg_angles((phase + offset) % 1.0, scale)
        adduction = _rot("y", sign * np.radians(2.0))
        a[:, idx(f"thigh_{side}")] = undo_pelvis @ _rot("x", -hip) @ adduction
        a[:, idx(f"shin_{side}")] = _rot("x", knee)
        a[:, idx(f"foot_{side}")] = _rot("x", -ankle)
        toe_rest = figure.rest[idx(f"toe_{side}"), :3, :3]  # toe hinge: about the local X
        a[:, idx(f"toe_{side}")] = toe_rest @ _rot("x", toe) @ toe_rest.T
        # the arm swings with the opposite leg; the T-pose arm is lowered by 80° first
        opposite = np.cos(two_pi_phase + (np.pi if side == "L" else 0.0))
        flexion = np.radians(-6.0 + 16.0 * scale * opposite)
        elbow = np.radians(20.0 + 12.0 * scale * (0.5 + 0.5 * opposite))
        a[:, idx(f"upper_arm_{side}")] = _rot("x", -flexion) @ _rot("y", sign * np.radians(80.0))
        a[:, idx(f"forearm_{side}")] = _rot("z", -sign * elbow)
        wrist = np.radians(-10.0 + 4.0 * scale * opposite)  # hinge about the hand's local Z
        hand = figure.rest[idx(f"hand_{side}"), :3, :3]
        a[:, idx(f"hand_{side}")] = hand @ _rot("z", wrist) @ hand.T
    # trunk counter-rotation, split equally over the three spine segments; level head
    spine = (
        _rot("z", -1.6 * pelvis_rot / 3)
        @ _rot("y", pelvis_list / 3)
        @ _rot("x", (np.radians(3.0) - pelvis_tilt) / 3)
    )
    for name in ("spine1", "spine2", "spine3"):
        a[:, idx(name)] = spine
    neck = _rot("z", 0.3 * pelvis_rot) @ _rot(
        "x", np.radians(-1.0 + 1.0 * np.cos(2 * two_pi_phase))
    )
    a[:, idx("neck")] = neck
    a[:, idx("head")] = neck
    return a


def _local(figure: Figure, aligned):
    rest = figure.rest[:, :3, :3]
    return np.swapaxes(rest, -1, -2) @ aligned @ rest


def walk(
    figure: Figure,
    *,
    frames: int,
    rate: float = 100.0,
    seed: int = 0,
    cadence: float = 108.0,
    turn: float = 90.0,
    turn_start: float = 0.4,
    turn_end: float = 0.8,
    heading: float = 0.0,
    center: bool = True,
) -> Motion:
    """A procedural walk with a turn: deterministic, smooth (C2) and with the feet planted.

    Joint angles follow typical normal gait (see :data:`_GAIT_KEYS`, :func:`_leg_angles`):
    thigh +25° to -14° from the vertical, knee 4–62° with the swing peak, ankle dorsi- and
    plantar flexion, toes kept flat while the heel rises, pelvis rotation (±5°), list (±4°)
    and tilt, trunk counter-rotation, arm swing (±16°) opposite the legs with elbow flexion
    (20–32°), and a level head. The walk starts in mid-stride at about 1.2 m/s.

    Progression is not imposed. The figure is posed in a heading frame; its height is set so
    that a soft minimum (τ = 2 mm) of the sole contact points (heels, balls, toe tips) is the
    floor, and its horizontal velocity is minus the contacts' velocities weighted by a
    softmax of their heights (τ = 3 mm), which holds the supporting contact still. Both are
    smoothed by a 20 ms Gaussian (soft landings), so contacts may dip up to ~1 mm below the
    floor and the support creeps (straight walk: median 5 mm/s, 90th percentile 3 cm/s;
    more at heel strike and in the turn).
    The heading (+ = a left turn, about +Z) changes by ``turn`` degrees on a C2 quintic ramp
    between ``turn_start`` and ``turn_end`` (fractions of the take). Everything is computed
    on a grid of at least 400 Hz and sampled at ``rate``, so a take at twice the rate holds
    the same poses at the common times.

    Parameters
    ----------
    figure : Figure
        Must have the built-in figure's segment names.
    frames : int
    rate : float
        Frames per second.
    seed : int
        Picks the starting gait phase and a ±5 % amplitude scale.
    cadence : float
        Steps per minute (two steps per gait cycle).
    turn, heading : float
        Heading change and initial heading (degrees; 0 faces -Y).
    turn_start, turn_end : float
        Turn window as fractions of the take's duration, 0 <= start < end <= 1.
    center : bool
        Shift the path horizontally so the pelvis path's bounding box is centred on the origin.

    Returns
    -------
    Motion
        Local rotations follow the marker set's rules exactly: spine1–3 share one rest-aligned
        rotation, neck and head share one, clavicles stay at rest, and hands and toes rotate
        about one local axis (Z and X).
    """
    _check_frames_rate(frames, rate)
    if not (0.0 <= turn_start < turn_end <= 1.0):
        raise InputError(
            f"need 0 <= turn_start < turn_end <= 1 (fractions of the take); got "
            f"{turn_start}, {turn_end}"
        )
    if not (20.0 <= cadence <= 200.0):
        raise InputError(f"cadence is in steps per minute, 20–200; got {cadence}")
    rng = np.random.default_rng(seed)
    phase0, scale = rng.uniform(0.0, 1.0), 1.0 + 0.05 * rng.uniform(-1.0, 1.0)
    sub = max(1, int(np.ceil(400.0 / rate)))
    t = np.arange((frames - 1) * sub + 1) / (rate * sub)
    duration = max(t[-1], 1.0 / rate)
    phase = (phase0 + t * cadence / 120.0) % 1.0

    aligned = _joint_rotations(figure, phase, scale)
    local = _local(figure, aligned)
    root_rest = figure.rest[0, :3, 3]
    gait = forward_kinematics(figure, np.broadcast_to(root_rest, (len(t), 3)), local)
    contacts = contact_points(figure, gait)  # heading frame, pelvis head fixed at rest

    ramp, slope = _smoothstep5((t / duration - turn_start) / (turn_end - turn_start))
    psi = np.radians(heading + turn * ramp)
    dpsi = np.radians(turn) * slope / (duration * (turn_end - turn_start))
    heading_rot = _rot("z", psi)

    height = contacts[..., 2]
    low = height.min(axis=1, keepdims=True)
    softmin = low[:, 0] - _FLOOR_TAU * np.log(np.exp(-(height - low) / _FLOOR_TAU).sum(axis=1))
    weights = np.exp(-(height - low) / _SUPPORT_TAU)
    weights /= weights.sum(axis=1, keepdims=True)
    velocity = np.gradient(contacts, t, axis=0, edge_order=2) if len(t) > 2 else 0 * contacts
    velocity = velocity + dpsi[:, None, None] * np.cross([0.0, 0.0, 1.0], contacts)
    world_velocity = np.einsum("nij,nkj->nki", heading_rot, velocity)
    origin_velocity = -np.einsum("nk,nki->ni", weights, world_velocity)[:, :2]
    origin_velocity = gaussian_filter1d(
        origin_velocity, _SMOOTH * rate * sub, axis=0, mode="nearest"
    )
    origin = np.zeros((len(t), 3))
    if len(t) > 1:
        steps = 0.5 * (origin_velocity[1:] + origin_velocity[:-1]) * np.diff(t)[:, None]
        origin[1:, :2] = np.cumsum(steps, axis=0)
    origin[:, 2] = gaussian_filter1d(-softmin, _SMOOTH * rate * sub, mode="nearest")
    root = origin + heading_rot @ root_rest
    if center:
        root[:, :2] -= 0.5 * (root[:, :2].min(axis=0) + root[:, :2].max(axis=0))

    idx_root = 0
    aligned[:, idx_root] = heading_rot @ aligned[:, idx_root]
    local[:, idx_root] = _local(figure, aligned[:, idx_root:1])[:, 0]
    return _motion(figure, rate, root[::sub], local[::sub])
