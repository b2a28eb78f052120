"""Tracking, labelling, gap filling and smoothing: 3-D points per frame in, a take out.

- :mod:`.tracking` — identity of unlabelled points over frames (:class:`Tracker`);
- :mod:`.labelling` — labels from the marker set's rigid geometry (:class:`Labeller`);
- :mod:`.takes` — points per frame to a tracked, labelled :class:`~core.take.Take` that
  holds every point as reconstructed (unlabelled ones as trajectories ``*1``, ``*2`` …);
- :mod:`.rigid_fit` — the rigid geometry of the marker set's body segments (Kabsch fits);
- :mod:`.gaps` — gap filling: splines, and rigid bodies from a segment's other markers;
- :mod:`.smoothing` — zero-lag Butterworth low-pass filtering.
"""

from .gaps import fill_gaps
from .labelling import Labeller
from .smoothing import lowpass
from .takes import take_from_points
from .tracking import Tracker, Tracks, track

__all__ = ["Tracker", "Tracks", "track", "Labeller", "take_from_points", "fill_gaps",
           "lowpass"]
