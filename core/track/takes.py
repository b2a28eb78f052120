"""Points per frame to a take: tracking, labelling, and the labelled take.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..take import Take
from .labelling import label_tracks
from .tracking import track


def labelled_take(tracks, labels, markerset, *, keep_unlabelled: bool = True,
                  min_frames: int = 1, metadata=None) -> Take:
    """The :class:`~core.take.Take` of labelled tracks.

    Parameters
    ----------
    tracks : core.track.tracking.Tracks
    labels : (F, L) int
        From :func:`label_tracks`.
    markerset : MarkerSet or None
        Its markers are the take's first columns, in file order (NaN where never seen).
        None: every track is a ``track_N`` column (``labels`` all -1).
    keep_unlabelled : bool
        Add a column ``track_N`` (N the tracker's id) for every track with at least
        ``min_frames`` unlabelled frames, holding those frames.
    metadata : dict, optional
        Merged into the take's metadata.

    Returns
    -------
    Take
        ``residual``, ``cameras`` and ``camera_mask`` from the tracks;
        ``metadata["processing"]["labelling"]`` counts the labelled and unlabelled samples.
    """
    labels = np.asarray(labels, np.int64)
    valid = tracks.valid()
    if labels.shape != valid.shape:
        raise InputError(f"labels must be (F, L) = {valid.shape} like the tracks' lanes; got "
                         f"{labels.shape}")
    n_frames, n = valid.shape[0], 0 if markerset is None else len(markerset)
    f_idx, l_idx = np.nonzero(valid & (labels >= 0))
    column = labels[f_idx, l_idx]
    loose_f, loose_l = np.nonzero(valid & (labels < 0))
    extra = np.zeros(0, np.int64)
    if keep_unlabelled and len(loose_f):
        tid = tracks.track[loose_f, loose_l]
        ids, counts = np.unique(tid, return_counts=True)
        extra = ids[counts >= max(min_frames, 1)]
        where = np.searchsorted(extra, tid)
        keep = (where < len(extra)) & (extra[np.minimum(where, len(extra) - 1)] == tid) \
            if len(extra) else np.zeros(len(tid), bool)
        f_idx = np.concatenate([f_idx, loose_f[keep]])
        l_idx = np.concatenate([l_idx, loose_l[keep]])
        column = np.concatenate([column, n + where[keep]])
    k = n + len(extra)
    xyz = np.full((n_frames, k, 3), np.nan)
    residual = np.full((n_frames, k), np.nan)
    cameras = np.zeros((n_frames, k), np.int64)
    mask = None if tracks.camera_mask is None else np.zeros((n_frames, k), np.uint8)
    pairs = [(xyz, tracks.xyz), (residual, tracks.residual), (cameras, tracks.cameras)]
    if mask is not None:
        pairs.append((mask, tracks.camera_mask))
    for arr, src in pairs:
        arr[f_idx, column] = src[f_idx, l_idx]
    names = ([] if markerset is None else list(markerset.names)) + [f"track_{t}" for t in extra]
    meta = dict(metadata or {})
    processing = dict(meta.get("processing", {}))
    processing["labelling"] = {
        "markerset": None if markerset is None else markerset.name,
        "labelled_samples": int((valid & (labels >= 0)).sum()),
        "unlabelled_samples": int(len(loose_f)),
        "unlabelled_tracks": len(extra),
    }
    meta["processing"] = processing
    return Take(xyz=xyz, labels=names, rate=tracks.rate, residual=residual, cameras=cameras,
                camera_mask=mask, metadata=meta)


def take_from_points(frames, residual=None, cameras=None, *, rate: float, markerset=None,
                     figure=None, tracking=None, labelling=None) -> Take:
    """Tracked and labelled trajectories from per-frame 3-D points: the offline pipeline.

    Parameters
    ----------
    frames : sequence of (N_f, 3) array_like
        Each frame's points (metres), e.g. ``[p.xyz for p in points3d]``.
    residual, cameras : sequence, optional
        Per frame ``(N_f,)`` residuals (px) and ``(N_f,)`` camera counts or ``(N_f, C)``
        bool camera arrays (see :func:`core.track.tracking.track`).
    rate : float
        Frames per second.
    markerset : MarkerSet, optional
        Without one, every track becomes a ``track_N`` column.
    figure : core.rig.figure.Figure, optional
        For hinge markers and joint checks (see :class:`Labeller`).
    tracking, labelling : dict, optional
        Options of :class:`core.track.tracking.Tracker` and :class:`Labeller`.

    Returns
    -------
    Take
        ``metadata["processing"]`` has ``tracking`` (the options, track and lane counts)
        and ``labelling`` (see :func:`labelled_take`).
    """
    tracking, labelling = dict(tracking or {}), dict(labelling or {})
    tracks = track(frames, residual, cameras, rate=rate, **tracking)
    if markerset is None:
        labels = np.full(tracks.valid().shape, -1, np.int64)
    else:
        labels = label_tracks(tracks, markerset, figure, **labelling)
    meta = {"processing": {"tracking": {"options": tracking, "tracks": len(tracks),
                                        "lanes": tracks.n_lanes}}}
    take = labelled_take(tracks, labels, markerset, metadata=meta)
    if markerset is not None:
        take.metadata["processing"]["labelling"]["options"] = labelling
        take.metadata["processing"]["labelling"]["figure"] = (None if figure is None
                                                              else figure.name)
    return take
