"""Detection of a session's recordings: marker centres in every image of a folder
(:func:`detect_folder`; one image file is :func:`core.detect.detect_file`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..formats.observations_csv import Observations2D

WHOLE_LOW = 0.1
"""Components for the whole-image check are the pixels above this fraction of full coverage."""


def detect_folder(folder, camera_names, frames, *, threshold: float | None = None,
                  method: str = "weighted", whole_only: float | None = None,
                  progress=None) -> Observations2D:
    """Marker centres in the images ``folder/CAMERA/NNNNNN.png`` of the given frames.

    Parameters
    ----------
    folder : path
    camera_names : sequence of str
        Camera subfolders; their order is the observations' camera index.
    frames : iterable of int
    threshold : float, optional
        Comparator level (raw counts); default :func:`core.detect.detect_markers`'s.
    method : str
        Centre estimator.
    whole_only : float, optional
        The grey value of a fully covered pixel (raw counts): keep only whole marker images
        (:func:`core.detect.shape.whole_blobs`, components above 5 % of it), dropping those
        cut by an occluder or touching another image. None: keep every blob.
    progress : callable, optional
        ``progress(done, total)`` after every image.

    Returns
    -------
    Observations2D
        Raw pixel centres; blobs touching the image border are dropped (biased centres).

    Raises
    ------
    InputError
        An image is missing or cannot be read (:func:`core.detect.image.read_image`).
    FileFormatError
        An image cannot be decoded.
    """
    from ..detect.image import read_image
    from ..detect.processor import detect_markers
    from ..detect.shape import whole_blobs

    folder = Path(folder)
    frames = list(frames)
    parts, total, done = [], len(frames) * len(camera_names), 0
    for ci, name in enumerate(camera_names):
        for f in frames:
            path = folder / name / f"{f:06d}.png"
            image = read_image(path, what="rendered image", hint="render the scene again")
            found = detect_markers(image, threshold=threshold, method=method, drop_border=True)
            xy = np.asarray(found.xy, float).reshape(-1, 2)
            if whole_only is not None:
                xy = xy[whole_blobs(image, xy, low=WHOLE_LOW * whole_only, full=whole_only)]
            parts.append((np.full(len(xy), f), np.full(len(xy), ci), xy))
            done += 1
            if progress is not None:
                progress(done, total)
    if not parts:
        return Observations2D(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2)),
                              camera_names=list(camera_names))
    return Observations2D(frame=np.concatenate([p[0] for p in parts]),
                          camera=np.concatenate([p[1] for p in parts]),
                          xy=np.vstack([p[2] for p in parts]), camera_names=list(camera_names))
