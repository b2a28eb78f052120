"""The volume methods of ``primas calibrate``: ``ball``, ``stick``, ``link`` and ``floor``.

Not a subcommand of its own (the leading underscore keeps it out of the discovery);
:mod:`core.cli.calibrate` lists these functions in its ``METHODS`` and calls
:func:`add_volume_arguments` for their options:

- ``ball OBS.csv --intrinsics CAL.toml [--initial CAL.toml] [--rod ROD.csv --rod-length L]``:
  one marker waved through the volume (unidentified blobs); a rod with two markers
  ``L`` metres apart sets the scale;
- ``stick OBS.csv --distances D1,D2,… (--intrinsics CAL.toml | --focal F --size W,H)
  [--initial CAL.toml]``: a wand with markers at the given gaps (metres; default the
  0.2, 0.3 m wand), internal parameters known or adjusted from the nominal focal length
  (``--free`` chooses the groups; default focal, principal point, k1, k2, tangential);
- ``link OBS.csv --parts A.toml,B.toml --object OBJ.csv [--link-world first|object]``:
  calibrations of camera subsets joined through a known marker set seen by all cameras;
- ``floor LFRAME.csv --calibration CAL.toml [--lframe OBJ.csv]``: world axes and origin
  from an L-frame (default: arms 0.4 m and 0.3 m, a third marker at 0.15 m).
"""

from __future__ import annotations

import numpy as np

from ..errors import CalibrationError, InputError
from ..formats.calibration_toml import load_calibration
from ..formats.observations_csv import read_observations

__all__ = ["add_volume_arguments", "calibrate_ball_cmd", "calibrate_stick_cmd",
           "calibrate_link_cmd", "calibrate_floor_cmd", "VOLUME_METHODS"]


def add_volume_arguments(parser) -> None:
    """The options of ``ball``, ``stick``, ``link`` and ``floor``."""
    parser.add_argument("--initial", metavar="CAL.toml",
                        help="ball, stick: initial external parameters from this file")
    parser.add_argument("--rod", metavar="ROD.csv",
                        help="ball: recording of a rod with two markers (unidentified)")
    parser.add_argument("--rod-length", type=float, metavar="L",
                        help="ball: distance between the rod's markers (metres)")
    parser.add_argument("--distances", metavar="D1,D2",
                        help="stick: distances between consecutive markers along the rod "
                             "(metres; default 0.2,0.3)")
    parser.add_argument("--focal", type=float, metavar="F",
                        help="stick: nominal focal length (px) when the internal parameters "
                             "are adjusted (needs --size)")
    parser.add_argument("--min-frames", type=int, default=30,
                        help="ball, stick: frames every camera must see (default 30)")
    parser.add_argument("--calibration", metavar="CAL.toml",
                        help="floor: the calibration to re-express in the L-frame's axes")
    parser.add_argument("--lframe", metavar="OBJ.csv",
                        help="floor: L-frame markers marker,x,y,z (metres; default arms of "
                             "0.4 and 0.3 m, third marker at 0.15 m)")
    parser.add_argument("--parts", metavar="A.toml,B.toml",
                        help="link: calibrations of camera subsets to join")
    parser.add_argument("--link-world", default="first", choices=["first", "object"],
                        help="link: world of the result (the first part's, or the known "
                             "marker set's; default first)")


def _cameras_for(args, obs, what):
    """(observations in the --intrinsics order, cameras), every camera seeing something."""
    from .calibrate import intrinsics_for

    obs2, cams = intrinsics_for(args, obs)  # names of the observations must be known
    have = [c.name for c in cams]
    silent = [c.name for c in load_calibration(args.intrinsics) if c.name not in have]
    if silent:
        raise CalibrationError(
            f"camera {silent[0]} never saw {what} (no rows in the observations)"
            + (f"; nor did {', '.join(silent[1:])}" if len(silent) > 1 else "")
            + f"; wave {what} in front of {silent[0]}, or remove it from {args.intrinsics}")
    return obs2, cams


def _with_initial(args, cams):
    if not args.initial:
        return cams, False
    init = load_calibration(args.initial)
    missing = [c.name for c in cams if c.name not in init.names]
    if missing:
        raise InputError(f"camera(s) {', '.join(missing)} are not in {args.initial} (its "
                         f"cameras: {', '.join(init.names)}); make the names match")
    return [c.replace(R=init[c.name].R, t=init[c.name].t) for c in cams], True


def _finite(obs):
    return obs.select(np.all(np.isfinite(obs.xy), axis=1))


def calibrate_ball_cmd(args, obs):
    from ..calibration.ball import calibrate_ball

    if not args.intrinsics:
        raise InputError("ball needs --intrinsics CAL.toml: the internal parameters of every "
                         "camera (e.g. from `primas calibrate plate`)")
    if (args.rod is None) != (args.rod_length is None):
        raise InputError("give the rod recording and its length together: --rod ROD.csv "
                         "--rod-length L (metres)")
    obs, cams = _cameras_for(args, _finite(obs), "the marker")
    cams, initial = _with_initial(args, cams)
    rod = None
    if args.rod:
        r = _finite(read_observations(args.rod)).reorder_cameras(obs.camera_names)
        rod = (r.frame, r.camera, r.xy)
    cs, res = calibrate_ball(cams, obs.frame, obs.camera, obs.xy, initial=initial, rod=rod,
                             rod_length=args.rod_length, loss=args.loss, f_scale=args.f_scale,
                             reject_k=args.reject_k or None, min_frames=args.min_frames)
    print(f"world: {cs.metadata['reference']}; scale: {cs.metadata['scale']}")
    return cs, res.bundle.rejected


