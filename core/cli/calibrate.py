"""``primas calibrate METHOD OBS.csv ... --out CAL.toml``: compute a calibration file.

Methods (one function each in :data:`METHODS`; a new method is one more entry):

- ``dlt``: identified observations of a 3-D control object, ``--control CTRL.csv``
  (``marker,x,y,z`` in metres); ``--size W,H`` optional;
- ``plate``: a planar plate in ≥ 3 poses (``frame`` = pose); unidentified blobs with
  ``--grid 6x8 --spacing S`` (rows × columns, metres), or identified points with
  ``--object OBJ.csv`` (``marker,x,y,z``); ``--size W,H`` or ``--intrinsics CAL.toml``;
- ``ball``, ``stick``, ``link``, ``floor``: the volume methods of :mod:`._calibrate_volume`
  (single marker with a scale rod, wand, linking of camera subsets, L-frame floor).

Several OBS.csv files are merged (cameras matched by name). The quality figures are printed
and stored in the file's ``[metadata]``.
"""

from __future__ import annotations

import csv

import numpy as np

from ..errors import FileFormatError, InputError
from ..formats.calibration_toml import load_calibration, save_calibration
from ..formats.observations_csv import Observations2D, read_observations
from ._calibrate_volume import VOLUME_METHODS, add_volume_arguments

NAME = "calibrate"
HELP = ("compute a camera calibration (dlt, plate, ball, stick, link, floor) from observation "
        "CSV files")


def add_arguments(parser) -> None:
    parser.add_argument("method", choices=sorted(METHODS), help="calibration method")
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
    add_volume_arguments(parser)


def run(args) -> int:
    obs = merge_observations([read_observations(p) for p in args.observations])
    cs, rejected = METHODS[args.method](args, obs)
    from ..calibration.report import summary

    save_calibration(args.out, cs)
    print(summary(cs, rejected))
    print(f"wrote {args.out}")
    return 0


# --- shared helpers (issue 4's methods use them too) ----------------------------------------


def merge_observations(parts: list[Observations2D]) -> Observations2D:
    """One :class:`Observations2D` from several files; cameras matched by name."""
    if len(parts) == 1:
        return parts[0]
    names: list[str] = []
    for p in parts:
        names += [n for n in p.camera_names if n not in names]
    parts = [p.reorder_cameras(names) for p in parts]
    with_marker = [p.marker is not None for p in parts]
    if any(with_marker) and not all(with_marker):
        raise InputError("some observation files have a marker column and some do not; "
                         "give identified and unidentified observations separately")
    return Observations2D(
        frame=np.concatenate([p.frame for p in parts]),
        camera=np.concatenate([p.camera for p in parts]),
        xy=np.vstack([p.xy for p in parts]),
        marker=np.concatenate([p.marker for p in parts]) if all(with_marker) else None,
        camera_names=names,
    )


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--size must be W,H in pixels (e.g. 1280,1024); got {text!r}") from None
    if w <= 0 or h <= 0:
        raise InputError(f"--size must be positive; got {text!r}")
    return w, h


def read_control_points(path) -> tuple[list[str], np.ndarray]:
    """Marker names and coordinates ``(M, 3)`` from a ``marker,x,y,z`` CSV (metres)."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise FileFormatError(f"cannot read {path}: {exc.strerror}") from None
    if not rows:
        raise FileFormatError(f"{path} is empty; expected a header marker,x,y,z")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in ("marker", "x", "y", "z") if c not in header]
    if missing:
        raise FileFormatError(f"{path}: missing column(s) {', '.join(missing)}; expected "
                              f"marker,x,y,z; got {','.join(header)}")
    col = {c: header.index(c) for c in ("marker", "x", "y", "z")}
    names, xyz = [], []
    for line, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        try:
            names.append(row[col["marker"]].strip())
            xyz.append([float(row[col[c]]) for c in "xyz"])
        except (ValueError, IndexError):
            raise FileFormatError(f"{path} line {line}: expected a marker name and three "
                                  f"numbers; got {','.join(row)}") from None
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise FileFormatError(f"{path}: marker(s) {', '.join(dupes)} listed more than once")
    if not names:
        raise FileFormatError(f"{path} lists no points")
    return names, np.array(xyz, float)


def marker_indices(obs: Observations2D, names: list[str], what: str) -> np.ndarray:
    """Index into ``names`` of every observation's marker; errors name the unknown ones."""
    if obs.marker is None or np.any(obs.marker == ""):
        raise InputError(f"{what} needs identified observations: give a marker column "
                         "naming the point of every row")
    lookup = {n: i for i, n in enumerate(names)}
    unknown = sorted({m for m in obs.marker if m not in lookup})
    if unknown:
        raise InputError(f"the observations name markers that are not in the {what} file: "
                         f"{', '.join(unknown[:10])}; make the names match")
    return np.array([lookup[m] for m in obs.marker], np.int64)


