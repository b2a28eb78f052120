"""``primas fig3``: the paper's fig. 3 (RMS centre error vs radius and A/D bits), simulated."""

from __future__ import annotations

import sys
import time

from ..errors import InputError

NAME = "fig3"
HELP = "simulate fig. 3: RMS centre error vs marker radius and A/D bits for every estimator"


def _floats(text):
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise InputError(f"expected comma-separated numbers; got {text!r}") from None


def add_arguments(parser) -> None:
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="folder for fig3.csv, fig3.md and fig3.png")
    parser.add_argument("--samples", type=int, default=200,
                        help="random sub-pixel positions per radius (default 200)")
    parser.add_argument("--methods", default=None,
                        help="comma-separated estimator names (default: all)")
    parser.add_argument("--radii", default=None,
                        help="comma-separated radii in px (default 1, 1.5, ..., 10)")
    parser.add_argument("--bits", default="1,2,4,8", help="A/D bit depths (default 1,2,4,8)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--comparator", choices=("analogue", "digital"), default="analogue",
                        help="what binary estimators see: the comparator on the analogue video "
                             "(default) or on the digitised image")
    parser.add_argument("--no-plot", action="store_true", help="skip fig3.png")


def run(args) -> int:
    from ..demo.fig3 import RADII, fig3_rows, write_fig3
    from ..detect.estimators.registry import ESTIMATORS

    methods = None
    if args.methods:
        methods = [m.strip() for m in args.methods.split(",") if m.strip()]
        unknown = [m for m in methods if m not in ESTIMATORS]
        if unknown:
            raise InputError(f"unknown method(s) {', '.join(unknown)}; choose from {', '.join(ESTIMATORS)}")
    radii = _floats(args.radii) if args.radii else RADII
    if not radii or min(radii) <= 0:
        raise InputError(f"radii must be positive; got {args.radii!r}")
    bits = [int(b) for b in _floats(args.bits)]
    if not bits or any(not 1 <= b <= 16 for b in bits):
        raise InputError(f"bits must be between 1 and 16; got {args.bits!r}")
    if args.samples < 1:
        raise InputError(f"--samples must be at least 1; got {args.samples}")
    start = time.perf_counter()

    def progress(rows):
        print(f"radius {rows[0]['radius']:g} px done ({time.perf_counter() - start:.1f} s)",
              file=sys.stderr)

    rows = fig3_rows(methods, radii=radii, bits=bits, samples=args.samples, seed=args.seed,
                     comparator=args.comparator, progress=progress)
    notes = (f"{args.samples} random positions per radius, seed {args.seed}, comparator "
             f"{args.comparator}; `primas fig3 --out {args.out} --samples {args.samples}` "
             f"took {time.perf_counter() - start:.0f} s.")
    paths = write_fig3(rows, args.out, plot=not args.no_plot, notes=notes)
    for p in paths.values():
        print(p)
    return 0