def _positions(text):
    if text is None:
        return np.array([0.0, 0.2, 0.5])
    try:
        gaps = [float(v) for v in text.split(",")]
    except ValueError:
        raise InputError(f"--distances must be metres separated by commas (e.g. 0.2,0.3); "
                         f"got {text!r}") from None
    if not gaps or min(gaps) <= 0:
        raise InputError(f"--distances must be positive (metres); got {text!r}")
    return np.concatenate([[0.0], np.cumsum(gaps)])


def calibrate_stick_cmd(args, obs):
    from ..calibration.stick import INTRINSIC_FREE, calibrate_stick
    from ..camera.model import Camera
    from .calibrate import parse_size

    obs = _finite(obs)
    free = INTRINSIC_FREE if not args.free else tuple(
        g.strip() for g in args.free.split(",") if g.strip() not in ("", "extrinsics"))
    if args.intrinsics:  # held, unless --free names internal groups to adjust from them
        obs, cams = _cameras_for(args, obs, "the wand")
        known = not (args.free and free)
    elif args.focal:
        if not args.size:
            raise InputError("stick with --focal needs the image size: --size W,H")
        w, h = parse_size(args.size)
        K = [[args.focal, 0.0, (w - 1) / 2], [0.0, args.focal, (h - 1) / 2], [0.0, 0.0, 1.0]]
        cams = [Camera(n, (w, h), K) for n in obs.camera_names]
        known = False
    else:
        raise InputError("stick needs the internal parameters (--intrinsics CAL.toml) or a "
                         "nominal focal length to adjust them from (--focal F --size W,H)")
    cams, initial = _with_initial(args, cams)
    cs, res = calibrate_stick(cams, obs.frame, obs.camera, obs.xy,
                              positions=_positions(args.distances), intrinsics=known,
                              free_intrinsics=free, initial=initial, loss=args.loss,
                              f_scale=args.f_scale,
                              reject_k=args.reject_k or None, min_frames=args.min_frames)
    for note in res.notes:
        print(f"note: {note}")
    print(f"world: {cs.metadata['reference']}")
    return cs, res.bundle.rejected


def _object(path, obs, what):
    """Marker names and coordinates of a marker,x,y,z file, and the observations' markers."""
    from .calibrate import marker_indices, read_control_points

    names, local = read_control_points(path)
    identified = obs.marker is not None and not np.any(obs.marker == "")
    marker = marker_indices(obs, names, what) if identified else None
    return names, local, marker


def calibrate_link_cmd(args, obs):
    from ..calibration.linking import link_calibrations

    if not args.parts or not args.object:
        raise InputError("link needs --parts A.toml,B.toml (the calibrations to join) and "
                         "--object OBJ.csv (marker,x,y,z of the known markers all cameras saw)")
    parts = [load_calibration(p.strip()) for p in args.parts.split(",")]
    obs = _finite(obs)
    _, local, marker = _object(args.object, obs, "--object")
    cs, res = link_calibrations(parts, obs.frame, obs.camera, obs.xy, obs.camera_names, local,
                                marker=marker, world=args.link_world)
    for k, (s, fit) in enumerate(zip(res.scales, res.fit_rms_mm, strict=True)):
        print(f"part {k + 1}: known markers measured {100 * (s - 1):+.4f} % of their size, "
              f"fit {fit:.3f} mm RMS")
    return cs, []


def calibrate_floor_cmd(args, obs):
    from ..calibration.floor import DEFAULT_LFRAME, calibrate_floor

    if not args.calibration:
        raise InputError("floor needs --calibration CAL.toml: the calibration to re-express "
                         "in the L-frame's axes")
    cal = load_calibration(args.calibration)
    obs = _finite(obs).reorder_cameras(cal.names)
    if args.lframe:
        names, local, marker = _object(args.lframe, obs, "--lframe")
    else:
        names, local = list(DEFAULT_LFRAME), np.array(list(DEFAULT_LFRAME.values()))
        known = obs.marker is not None and not np.any(obs.marker == "") and set(
            obs.marker) <= set(names)
        marker = np.array([names.index(m) for m in obs.marker]) if known else None
    cs, res = calibrate_floor(cal, obs.frame, obs.camera, obs.xy, local=local, marker=marker,
                              names=names)
    print(f"L-frame found in {res.frames} frames; its size measures {100 * (res.scale - 1):+.4f}"
          f" % of the nominal, shape fit {res.fit_rms_mm:.3f} mm RMS")
    return cs, []


VOLUME_METHODS = {
    "ball": calibrate_ball_cmd,
    "stick": calibrate_stick_cmd,
    "link": calibrate_link_cmd,
    "floor": calibrate_floor_cmd,
}
"""Method name → ``function(args, observations) -> (CameraSet, rejected list)``."""
