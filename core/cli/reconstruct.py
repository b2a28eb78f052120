"""``primas reconstruct OBS.csv --calibration CAL.toml --out FILE``: 2-D centres to 3-D markers.

Each frame's unidentified raw-pixel centres (``frame,camera,x,y``) are matched across the
cameras and intersected (:func:`core.reconstruct.reconstruct_frame`, the function the live
host runs too), then tracked over time and, with a marker set, labelled; optionally gaps are
filled and a zero-lag low-pass applied. The take is written as C3D, TRC or CSV by the file's
extension. The work is :func:`core.session.takes.reconstruct_recording`'s.
"""

from __future__ import annotations

import sys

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


def run(args) -> int:
    from ..formats.markers3d import SUPPORTED
    from ..session.takes import reconstruct_recording

    if not any(str(args.out).lower().endswith(ext) for ext in SUPPORTED):
        raise InputError(f"--out must end in one of {', '.join(SUPPORTED)}; got {args.out}")
    if args.rate <= 0:
        raise InputError(f"--rate must be positive; got {args.rate}")
    done = reconstruct_recording(args.observations, args.calibration, args.out, rate=args.rate,
                                 markerset=args.markerset, fill_gaps=args.fill_gaps,
                                 lowpass=args.lowpass, matcher=args.matcher,
                                 gate_px=args.gate_px, min_rays=args.min_rays)
    print(f"primas reconstruct: {done.summary()}; wrote {args.out}", file=sys.stderr)
    return 0
