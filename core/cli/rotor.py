"""``primas rotor INPUT --calibration CAL.toml --out DIR``: wind-turbine rotor motion.

INPUT is a rendered scene folder, a 2-D observations CSV or a C3D/TRC of 3-D markers; what
is done with it and the files written are :mod:`core.rotor.pipeline`'s.
"""

from __future__ import annotations

import sys

NAME = "rotor"
HELP = "wind-turbine rotor: axis, azimuth, flap, lead-lag and torsion per blade, spectra"


def add_arguments(parser) -> None:
    parser.add_argument("input", metavar="INPUT",
                        help="rendered scene folder, 2-D observations CSV, or C3D/TRC of 3-D markers")
    parser.add_argument("--calibration", metavar="CAL.toml", default=None,
                        help="camera calibration (required for 2-D input)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--rotor", metavar="SCENE.toml", default=None,
                        help="scene file with the rotor object (marker layout, rate); default: "
                             "the folder's scene.toml, else assets/scenes/rotor.toml")
    parser.add_argument("--rate", type=float, default=None,
                        help="frames per second (default: the C3D's, else the scene's)")
    parser.add_argument("--method", default="weighted",
                        help="centre estimator for rendered images (default weighted)")
    parser.add_argument("--orders", default="1,2,3,4", help="harmonics to mark (default 1,2,3,4)")
    parser.add_argument("--up", default="0,0,1", metavar="X,Y,Z",
                        help="the world's up direction, the azimuth's zero (default 0,0,1; give "
                             "it when the calibration's world is a camera's frame)")
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")


def run(args) -> int:
    from ..rotor.pipeline import parse_orders, rotor_analysis

    def log(text):
        print(text, file=sys.stderr)

    done = rotor_analysis(args.input, args.out, calibration=args.calibration, rotor=args.rotor,
                          rate=args.rate, method=args.method, orders=parse_orders(args.orders),
                          up=args.up, plots=not args.no_plots, log=log)
    print(f"{done.summary()}; wrote {done.paths['angles']} and {done.paths['report']}")
    for n in done.notes:
        print(f"note: {n}", file=sys.stderr)
    return 0
