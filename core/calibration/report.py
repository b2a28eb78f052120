"""Quality figures every calibration reports (stored in ``CameraSet.metadata``).

- ``reprojection_rms_px`` — per camera ``[rms_x, rms_y]`` of the inlier residuals (px);
- ``observations`` — per camera number of inlier observations;
- ``coverage`` — per camera the fraction of a 10 × 10 grid of image cells holding at least
  one observation;
- ``length_rms_mm``, ``length_bias_mm`` — RMS and mean of (measured − true) known lengths
  (mm), lengths measured between points triangulated with the calibration
  (:func:`core.reconstruct.triangulation.triangulate`);
- ``one_in`` — the paper's differential accuracy 1 : N,
  ``N = mean_c(h_c · d_c / f_y,c) / length_rms`` with ``d_c`` the distance of camera
  ``c`` to the volume centre (so the numerator is the vertical field of view at that
  distance, averaged over the cameras);
- ``method``, ``rejected`` (count), ``rejected_observations`` (camera, frame, marker,
  residual_px of the first :data:`MAX_LISTED`) and ``warnings``.

Per-camera figures are dicts keyed by camera name (TOML tables).
"""

from __future__ import annotations

import numpy as np

from ..camera.model import CameraSet
from ..reconstruct.triangulation import triangulate

MAX_LISTED = 1000  # rejected observations listed in the metadata (all are counted)

__all__ = [
    "reprojection_rms",
    "image_coverage",
    "length_errors",
    "rigid_length_errors",
    "one_in",
    "quality_metadata",
    "quality_warnings",
    "summary",
]


