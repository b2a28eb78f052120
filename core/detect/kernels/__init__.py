"""The marker processor's compiled kernels (numba), named by their role.

- :mod:`.scan` — the pixel-rate stage: rows compared into runs, runs joined into
  components, the windows laid out (the camera hardware's video-digital conversion);
- :mod:`.crops` — the general path (segments and grey-value selection) on small crops
  around touching markers;
- :mod:`.windows` — per-window statistics and the grey estimators on the window stack.

Each module compiles on first import (:mod:`core.jit`); without numba the array code of
the stage runs instead.
"""
