"""The centre estimators by name: the one table :func:`core.detect.detect_markers` chooses from.

Adding an estimator is one function ``f(ctx: BlobContext) -> (xy, quality)`` in a module
of :mod:`core.detect.estimators` and one line in :data:`ESTIMATORS`; modules are imported
on first use (``model`` needs scipy's optimiser, the grey estimators numba).
"""

from __future__ import annotations

import importlib
import sys

__all__ = ["ESTIMATORS", "BINARY_ESTIMATORS", "estimator_names", "resolve_estimator"]
from ...errors import InputError

#: name → "module:function" of every centre estimator (resolved on first use).
ESTIMATORS = {
    "centroid": "binary:centroid",
    "circle": "binary:circle_fit",
    "bewri": "bewri:bewri",
    "ring": "binary:ring_fit",
    "weighted": "grey:weighted",
    "weighted-boundary": "grey:weighted_boundary",
    "interpolated": "interpolated:interpolated",
    "interpolated-rows": "interpolated:interpolated_rows",
    "model": "model:model_fit",
}


#: Estimators that use only the binary image (the segments).
BINARY_ESTIMATORS = ("centroid", "circle", "bewri", "ring")


def estimator_names() -> list[str]:
    """Names accepted by ``detect_markers(method=...)``."""
    return list(ESTIMATORS)


def resolve_estimator(method: str):
    try:
        target = ESTIMATORS[method]
    except KeyError:
        raise InputError(
            f"unknown centre estimator {method!r}; choose one of: {', '.join(ESTIMATORS)}"
        ) from None
    module_name, func_name = target.split(":")
    name = f"{__package__}.{module_name}"
    module = sys.modules.get(name) or importlib.import_module(name)
    return getattr(module, func_name)
