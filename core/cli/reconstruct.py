"""``primas reconstruct OBS.csv --calibration CAL.toml --out FILE``: 2-D centres to 3-D markers.

Each frame's unidentified raw-pixel centres (``frame,camera,x,y``) are matched across the
cameras and intersected (:func:`core.reconstruct.reconstruct_frame`, the function the live
host runs too), then tracked over time and, with a marker set, labelled
(:func:`core.track.labelling.take_from_points`); optionally gaps are filled and a zero-lag
low-pass applied. The take is written as C3D, TRC or CSV by the file's extension.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from ..errors import InputError

NAME = "reconstruct"
HELP = "match, reconstruct, track and label 2-D marker centres into 3-D trajectories"


def add_arguments(parser) -> None:
    parser.add_argument("observations", metavar="OBS.csv",
                        help="2-D centres: frame,camera,x,y (raw pixels, camera by name)")
    parser.add_argument("--calibration", required=True, metavar="CAL.toml")
    parser.add_argument("--out", required=True, metavar="FILE",
                        help="output take: .c3d (mm), .trc or .csv (metres)")
    parser.add_argument("--matcher", default="plane",
                        help="rays, epipolar, slope or plane (default)")
    parser.add_argument("--markerset", metavar="MS.toml",
                        help="marker set for labelling; 'builtin' for the built-in figure's")
    parser.add_argument("--rate", type=float, default=100.0, help="frame rate in Hz (100)")
    parser.add_argument("--gate-px", type=float, default=1.0,
                        help="reprojection gate for confirming rays, px (1.0)")
    parser.add_argument("--min-rays", type=int, default=2, help="minimum cameras per point (2)")
    parser.add_argument("--fill-gaps", type=int, default=0, metavar="N",
                        help="fill gaps up to N frames by spline (and longer ones rigidly "
                             "from the segment's markers when a marker set is given); 0: off")
    parser.add_argument("--lowpass", type=float, default=0.0, metavar="HZ",
                        help="zero-lag Butterworth low-pass cutoff in Hz; 0: off")


def _markerset(arg):
    from ..rig.figure import load_figure
    from ..rig.markerset import load_markerset

    if arg is None:
        return None, None
    if arg == "builtin":
        return load_markerset(), load_figure()
    return load_markerset(arg), None


def run(args) -> int:
    from ..formats.calibration_toml import load_calibration
    from ..formats.markers3d import SUPPORTED, write_markers
    from ..formats.observations_csv import read_observations
    from ..reconstruct.frame import reconstruct_frame
    from ..track.gaps import fill_gaps
    from ..track.smoothing import lowpass
    from ..track.takes import take_from_points

    if not any(str(args.out).lower().endswith(ext) for ext in SUPPORTED):
        raise InputError(f"--out must end in one of {', '.join(SUPPORTED)}; got {args.out}")
    if args.rate <= 0:
        raise InputError(f"--rate must be positive; got {args.rate}")
    cameras = load_calibration(args.calibration)
    obs = read_observations(args.observations)
    unknown = sorted(set(obs.camera_names) - set(cameras.names))
    if unknown:
        raise InputError(
            f"{args.observations} has camera(s) {', '.join(unknown)} that {args.calibration} "
            f"does not calibrate (it has {', '.join(cameras.names)}); use the calibration of "
            "this recording or rename the cameras")
    markerset, figure = _markerset(args.markerset)

    started = time.perf_counter()
    first, last = int(obs.frame.min()), int(obs.frame.max())
    n = last - first + 1
    xyz = [np.zeros((0, 3))] * n
    residual = [np.zeros(0)] * n
    used = [np.zeros((0, len(cameras)), bool)] * n
    for frame, points in obs.by_camera_frame(cameras.names):
        p = reconstruct_frame(cameras, points, matcher=args.matcher, gate_px=args.gate_px,
                              min_rays=args.min_rays)
        i = frame - first
        xyz[i], residual[i], used[i] = p.xyz, p.residual, p.cameras
    reconstructed = time.perf_counter()

    take = take_from_points(xyz, residual, used, rate=args.rate, markerset=markerset,
                            figure=figure)
    take = _with_first_frame(take, first)
    if args.fill_gaps:
        take = fill_gaps(take, markerset, figure=figure, max_spline_gap=args.fill_gaps,
                         rigid=markerset is not None)
    if args.lowpass:
        take = lowpass(take, args.lowpass)
    write_markers(args.out, take)
    done = time.perf_counter()

    points = sum(len(x) for x in xyz)
    valid = take.valid()
    res = take.residual[valid] if take.residual is not None else np.zeros(0)
    print(f"primas reconstruct: {n} frames, {points} 3-D points ({points / max(n, 1):.1f} per "
          f"frame), {take.n_markers} trajectories, {valid.mean():.1%} of samples present, "
          f"residual RMS {np.sqrt(np.mean(res**2)) if res.size else float('nan'):.3f} px; "
          f"matching {reconstructed - started:.1f} s "
          f"({n / max(reconstructed - started, 1e-9):.0f} frames/s), total {done - started:.1f} s;"
          f" wrote {args.out}", file=sys.stderr)
    return 0


def _with_first_frame(take, first):
    from dataclasses import replace

    return replace(take, first_frame=first)
