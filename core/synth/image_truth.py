"""The 2-D ground truth of a rendered scene: where each marker's image is, and whether it is whole.

For every camera and frame, each marker in front of the camera whose image centre
(:func:`core.synth.sphere_image.sphere_image_centers`: the centre of the sphere's perspective
image, distorted) falls inside the image gets a row with its semi-axes in pixels
(:func:`core.synth.sphere_image.sphere_image_axes`), the fraction of it hidden by occluders or
other markers (:func:`core.synth.sphere_visibility.hidden_fraction`) and whether another
image comes within ``gap`` px of it (``crowded``). ``primas render`` writes the rows to
``DIR/image_truth.csv``::

    frame,camera,marker,x,y,radius_px,minor_px,hidden,crowded

:func:`rendered_centre_errors` compares ``detect_markers`` with the rows of whole,
uncrowded, fully framed images.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import FileFormatError
from ..formats.files import read_text
from .sphere_image import isolated_images, sphere_image_axes, sphere_image_centers
from .sphere_visibility import hidden_fraction, occluder_geometry

__all__ = ["image_truth", "write_image_truth", "read_image_truth", "rendered_centre_errors"]

COLUMNS = ("frame", "camera", "marker", "x", "y", "radius_px", "minor_px", "hidden", "crowded")


def _frame_occluders(motions, frame):
    """Markers (names, centres, radii) and occluder geometry of everything shown at ``frame``."""
    names, X, r, spheres, radii, boxes = [], [], [], [np.zeros((0, 3))], [np.zeros(0)], []
    for obj, motion in motions:
        if frame not in obj.frame_range:
            continue
        i = frame - obj.start
        names += motion.names
        X.append(motion.markers[i])
        r.append(np.full(len(motion.names), motion.radius))
        c, rr, bb = occluder_geometry(motion.parts, i)
        spheres.append(c)
        radii.append(rr)
        boxes += bb
    if not names:
        return [], np.zeros((0, 3)), np.zeros(0), None
    geometry = (np.concatenate(spheres), np.concatenate(radii), boxes)
    return names, np.concatenate(X), np.concatenate(r), geometry


def image_truth(motions, cameras, frames, *, gap: float = 3.0) -> dict:
    """Rows of the 2-D truth (module docstring) as arrays.

    Parameters
    ----------
    motions : list of (SceneObject, ObjectMotion)
        :func:`core.synth.scene.scene_markers`.
    cameras : CameraSet
    frames : iterable of int
    gap : float
        Pixels between two images' outlines below which both count as crowded.

    Returns
    -------
    dict
        ``frame (N,) int``, ``camera (N,) str``, ``marker (N,) str``, ``xy (N, 2)``,
        ``radius_px (N,)`` (major semi-axis), ``minor_px (N,)``, ``hidden (N,)`` (0–1),
        ``crowded (N,) bool``.
    """
    rows = {k: [] for k in ("frame", "camera", "marker", "xy", "radius_px", "minor_px",
                            "hidden", "crowded")}
    for frame in frames:
        names, X, r, geometry = _frame_occluders(motions, frame)
        if not names:
            continue
        for cam in cameras:
            xy = sphere_image_centers(cam, X, r)
            axes = sphere_image_axes(cam, X, r)
            shown = np.all(np.isfinite(xy), axis=1) & cam.in_image(np.nan_to_num(xy, nan=-1e9))
            if not shown.any():
                continue
            alone = isolated_images(np.where(shown[:, None], xy, np.nan), axes[:, 0], gap=gap)
            idx = np.flatnonzero(shown)
            hidden = hidden_fraction(cam.center, X, r, geometry)[idx]
            rows["frame"].append(np.full(len(idx), frame))
            rows["camera"].append(np.full(len(idx), cam.name, dtype=object))
            rows["marker"].append(np.array(names, dtype=object)[idx])
            rows["xy"].append(xy[idx])
            rows["radius_px"].append(axes[idx, 0])
            rows["minor_px"].append(axes[idx, 1])
            rows["hidden"].append(hidden)
            rows["crowded"].append(~alone[idx])
    empty = {"frame": np.zeros(0, int), "camera": np.zeros(0, object),
             "marker": np.zeros(0, object), "xy": np.zeros((0, 2)), "radius_px": np.zeros(0),
             "minor_px": np.zeros(0), "hidden": np.zeros(0), "crowded": np.zeros(0, bool)}
    return {k: (np.concatenate(v) if v else empty[k]) for k, v in rows.items()}


def write_image_truth(path, truth: dict) -> None:
    """``image_truth.csv`` from :func:`image_truth` (atomically)."""
    from ..formats.files import atomic_write

    with atomic_write(path, newline="") as f:
        f.write(",".join(COLUMNS) + "\n")
        for i in range(len(truth["frame"])):
            x, y = truth["xy"][i]
            f.write(f"{truth['frame'][i]},{truth['camera'][i]},{truth['marker'][i]},"
                    f"{x:.6f},{y:.6f},{truth['radius_px'][i]:.4f},{truth['minor_px'][i]:.4f},"
                    f"{truth['hidden'][i]:.3f},{int(truth['crowded'][i])}\n")


def read_image_truth(path) -> dict:
    """:func:`image_truth`'s arrays from ``image_truth.csv``.

    Raises
    ------
    InputError
        The file does not exist or cannot be read (see :mod:`core.formats.files`).
    FileFormatError
        The header is not :data:`COLUMNS` or a row is malformed (the message gives the line).
    """
    path = Path(path)
    lines = read_text(path, "image truth file").split("\n")
    header = lines[0].strip()
    if header != ",".join(COLUMNS):
        raise FileFormatError(f"{path}, line 1: expected the header {','.join(COLUMNS)}; got "
                              f"{header!r}")
    numbered = [(n, line.split(",")) for n, line in enumerate(lines[1:], start=2)
                if line.strip()]
    parts = [p for _, p in numbered]
    try:
        cols = list(zip(*parts, strict=True)) if parts else [()] * len(COLUMNS)
        num = {c: np.array(v, dtype=float) for c, v in zip(COLUMNS, cols, strict=True)
               if c not in ("camera", "marker")}
    except ValueError as exc:
        raise FileFormatError(f"{path}, line {_bad_line(numbered)}: malformed row ({exc}); "
                              f"expected {','.join(COLUMNS)}") from None
    return {"frame": num["frame"].astype(int), "camera": np.array(cols[1], dtype=object),
            "marker": np.array(cols[2], dtype=object),
            "xy": np.column_stack([num["x"], num["y"]]).reshape(-1, 2),
            "radius_px": num["radius_px"], "minor_px": num["minor_px"],
            "hidden": num["hidden"], "crowded": num["crowded"].astype(bool)}


def _bad_line(numbered) -> int:
    """The first line of ``[(line, fields)]`` that is not a row of :data:`COLUMNS`."""
    numeric = [i for i, c in enumerate(COLUMNS) if c not in ("camera", "marker")]
    for n, fields in numbered:
        if len(fields) != len(COLUMNS):
            return n
        try:
            [float(fields[i]) for i in numeric]
        except ValueError:
            return n
    return numbered[0][0] if numbered else 2


def rendered_centre_errors(out_dir, *, method: str = "weighted", min_radius_px: float = 0.0,
                           cameras=None):
    """Detected minus true centres of the whole, uncrowded sphere images of a rendered
    directory (``image_truth.csv`` rows with ``hidden == 0``, not ``crowded``, at least
    ``radius_px + 3`` px inside the image and a minor semi-axis ≥ ``min_radius_px``),
    each matched to the nearest centre ``detect_markers`` finds within 1 px.

    Returns
    -------
    errors : (K, 2) float64
        Detected − true, pixels.
    missed : int
        Such images with no detected centre within 1 px.
    """
    from ..demo.fig3 import match_centres
    from ..detect.image import read_image
    from ..detect.processor import detect_markers
    from ..formats.calibration_toml import load_calibration

    out = Path(out_dir)
    truth = read_image_truth(out / "image_truth.csv")
    errors, missed = [np.zeros((0, 2))], 0
    for cam in load_calibration(out / "calibration.toml"):
        if cameras is not None and cam.name not in cameras:
            continue
        mine = truth["camera"] == cam.name
        for frame in np.unique(truth["frame"][mine]):
            path = out / cam.name / f"{frame:06d}.png"
            if not path.exists():
                continue
            rows = mine & (truth["frame"] == frame)
            ok = rows & (truth["hidden"] == 0) & ~truth["crowded"]
            ok &= truth["minor_px"] >= min_radius_px
            ok &= _framed(truth, cam)
            if not ok.any():
                continue
            found = detect_markers(read_image(path, what="rendered image"), method=method)
            idx = match_centres(found.xy, truth["xy"][ok], max_distance=1.0)
            missed += int(np.sum(idx < 0))
            errors.append(found.xy[idx[idx >= 0]] - truth["xy"][ok][idx >= 0])
    return np.concatenate(errors), missed


def _framed(truth, cam, gap: float = 3.0):
    w, h = cam.size
    m = truth["radius_px"] + gap
    x, y = truth["xy"][:, 0], truth["xy"][:, 1]
    return (x >= m - 0.5) & (x <= w - 0.5 - m) & (y >= m - 0.5) & (y <= h - 0.5 - m)
