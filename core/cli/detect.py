"""``primas detect IMAGE``: marker centres of one camera image as CSV on stdout.

Columns: ``x,y`` (pixels; x right, y down, centre of the top-left pixel at (0, 0)), then
``area`` (pixels above threshold), ``radius`` (``sqrt(area/π)``), ``border`` (0/1), then the
estimator's own quality figures (:func:`core.detect.detect_file`,
:meth:`core.detect.processor.MarkerImages.to_csv`). Notes on dropped blobs go to stderr.
"""

from __future__ import annotations

import sys

from ..errors import InputError

NAME = "detect"
HELP = "find the marker centres in an image and print them as CSV"


def add_arguments(parser) -> None:
    from ..detect.estimators.registry import ESTIMATORS
    from ..detect.selection import SELECTION_MODES

    parser.add_argument("image", metavar="IMAGE",
                        help="8/16-bit grey or colour image (PNG, TIFF, ... anything OpenCV reads)")
    parser.add_argument("--method", default="interpolated", choices=list(ESTIMATORS),
                        help="centre estimator (default interpolated)")
    parser.add_argument("--threshold", type=float, default=None, metavar="T",
                        help="comparator level in the image's raw counts (default: half the image's maximum)")
    parser.add_argument("--selection", default="neighbours", choices=list(SELECTION_MODES),
                        help="grey-value selection mode (default neighbours)")
    parser.add_argument("--min-area", type=int, default=1, metavar="A",
                        help="drop blobs with fewer pixels above threshold")
    parser.add_argument("--max-area", type=int, default=None, metavar="A",
                        help="drop blobs with more pixels above threshold")
    parser.add_argument("--min-circularity", type=float, default=None, metavar="C",
                        help="drop markers whose circularity (estimators that report it) is below C")
    parser.add_argument("--drop-border", action="store_true", help="drop blobs touching the image edge")
    parser.add_argument("--mask", default=None, metavar="MASK",
                        help="static-reflection mask (.npz or .png) of this camera")
    parser.add_argument("--bits", type=int, default=None,
                        help="signal bit depth of integer images (e.g. 12 for 12-bit data in 16-bit files)")
    parser.add_argument("--fit-budget", type=float, default=None, metavar="B",
                        help="model and bewri: the frame's budget of work per pixel (default the "
                             "estimator's; inf: no limit); the notes say when it ran out")


def run(args) -> int:
    from ..detect.processor import detect_file

    if args.min_area < 1:
        raise InputError(f"--min-area must be at least 1; got {args.min_area}")
    if args.max_area is not None and args.max_area < args.min_area:
        raise InputError(f"--max-area ({args.max_area}) is below --min-area ({args.min_area})")
    options = {}
    if args.fit_budget is not None:
        if args.method not in ("model", "bewri"):
            raise InputError(f"--fit-budget applies to --method model or bewri (the estimators "
                             f"that fit or search each blob); got --method {args.method}")
        options["fit_budget"] = args.fit_budget
    markers = detect_file(
        args.image, bits=args.bits, mask=args.mask, threshold=args.threshold,
        method=args.method, selection=args.selection, min_area=args.min_area,
        max_area=args.max_area, min_circularity=args.min_circularity,
        drop_border=args.drop_border, **options,
    )
    sys.stdout.write(markers.to_csv())
    for note in markers.notes:
        print(f"primas detect: {note}", file=sys.stderr)
    return 0