def reprojection_rms(residuals, camera, n_cameras: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-camera RMS ``(C, 2)`` (px, per axis) and counts ``(C,)`` of residuals ``(N, 2)``."""
    r = np.asarray(residuals, float)
    camera = np.asarray(camera, np.int64)
    counts = np.bincount(camera, minlength=n_cameras)
    ss = np.zeros((n_cameras, 2))
    np.add.at(ss, camera, r * r)
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt(ss / counts[:, None])
    return rms, counts


def image_coverage(xy, camera, sizes, *, cells: int = 10) -> np.ndarray:
    """Fraction ``(C,)`` of ``cells × cells`` image cells with ≥ 1 observation, per camera.

    ``xy (N, 2)`` raw pixels, ``camera (N,)`` index, ``sizes`` list of ``(w, h)``.
    """
    xy = np.asarray(xy, float)
    camera = np.asarray(camera, np.int64)
    wh = np.asarray(sizes, float)[camera]
    ij = np.clip(np.floor((xy + 0.5) / wh * cells), 0, cells - 1).astype(np.int64)
    key = camera * cells * cells + ij[:, 1] * cells + ij[:, 0]
    occupied = np.unique(key) // (cells * cells)
    return np.bincount(occupied, minlength=len(sizes)) / float(cells * cells)


def length_errors(X, pairs, lengths) -> np.ndarray:
    """Measured − true lengths ``(K,)`` (metres) of point pairs ``(K, 2)``; NaN pairs dropped."""
    X = np.asarray(X, float)
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    d = np.linalg.norm(X[pairs[:, 0]] - X[pairs[:, 1]], axis=1) - np.asarray(lengths, float)
    return d[np.isfinite(d)]


def rigid_length_errors(cameras, result, local, pose, n_poses: int):
    """Known-length errors of a rigid object re-measured with the calibration.

    Every marker of every pose seen by ≥ 2 cameras (inlier observations of ``result``)
    is triangulated; the errors are measured − true distances ``(K,)`` (metres) of all
    marker pairs within each pose, and the centre ``(3,)`` is the mean triangulated point
    (None when nothing could be triangulated).

    ``local (M, 3)`` are the object's marker coordinates, ``pose (N,)`` the pose index of
    each observation of ``result`` (whose ``marker`` labels index ``local``).
    """
    M = len(local)
    m = result.inlier
    pid = np.asarray(pose, np.int64) * M + np.asarray(result.marker, np.int64)
    X, _ = triangulate(result.cameras, result.camera[m], pid[m], result.xy[m], n_poses * M)
    i, j = np.triu_indices(M, 1)
    pairs = np.concatenate([np.column_stack([i, j]) + k * M for k in range(n_poses)])
    true_len = np.tile(np.linalg.norm(local[i] - local[j], axis=1), n_poses)
    err = length_errors(X, pairs, true_len)
    center = np.nanmean(X, axis=0) if np.any(np.isfinite(X)) else None
    return err, center


def one_in(cameras, center, length_rms_m: float) -> float:
    """Differential accuracy N of 1 : N (see the module docstring)."""
    c = np.asarray(center, float)
    fov = [cam.size[1] * np.linalg.norm(cam.center - c) / cam.K[1, 1] for cam in cameras]
    return float(np.mean(fov) / length_rms_m) if length_rms_m > 0 else float("inf")


def quality_metadata(cameras, result, *, method: str, length_err_m=None, center=None,
                     max_rms_px: float = 0.5, min_coverage: float = 0.3) -> dict:
    """The metadata entries of a calibration from its :class:`BundleResult`.

    ``length_err_m`` (K,) are measured − true known lengths (metres) and ``center`` (3,)
    the volume centre; both optional (no length figures without them).
    """
    names = [c.name for c in cameras]
    m = result.inlier
    rms, counts = reprojection_rms(result.residuals[m], result.camera[m], len(cameras))
    cov = image_coverage(result.xy[m], result.camera[m], [c.size for c in cameras])
    md = {
        "method": method,
        "reprojection_rms_px": {n: [float(a), float(b)] for n, (a, b) in zip(names, rms,
                                                                              strict=True)},
        "observations": {n: int(k) for n, k in zip(names, counts, strict=True)},
        "coverage": {n: float(v) for n, v in zip(names, cov, strict=True)},
        "rejected": len(result.rejected),
        "rejected_observations": [dict(r, frame=_plain(r["frame"]), marker=_plain(r["marker"]))
                                  for r in result.rejected[:MAX_LISTED]],
    }
    if length_err_m is not None and len(length_err_m):
        e = np.asarray(length_err_m, float)
        rms_m = float(np.sqrt(np.mean(e * e)))
        md["length_rms_mm"] = rms_m * 1e3
        md["length_bias_mm"] = float(np.mean(e)) * 1e3
        if center is not None:
            md["one_in"] = one_in(cameras, center, rms_m)
    md["warnings"] = quality_warnings(md, max_rms_px=max_rms_px, min_coverage=min_coverage)
    return md


def _plain(v):
    """A TOML-storable label (int, float or str)."""
    if isinstance(v, (int, float, str)):
        return v
    return v.item() if hasattr(v, "item") else str(v)


def quality_warnings(md: dict, *, max_rms_px: float = 0.5, min_coverage: float = 0.3) -> list:
    """Warnings for cameras with poor coverage or high residuals, from metadata ``md``."""
    out = []
    for name, (rx, ry) in md.get("reprojection_rms_px", {}).items():
        if max(rx, ry) > max_rms_px:
            out.append(f"camera {name}: reprojection RMS {max(rx, ry):.3f} px exceeds "
                       f"{max_rms_px} px; check its marker centres, focus and lens settings")
    for name, cov in md.get("coverage", {}).items():
        if cov < min_coverage:
            out.append(f"camera {name}: observations cover only {cov:.0%} of its image; "
                       "record the target nearer the image borders and corners of this camera")
    return out


def summary(camera_set: CameraSet, rejected=()) -> str:
    """A printable table of the quality figures in ``camera_set.metadata``."""
    md = camera_set.metadata
    lines = [f"calibration method: {md.get('method', '?')}",
             f"{'camera':<12} {'rms x px':>9} {'rms y px':>9} {'obs':>7} {'coverage':>9}"]
    for name in camera_set.names:
        rx, ry = md.get("reprojection_rms_px", {}).get(name, (float("nan"),) * 2)
        lines.append(f"{name:<12} {rx:9.4f} {ry:9.4f} {md.get('observations', {}).get(name, 0):7d}"
                     f" {md.get('coverage', {}).get(name, 0.0):9.0%}")
    if "length_rms_mm" in md:
        lines.append(f"length error: RMS {md['length_rms_mm']:.4f} mm, bias "
                     f"{md['length_bias_mm']:+.4f} mm"
                     + (f", differential accuracy 1 : {md['one_in']:,.0f}" if "one_in" in md else ""))
    lines.append(f"rejected observations: {md.get('rejected', 0)}")
    for r in list(rejected)[:20]:
        lines.append(f"  camera {r['camera']} frame {r['frame']} marker {r['marker']}: "
                     f"{r['residual_px']:.2f} px")
    if len(rejected) > 20:
        lines.append(f"  … and {len(rejected) - 20} more")
    for w in md.get("warnings", []):
        lines.append(f"warning: {w}")
    return "\n".join(lines)
