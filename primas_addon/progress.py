"""Progress of long operations on Blender's window-manager progress indicator.

``with progress(context, total) as step: ... step(done)`` wraps
``window_manager.progress_begin / progress_update / progress_end`` (the cursor turns into a
counter in Blender's UI). It is a no-op where there is no window (a timer callback, a
script with ``context.window`` unset) and ``progress_end`` always runs, also when the body
raises. Call it from the main thread only: bpy must not be touched from worker threads.
"""

from contextlib import contextmanager


class _Progress:
    """``step(done)`` sets the counter to ``done`` of ``total`` (clamped); ``step()`` adds one."""

    def __init__(self, window_manager, total: float):
        self._wm = window_manager
        self.total = float(total)
        self.done = 0.0

    def __call__(self, done: float | None = None) -> None:
        self.done = self.done + 1 if done is None else float(done)
        if self._wm is not None:
            self._wm.progress_update(min(max(self.done, 0.0), self.total))


@contextmanager
def progress(context, total: float):
    """Show the progress of ``total`` steps while the ``with`` body runs.

    Parameters
    ----------
    context : bpy.types.Context
    total : float
        Number of steps (the counter runs from 0 to ``total``).

    Yields
    ------
    callable
        ``step(done=None)``: report ``done`` steps finished (one more when omitted).
    """
    wm = getattr(context, "window_manager", None)
    if wm is None or getattr(context, "window", None) is None:
        yield _Progress(None, total)
        return
    wm.progress_begin(0.0, float(max(total, 1)))
    try:
        yield _Progress(wm, total)
    finally:
        wm.progress_end()

