"""``primas calibrate METHOD OBS.csv ... --out CAL.toml``: compute a calibration file.

Methods (:mod:`core.calibration.api`, one keyword-only function each):

- ``dlt``: identified observations of a 3-D control object, ``--control CTRL.csv``
  (``marker,x,y,z`` in metres); ``--size W,H`` optional;
- ``plate``: a planar plate in ≥ 3 poses (``frame`` = pose); unidentified blobs with
  ``--grid 6x8 --spacing S`` (rows × columns, metres), or identified points with
  ``--object OBJ.csv`` (``marker,x,y,z``); ``--size W,H`` or ``--intrinsics CAL.toml``;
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

Several OBS.csv files are merged (cameras matched by name). The method's notes and the
quality figures are printed; the figures are stored in the file's ``[metadata]``.
"""

from __future__ import annotations

NAME = "calibrate"
HELP = ("compute a camera calibration (dlt, plate, ball, stick, link, floor) from observation "
        "CSV files")

METHOD_CHOICES = ("ball", "dlt", "floor", "link", "plate", "stick")
"""The methods the command offers (:data:`core.calibration.api.METHOD_NAMES`, sorted)."""

_OPTION = {"object_points": "object", "world": "link_world"}
"""Settings of the API whose option is named otherwise (setting → ``args`` attribute)."""


def add_arguments(parser) -> None:
    parser.add_argument("method", choices=METHOD_CHOICES, help="calibration method")
    parser.add_argument("observations", nargs="+", metavar="OBS.csv",
                        help="observations: frame,camera,x,y[,marker] (raw pixels)")
    parser.add_argument("--out", required=True, metavar="CAL.toml", help="calibration to write")
    parser.add_argument("--size", metavar="W,H", help="image size in pixels (all cameras)")
    parser.add_argument("--intrinsics", metavar="CAL.toml",
                        help="internal parameters (matrix, distortions, size) from this file")
    parser.add_argument("--control", metavar="CTRL.csv",
                        help="dlt: control points marker,x,y,z (metres)")
    parser.add_argument("--grid", metavar="ROWSxCOLS", help="plate: grid of unidentified blobs")
    parser.add_argument("--spacing", type=float, metavar="S", help="plate: grid spacing (metres)")
    parser.add_argument("--offset", type=float, default=0.3,
                        help="plate: offset of the orientation marker (last of the first row) "
                             "along its row, in spacings (default 0.3)")
    parser.add_argument("--object", metavar="OBJ.csv",
                        help="plate: plate coordinates marker,x,y,z of identified points")
    parser.add_argument("--fix-intrinsics", action="store_true",
                        help="plate: keep the --intrinsics fixed (external parameters only)")
    parser.add_argument("--free", metavar="G1,G2",
                        help="parameter groups to adjust (focal, aspect, principal_point, k1, "
                             "k2, k3, tangential, extrinsics); default per method")
    parser.add_argument("--classical", action="store_true",
                        help="dlt: the 11-parameter DLT instead of Hatze's modified DLT")
    parser.add_argument("--loss", default="soft_l1",
                        choices=["linear", "soft_l1", "huber", "cauchy"], help="robust loss")
    parser.add_argument("--f-scale", type=float, default=1.0, help="loss scale (px)")
    parser.add_argument("--reject-k", type=float, default=5.0,
                        help="reject residuals above k × robust sigma (0: no rejection)")
    _add_volume_arguments(parser)


def _add_volume_arguments(parser) -> None:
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


def settings(args) -> dict:
    """The keywords of :func:`core.calibration.api.calibrate_files` for ``args.method``:
    the method's settings from their options (text as typed; the API reads it)."""
    from ..calibration.api import settings_of

    return {key: getattr(args, _OPTION.get(key, key)) for key in settings_of(args.method)}


def run(args) -> int:
    from ..calibration.api import calibrate_files

    result = calibrate_files(args.method, args.observations, args.out, **settings(args))
    for note in result.notes:
        print(note)
    print(result.summary)  # core.calibration.report.summary
    print(f"wrote {args.out}")
    return 0
