"""Simulated multi-camera marker scenes with exact ground truth (matching, reconstruction).

A ring of cameras (:func:`core.synth.rigs.ring_rig`, realistic Brown–Conrady lenses,
1280 × 1024) stands around a capture volume of ``volume`` × ``volume`` metres on the
floor and 2 m high, looking at its centre. Markers are scattered uniformly in it; a
fraction of them is placed in pairs in the epipolar plane of a random camera pair
(*ghost bait*: in those two cameras the two markers lie on one epipolar line, so two-ray
matching alone finds two ghosts, paper fig. 5). Their images come from
:func:`core.synth.rigs.observe` (:meth:`Camera.project`, Gaussian centre noise, random
occlusion of a fraction of the images); images closer than ``merge_px`` in one camera
merge into one blob at their mean, as a blob detector would see them. The points of each
camera are shuffled, so nothing can be learnt from their order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..camera.model import CameraSet
from ..errors import InputError
from .rigs import observe, ring_rig

__all__ = ["MarkerScene", "capture_rig", "scatter_markers", "marker_scene"]


@dataclass
class MarkerScene:
    """Frames of simulated 2-D observations with their 3-D truth.

    Attributes
    ----------
    rig : CameraSet
    markers : (F, M, 3) float64
        True marker positions (metres).
    points : list of list of (N_fc, 2) float64
        ``points[f][c]``: raw pixel centres of frame ``f`` in camera ``c`` (shuffled).
    labels : list of list of (N_fc,) int64
        Marker index of each point, ``-1`` for merged images.
    seen : (F, M) int64
        Number of cameras with an unmerged image of each marker.
    """

    rig: CameraSet
    markers: np.ndarray
    points: list
    labels: list
    seen: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


def capture_rig(n_cameras: int = 6, *, volume: float = 4.0, seed: int = 0) -> CameraSet:
    """``n_cameras`` on a ring of radius ``1.5 volume`` around a ``volume``-metre floor
    square, 2.5 m high, looking at its centre 1 m above the floor (1280 × 1024, focal
    lengths 1000–1400 px, distortion as :func:`core.synth.rigs.ring_rig`)."""
    return ring_rig(n_cameras, radius=1.5 * volume, height=2.5, target=(0.0, 0.0, 1.0),
                    seed=seed)


def _in_volume(X, volume):
    h = volume / 2
    return (np.abs(X[..., 0]) <= h) & (np.abs(X[..., 1]) <= h) & (X[..., 2] >= 0) & (
        X[..., 2] <= 2.0)


def scatter_markers(rig: CameraSet, n_markers: int, *, volume: float = 4.0,
                    bait: float = 0.2, min_separation: float = 0.02,
                    rng: np.random.Generator) -> np.ndarray:
    """``(n_markers, 3)`` positions in the volume, a fraction ``bait`` in ghost-bait pairs.

    Each bait pair ``(A, B)`` lies in the epipolar plane through ``A`` of a random pair of
    cameras, 0.3–1.5 m apart. All markers are at least ``min_separation`` metres apart.
    """
    n_bait = 2 * int(round(bait * n_markers / 2))
    h = volume / 2
    lo, hi = np.array([-h, -h, 0.0]), np.array([h, h, 2.0])
    centers = np.array([c.center for c in rig])
    out = []
    while len(out) < n_bait:
        i, j = rng.choice(len(rig), 2, replace=False)
        A = rng.uniform(lo, hi)
        b = centers[j] - centers[i]
        b /= np.linalg.norm(b)
        w = A - centers[i]
        w -= (w @ b) * b
        w /= np.linalg.norm(w)
        phi = rng.uniform(0, 2 * np.pi)
        B = A + rng.uniform(0.3, 1.5) * (np.cos(phi) * b + np.sin(phi) * w)
        if _in_volume(B, volume):
            out += [A, B]
    X = np.array(out).reshape(-1, 3)
    rest = rng.uniform(lo, hi, (n_markers - len(X), 3))
    X = np.vstack([X, rest])
    for _ in range(100):  # re-draw free markers that come too close to another one
        d, _ = cKDTree(X).query(X, k=2)
        close = np.flatnonzero(d[:, 1] < min_separation)
        close = close[close >= n_bait]
        if len(close) == 0:
            break
        X[close] = rng.uniform(lo, hi, (len(close), 3))
    return X


def _merge_close(xy, labels, merge_px):
    """Merge images closer than ``merge_px`` into one at their mean (label ``-1``)."""
    if merge_px <= 0 or len(xy) < 2:
        return xy, labels
    pairs = cKDTree(xy).query_pairs(merge_px, output_type="ndarray")
    if len(pairs) == 0:
        return xy, labels
    n = len(xy)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    k, comp = connected_components(graph, directed=False)
    size = np.bincount(comp, minlength=k)
    mean = np.column_stack([np.bincount(comp, xy[:, d], k) for d in (0, 1)]) / size[:, None]
    lab = np.full(k, -1, dtype=np.int64)
    single = size[comp] == 1
    lab[comp[single]] = labels[single]
    return mean, lab


def marker_scene(n_frames: int, n_markers: int, *, rig: CameraSet | None = None,
                 volume: float = 4.0, bait: float = 0.2, sigma_px: float = 0.05,
                 occlusion: float = 0.05, merge_px: float = 2.0, seed: int = 0) -> MarkerScene:
    """Independent random frames of ``n_markers`` markers seen by ``rig``.

    Parameters
    ----------
    n_frames, n_markers : int
    rig : CameraSet, optional
        Default :func:`capture_rig` ``(6, volume=volume, seed=seed)``.
    bait : float
        Fraction of the markers placed in ghost-bait pairs.
    sigma_px : float
        Gaussian centre noise per axis (px).
    occlusion : float
        Probability that an image is lost.
    merge_px : float
        Images closer than this in one camera merge into one.
    seed : int

    Returns
    -------
    MarkerScene
    """
    if n_frames < 1 or n_markers < 0:
        raise InputError(f"need n_frames >= 1 and n_markers >= 0; got {n_frames}, {n_markers}")
    rng = np.random.default_rng(seed)
    rig = capture_rig(6, volume=volume, seed=seed) if rig is None else rig
    markers = np.array([scatter_markers(rig, n_markers, volume=volume, bait=bait, rng=rng)
                        for _ in range(n_frames)]).reshape(n_frames, n_markers, 3)
    obs = observe(rig, markers, sigma_px=sigma_px, occlusion=occlusion,
                  seed=int(rng.integers(2**31)))
    C = len(rig)
    key = obs.frame * C + obs.camera
    bounds = np.searchsorted(key, np.arange(n_frames * C + 1))
    points, labels = [], []
    seen = np.zeros((n_frames, n_markers), np.int64)
    for f in range(n_frames):
        pf, lf = [], []
        for c in range(C):
            s = slice(bounds[f * C + c], bounds[f * C + c + 1])
            xy, lab = _merge_close(obs.xy[s], obs.marker[s], merge_px)
            perm = rng.permutation(len(xy))
            pf.append(xy[perm])
            lf.append(lab[perm])
            np.add.at(seen[f], lab[lab >= 0], 1)
        points.append(pf)
        labels.append(lf)
    return MarkerScene(rig, markers, points, labels, seen)
