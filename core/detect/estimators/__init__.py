"""Centre estimators: one blob in, one sub-pixel centre out (paper sections 2.2–2.3).

Binary, from the comparator's segments alone (:mod:`.binary`, :mod:`.bewri`, with the
blobs' boundary pixels of :mod:`.boundary`): ``centroid`` (equation (1)), ``circle``,
``bewri``, ``ring``. Grey-scale, from the selected grey values: ``weighted``,
``weighted-boundary`` (:mod:`.grey`), ``interpolated``, ``interpolated-rows``
(:mod:`.interpolated`) and ``model`` (:mod:`.model`, a least-squares fit of the forward
model of :mod:`.coverage`, whose limit is the Cramér–Rao bound of :mod:`.crb`).
:mod:`.registry` names them; each module is imported on first use.
"""

from .registry import BINARY_ESTIMATORS, ESTIMATORS, estimator_names, resolve_estimator

__all__ = ["ESTIMATORS", "BINARY_ESTIMATORS", "estimator_names", "resolve_estimator"]
