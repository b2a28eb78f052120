"""Linking calibrations of camera subsets through a small known set of markers (section 4.1).

Bilateral or 360° set-ups are often calibrated in parts (a plate seen from one side, a
wand waved in front of some cameras): each part has its own world frame and possibly its
own scale. A recording of a small, accurately known set of (spherical) markers seen by all
cameras joins them. Steps of :func:`link_calibrations`:

1. per part, the known markers are located in that part's world
   (:func:`.floor.locate_object`: identified observations are triangulated, unidentified
   blobs matched per frame and told apart by their distances);
2. the similarity ``X_k = s_k R_k x + t_k`` from the markers' known coordinates ``x`` into
   part ``k`` (:func:`.floor.similarity`), and the part's cameras re-expressed in the known
   set's frame with it, scale included (:func:`.floor.transform_cameras`) — so a part with
   an arbitrary scale (a ball calibration without rod) gets the known set's;
3. optionally (``world="first"``) everything re-expressed in the first part's world (the
   first part's cameras then keep their parameters);
4. the quality figures (:mod:`.report`) of the linking recording: the known markers
   triangulated with all cameras, each re-projected (reprojection RMS, coverage), and
   the distances between them (length RMS, bias, 1 : N); the scales ``s_k`` are reported
   and a part whose scale is off by more than ``max_scale_error`` is warned about.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera.model import CameraSet
from ..errors import InputError
from ..reconstruct.triangulation import triangulate
from .bundle import Bundle
from .floor import locate_object, similarity, transform_cameras
from .report import quality_metadata, rigid_length_errors

__all__ = ["LinkResult", "link_calibrations"]


@dataclass
class LinkResult:
    """Details of :func:`link_calibrations`.

    Attributes
    ----------
    scales : list of float
        ``s_k`` per part (known set measured in the part / nominal).
    fit_rms_mm : list of float
        RMS misfit of the known set's similarity per part (mm).
    frames : list of int
        Frames in which each part found the known set.
    """

    scales: list
    fit_rms_mm: list
    frames: list


def link_calibrations(parts, frame, camera, xy, camera_names, local, *, marker=None,
                      world: str = "object", max_scale_error: float = 1e-3,
                      gate_px: float = 1.0) -> tuple[CameraSet, LinkResult]:
    """Join calibrations of camera subsets into one :class:`CameraSet`.

    Parameters
    ----------
    parts : sequence of CameraSet
        Calibrations of disjoint camera subsets (names unique over all parts).
    frame, camera : (N,) int
        The linking recording: frame and camera (index into ``camera_names``) per blob.
    xy : (N, 2)
        Raw pixels.
    camera_names : list of str
        Names of the recording's cameras; every part's cameras must be among them.
    local : (M, 3)
        The known markers' coordinates (metres), at least 3 not on one line.
    marker : (N,) int, optional
        Identified markers (index into ``local``); otherwise matched by distances.
    world : {"object", "first"}
        The linked world: the known set's frame, or the first part's world.

    Returns
    -------
    CameraSet, LinkResult
        Cameras in the order of the parts.
    """
    if world not in ("object", "first"):
        raise InputError(f"world must be 'object' or 'first'; got {world!r}")
    parts = list(parts)
    if len(parts) < 2:
        raise InputError(f"linking needs at least two calibrations; got {len(parts)}")
    local = np.asarray(local, float)
    if local.ndim != 2 or local.shape[1] != 3 or len(local) < 3:
        raise InputError(f"the known marker set needs at least 3 markers (M, 3); got shape "
                         f"{local.shape}")
    names = [n for p in parts for n in p.names]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise InputError(f"camera(s) {', '.join(dupes)} appear in more than one calibration; "
                         "each camera must belong to one part only")
    missing = [n for n in names if n not in camera_names]
    if missing:
        raise InputError(f"camera(s) {', '.join(missing)} of the calibrations did not record "
                         f"the linking markers (recorded: {', '.join(camera_names)}); every "
                         "camera must see the known markers, or rename them so they match")
    frame = np.asarray(frame, np.int64)
    camera = np.asarray(camera, np.int64)
    xy = np.asarray(xy, float)
    marker = None if marker is None else np.asarray(marker, np.int64)
    linked, scales, fits, frames, sims = [], [], [], [], []
    warnings = []
    for k, part in enumerate(parts):
        to_part = -np.ones(len(camera_names), np.int64)
        to_part[[camera_names.index(n) for n in part.names]] = np.arange(len(part))
        sel = to_part[camera] >= 0
        X, _, n = locate_object(part, frame[sel], to_part[camera[sel]], xy[sel], local,
                                marker=None if marker is None else marker[sel],
                                gate_px=gate_px, what=f"the known marker set (part {k + 1}: "
                                f"{', '.join(part.names)})")
        s, R, t = similarity(local, X)
        fit = X - (s * local @ R.T + t)
        fits.append(float(np.sqrt(np.mean(np.sum(fit * fit, axis=1)))) * 1e3)
        scales.append(s)
        frames.append(n)
        sims.append((s, R, t))
        if abs(s - 1) > max_scale_error:
            warnings.append(f"part {k + 1} ({', '.join(part.names)}) measures the known markers "
                            f"{100 * (s - 1):+.3f} % against their nominal size; its scale was "
                            "corrected to theirs")
        linked += list(transform_cameras(part, R, t, scale=s))
    cs = CameraSet(tuple(linked))
    if world == "first":
        s0, R0, t0 = sims[0]
        cs = transform_cameras(cs, R0.T, -R0.T @ t0 / s0, scale=1.0 / s0)
    md = _quality(cs, frame, camera, xy, camera_names, local, marker, gate_px)
    md["warnings"] = warnings + md["warnings"]
    md.update(units="m", parts=[", ".join(p.names) for p in parts],
              part_methods=[str(p.metadata.get("method", "?")) for p in parts],
              part_scales=scales, part_fit_rms_mm=fits,
              reference="the known marker set" if world == "object" else
              f"the first calibration's world ({parts[0].metadata.get('reference', '?')})")
    return cs.replace(**md), LinkResult(scales, fits, frames)


def _quality(cs, frame, camera, xy, camera_names, local, marker, gate_px):
    """Quality figures of the linking recording through all linked cameras."""
    pos = np.array([cs.index(n) if n in cs.names else -1 for n in camera_names])
    keep = pos[camera] >= 0
    frame, cam, xy = frame[keep], pos[camera[keep]], xy[keep]
    M = len(local)
    frames = np.unique(frame)
    fi = np.searchsorted(frames, frame)
    if marker is None:
        marker = _identify_blobs(cs, frame, cam, xy, local, gate_px)
    else:
        marker = marker[keep]
    use = marker >= 0
    X, n = triangulate(list(cs), cam[use], fi[use] * M + marker[use], xy[use], len(frames) * M)
    ok = n >= 2
    seen = ok[fi[use] * M + marker[use]]
    b = Bundle(list(cs), free=())
    blk = b.add_points(np.where(ok[:, None], X, 0.0))
    pid = (fi[use] * M + marker[use])[seen]
    b.observe_points(blk, cam[use][seen], pid, xy[use][seen], frame=fi[use][seen],
                     marker=marker[use][seen])
    res = b.solve(reject_k=None)
    err, center = rigid_length_errors(res.cameras, res, local, np.asarray(res.frame, np.int64),
                                      len(frames))
    # a small known set covers little of the images by design: no coverage warnings
    return quality_metadata(res.cameras, res, method="linking", length_err_m=err, center=center,
                            min_coverage=0.0)


def _identify_blobs(cs, frame, cam, xy, local, gate_px):
    """Marker index of each blob (−1: not one of the known markers) from the linked cameras."""
    from ..reconstruct.frame import reconstruct_frame
    from .floor import identify_by_distances

    size = np.max(np.linalg.norm(local - local.mean(axis=0), axis=1))
    out = -np.ones(len(frame), np.int64)
    for f in np.unique(frame):
        rows = np.flatnonzero(frame == f)
        pts = [xy[rows[cam[rows] == ci]] for ci in range(len(cs))]
        p3 = reconstruct_frame(list(cs), pts, gate_px=gate_px)
        got = identify_by_distances(p3.xyz, local, tol=0.02 * size) if len(p3) else None
        if got is None:
            continue
        for m, row in enumerate(got[0]):
            for ci in range(len(cs)):
                j = p3.indices[row, ci]
                if j >= 0:
                    out[rows[cam[rows] == ci][j]] = m
    return out