def intrinsics_for(args, obs: Observations2D):
    """(observations in the calibration's camera order, the cameras) from ``--intrinsics``."""
    cal = load_calibration(args.intrinsics)
    known = [n for n in cal.names if n in obs.camera_names]
    missing = [n for n in obs.camera_names if n not in cal.names]
    if missing:
        raise InputError(f"camera(s) {', '.join(missing)} of the observations are not in "
                         f"{args.intrinsics} (its cameras: {', '.join(cal.names)}); rename them "
                         "so the names match")
    return obs.reorder_cameras(known), [cal[n] for n in known]


def _free(args, default):
    return tuple(g.strip() for g in args.free.split(",")) if args.free else default


def _named(cs, rejected, names):
    """The calibration and its rejected observations with marker names instead of indices."""
    if names is None:
        return cs, rejected
    rejected = [dict(r, marker=names[r["marker"]]) for r in rejected]
    listed = [dict(r, marker=names[r["marker"]]) for r in cs.metadata["rejected_observations"]]
    return cs.replace(rejected_observations=listed), rejected


def _finite(obs: Observations2D) -> Observations2D:
    return obs.select(np.all(np.isfinite(obs.xy), axis=1))


# --- methods ---------------------------------------------------------------------------------


def calibrate_dlt_cmd(args, obs):
    from ..calibration.dlt import DEFAULT_REFINE, calibrate_dlt

    if not args.control:
        raise InputError("dlt needs --control CTRL.csv (marker,x,y,z of the control points)")
    obs = _finite(obs)
    names, ctrl = read_control_points(args.control)
    marker = marker_indices(obs, names, "control")
    size = parse_size(args.size) if args.size else None
    cs, res = calibrate_dlt(obs.camera_names, (obs.camera, marker, obs.xy), ctrl, size=size,
                            modified=not args.classical, refine=_free(args, DEFAULT_REFINE),
                            loss=args.loss, f_scale=args.f_scale,
                            reject_k=args.reject_k or None)
    return _named(cs, res.rejected, names)


def calibrate_plate_cmd(args, obs):
    from ..calibration.grid import plate_coordinates
    from ..calibration.plate import DEFAULT_FREE, calibrate_plate

    obs = _finite(obs)
    intr, sizes = None, None
    if args.intrinsics:
        obs, intr = intrinsics_for(args, obs)
        sizes = [c.size for c in intr]
    elif args.size:
        sizes = [parse_size(args.size)] * len(obs.camera_names)
    else:
        raise InputError("plate needs the image size: give --size W,H or --intrinsics CAL.toml")
    free = DEFAULT_FREE if not (intr is not None and args.fix_intrinsics) else ("extrinsics",)
    free = _free(args, free)
    if args.object:
        names, local = read_control_points(args.object)
        marker, grid = marker_indices(obs, names, "object"), None
    elif args.grid:
        try:
            rows, cols = (int(v) for v in args.grid.lower().split("x"))
        except ValueError:
            raise InputError(f"--grid must be ROWSxCOLS (e.g. 6x8); got {args.grid!r}") from None
        if args.spacing is None:
            raise InputError("--grid needs --spacing S (distance between markers, metres)")
        local = plate_coordinates(rows, cols, args.spacing, offset=args.offset)
        marker, grid = None, (rows, cols, args.offset)
    else:
        raise InputError("plate needs --grid ROWSxCOLS --spacing S (unidentified blobs) or "
                         "--object OBJ.csv (identified points)")
    cs, pr = calibrate_plate(obs.camera_names, obs.frame, obs.camera, obs.xy, local,
                             marker=marker, grid=grid, sizes=sizes, intrinsics=intr, free=free,
                             loss=args.loss, f_scale=args.f_scale,
                             reject_k=args.reject_k or None)
    for s in pr.skipped:
        print(f"skipped: camera {s['camera']} pose {s['pose']}: {s['reason']}")
    return _named(cs, pr.bundle.rejected, names if args.object else None)


METHODS = {
    "dlt": calibrate_dlt_cmd,
    "plate": calibrate_plate_cmd,
    **VOLUME_METHODS,
}
"""Method name → ``function(args, observations) -> (CameraSet, rejected list)``."""
