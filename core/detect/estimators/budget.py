"""The frame's budget of work for the estimators that refine each blob by a search or a fit
(``model``, ``bewri``).

A frame of thousands of blobs (speckles, a lit floor, the halo of a lamp) would cost such an
estimator seconds, where a camera node has milliseconds. Each frame gets a budget linear
in its pixels (the option ``fit_budget``, in the estimator's own units of work per pixel),
the blobs are refined in the estimator's order of priority (marker images before noise)
while it lasts, and the blobs it does not cover keep the estimator's cheap estimate with
the quality ``fitted`` False; the processor's notes say how many. The budget counts units
of work, not seconds, so a frame gives the same centres on any machine.

The default shares the frame's work with the front end: every blob found costs the
detection some microseconds before any refinement (its selection, background and cheap
centre), so each takes that share, in the estimator's units, off the frame's budget (at
least a floor for a small frame's marker set). A frame of a few dozen markers keeps nearly
all of it; a frame of thousands of noise blobs, whose front end already costs about twice
an OpenCV pass, is left a smaller floor: enough for a couple of dozen marker images, those
with the most signal among the noise.
"""

from __future__ import annotations

import numpy as np

from ...errors import InputError

__all__ = ["FrameBudget", "frame_budget"]


class FrameBudget:
    """Units of work a frame has left.

    Parameters
    ----------
    units : float
        The whole budget.
    blob_share : float
        The most one step of one blob may cost, as a fraction of the whole (see
        :meth:`admit`).
    """

    def __init__(self, units: float, *, blob_share: float = 1.0):
        self.left = float(units)
        self.blob_cap = float(units) * blob_share
        #: some blob was turned away for want of budget (or there is none)
        self.spent = not self.left > 0

    def take(self, units: float) -> bool:
        """Spend ``units`` if they are left (True); else spend nothing (False)."""
        if units > self.left:
            self.spent = True
            return False
        self.left -= units
        return True

    def admit_equal(self, count: int, cost: float) -> int:
        """:meth:`admit` of ``count`` blobs that each cost ``cost``: how many, from the
        first, the budget takes (none above the one-blob cap); spent."""
        if not cost <= self.blob_cap or count == 0:
            return 0
        if cost <= 0 or self.left >= count * cost:  # (an unlimited budget among them)
            within = count
        else:
            within = int(self.left // cost)
        self.left -= within * cost
        self.spent |= within < count
        return within

    def admit(self, costs) -> np.ndarray:
        """Positions of the blobs costing ``costs`` ``(B,)`` that the budget takes, in
        order, up to the first that would overrun it (blobs above the one-blob cap are
        passed over); spent."""
        costs = np.asarray(costs, dtype=np.float64)
        small = np.flatnonzero(costs <= self.blob_cap)
        within = int(np.searchsorted(np.cumsum(costs[small]), self.left, side="right"))
        self.left -= float(np.sum(costs[small[:within]]))
        self.spent |= within < len(small)
        return small[:within]


def frame_budget(value, pixels: int, *, default: float, floor: float, method: str, unit: str,
                 blob_share: float = 1.0, blobs: int = 0, per_blob: float = 0.0,
                 least: float | None = None) -> FrameBudget:
    """The budget of a frame of ``pixels`` pixels and ``blobs`` blobs from the option
    ``fit_budget``, checked: ``value`` ``unit`` per pixel as given, or, where it is None,
    ``default`` per pixel and at least ``floor`` (a small frame's marker set), less
    ``per_blob`` for each blob (the front end's share of the frame's work, see the module
    docstring), and at least ``least`` (``floor`` where None) whatever the frame holds."""
    if value is None:
        units = max(float(default) * pixels, floor) - float(per_blob) * blobs
        return FrameBudget(max(units, floor if least is None else least),
                           blob_share=blob_share)
    if isinstance(value, bool) or not (isinstance(value, (int, float)) and value >= 0):
        raise InputError(f"{method} option fit_budget must be the {unit} per frame pixel, a "
                         f"number >= 0 (inf: no limit); got {value!r}")
    return FrameBudget(float(value) * pixels, blob_share=blob_share)
