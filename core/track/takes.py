"""Points per frame to a take: tracking, labelling, and the labelled take.

Every point reconstructed is written
------------------------------------
A take built here holds every finite point of every frame given to it, with its coordinates,
residual and camera count exactly as reconstructed: nothing is dropped, merged or moved.
:func:`core.track.tracking.track` puts every point on a track (the tentative ones that were
never confirmed included), and :func:`labelled_take` writes each track's samples either in
the column of the marker-set label the labeller gave them or, where it gave none, in a
column of their own track.

Unlabelled trajectories
-----------------------
The samples of a track that carry no label form an *unlabelled trajectory*, named as Vicon
names them: ``*1``, ``*2``, ``*3`` … numbered from 1 in the order of their first frame (then
of their lane), after the marker set's columns. A trajectory that cannot be linked to
another (a ghost, a marker seen for a frame, a piece of a bat tip too fast to link) is such a
short trajectory, as in Vicon and QTM; a long one is a marker the labeller could not
identify, or a stray reflection. A marker name never starts with ``*``: the names cannot
collide, and a marker set with a label starting with ``*`` is refused (:class:`InputError`)
before any work.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..take import Take
from .labelling import label_tracks
from .tracking import track

__all__ = ["UNLABELLED", "labelled_take", "take_from_points", "unlabelled_names"]

UNLABELLED = "*"
"""First character of the names of unlabelled trajectories (``*1``, ``*2`` …), which no
marker set label may start with."""


def unlabelled_names(count: int) -> list[str]:
    """The names of ``count`` unlabelled trajectories: ``["*1", "*2", …]``."""
    return [f"{UNLABELLED}{i + 1}" for i in range(int(count))]


def _check_names(markerset) -> None:
    if markerset is None:
        return
    bad = [name for name in markerset.names if str(name).startswith(UNLABELLED)]
    if bad:
        raise InputError(
            f"marker set {markerset.name!r} has label(s) {', '.join(map(repr, bad))} starting "
            f"with {UNLABELLED!r}, which names the unlabelled trajectories (*1, *2, ...); "
            "rename those markers")


def labelled_take(tracks, labels, markerset, *, keep_unlabelled: bool = True,
                  metadata=None) -> Take:
    """The :class:`~core.take.Take` of labelled tracks, with every sample of the tracks.

    Parameters
    ----------
    tracks : core.track.tracking.Tracks
    labels : (F, L) int
        From :func:`label_tracks`: marker index per lane-frame, -1 where unlabelled.
    markerset : MarkerSet or None
        Its markers are the take's first columns, in file order (NaN where never seen).
        None: every track is an unlabelled trajectory (``labels`` all -1).
    keep_unlabelled : bool
        Write the samples without a label as unlabelled trajectories ``*1``, ``*2`` … (see
        the module docstring), one per track. False drops them: the take then holds the
        labelled samples only (not what a recording should be written with).
    metadata : dict, optional
        Merged into the take's metadata.

    Returns
    -------
    Take
        ``(F, K)`` with K = the marker set's markers + the unlabelled trajectories;
        ``residual``, ``cameras`` and ``camera_mask`` from the tracks.
        ``metadata["processing"]["labelling"]`` counts the labelled and unlabelled samples
        and the unlabelled trajectories.

    Raises
    ------
    InputError
        ``labels`` is not ``(F, L)`` like the tracks, names a marker the marker set does not
        have, or the marker set has a label starting with ``*``.
    """
    _check_names(markerset)
    labels = np.asarray(labels, np.int64)
    valid = tracks.valid()
    if labels.shape != valid.shape:
        raise InputError(f"labels must be (F, L) = {valid.shape} like the tracks' lanes; got "
                         f"{labels.shape}")
    n_frames, n = valid.shape[0], 0 if markerset is None else len(markerset)
    if labels.max(initial=-1) >= n:
        raise InputError(f"labels name marker {labels.max()} but the marker set has {n}; "
                         "label the tracks with this marker set")
    f_idx, l_idx = np.nonzero(valid & (labels >= 0))
    column = labels[f_idx, l_idx]
    loose_f, loose_l = np.nonzero(valid & (labels < 0))  # by frame, then lane
    n_loose = 0
    if keep_unlabelled and len(loose_f):
        ids, first, inverse = np.unique(tracks.track[loose_f, loose_l], return_index=True,
                                        return_inverse=True)
        rank = np.empty(len(ids), np.int64)
        rank[np.argsort(first, kind="stable")] = np.arange(len(ids))  # by first sample
        n_loose = len(ids)
        f_idx = np.concatenate([f_idx, loose_f])
        l_idx = np.concatenate([l_idx, loose_l])
        column = np.concatenate([column, n + rank[inverse.reshape(-1)]])
    k = n + n_loose
    xyz = np.full((n_frames, k, 3), np.nan)
    residual = np.full((n_frames, k), np.nan)
    cameras = np.zeros((n_frames, k), np.int64)
    mask = None if tracks.camera_mask is None else np.zeros((n_frames, k), np.uint8)
    pairs = [(xyz, tracks.xyz), (residual, tracks.residual), (cameras, tracks.cameras)]
    if mask is not None:
        pairs.append((mask, tracks.camera_mask))
    for arr, src in pairs:
        arr[f_idx, column] = src[f_idx, l_idx]
    names = ([] if markerset is None else list(markerset.names)) + unlabelled_names(n_loose)
    meta = dict(metadata or {})
    processing = dict(meta.get("processing", {}))
    processing["labelling"] = {
        "markerset": None if markerset is None else markerset.name,
        "labelled_samples": int((valid & (labels >= 0)).sum()),
        "unlabelled_samples": int(len(loose_f)),
        "unlabelled_tracks": n_loose,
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
        Without one, every track becomes an unlabelled trajectory ``*1``, ``*2`` ….
    figure : core.rig.figure.Figure, optional
        For hinge markers and joint checks (see :class:`Labeller`).
    tracking, labelling : dict, optional
        Options of :class:`core.track.tracking.Tracker` and :class:`Labeller`.

    Returns
    -------
    Take
        Every finite point of ``frames``, once, as given (see the module docstring).
        ``metadata["processing"]`` has ``tracking`` (the options, the counts of tracks,
        of tentative tracks never confirmed and of lanes) and ``labelling`` (see
        :func:`labelled_take`).
    """
    _check_names(markerset)
    tracking, labelling = dict(tracking or {}), dict(labelling or {})
    tracks = track(frames, residual, cameras, rate=rate, **tracking)
    if markerset is None:
        labels = np.full(tracks.valid().shape, -1, np.int64)
    else:
        labels = label_tracks(tracks, markerset, figure, **labelling)
    tentative = 0 if tracks.confirmed is None else int((~tracks.confirmed).sum())
    meta = {"processing": {"tracking": {"options": tracking, "tracks": len(tracks),
                                        "tentative_tracks": tentative,
                                        "lanes": tracks.n_lanes}}}
    take = labelled_take(tracks, labels, markerset, metadata=meta)
    if markerset is not None:
        take.metadata["processing"]["labelling"]["options"] = labelling
        take.metadata["processing"]["labelling"]["figure"] = (None if figure is None
                                                              else figure.name)
    return take
