"""numba's compiler for the marker processor's kernels, with an on-disk cache of the
package's own.

numba caches compiled code next to the source file, keyed by the file and the function,
not by the module's name; a cached function remembers its module, which must import when
the cache is loaded. The same files imported under two names in one installation (``core``
in tests and the command line, ``bl_ext.<repo>.primas.core`` for the add-on linked into
Blender from this checkout) would load each other's code and fail. So the kernels of a
package not named ``core`` are cached in a folder of their own inside ``__pycache__``.
"""

from __future__ import annotations

from pathlib import Path

try:
    import numba
except ImportError:  # callers fall back to their array code
    numba = None

__all__ = ["AVAILABLE", "compile_kernels"]

#: True when the kernels can be compiled (numba is installed).
AVAILABLE = numba is not None


def _cache_dir() -> str | None:
    """Where this package's kernels are cached: numba's default (``__pycache__`` beside
    the source, or ``NUMBA_CACHE_DIR``) for ``core``, else a folder named after the
    package."""
    package = __package__ or "core"
    if package == "core":
        return None
    folder = "numba-" + package.replace(".", "_")
    return str(Path(__file__).resolve().parent / "__pycache__" / folder)


def compile_kernels(namespace: dict, names) -> None:
    """Replace the functions ``names`` of a module's ``namespace`` by their compiled
    versions (nopython, releasing the GIL, numpy's error model, cached on disk), in place;
    nothing happens without numba."""
    if numba is None:
        return
    cache_dir = _cache_dir()
    before = numba.config.CACHE_DIR
    if cache_dir is not None:  # read when each function is set up for caching
        numba.config.CACHE_DIR = cache_dir
    try:
        jit = numba.njit(cache=True, nogil=True, error_model="numpy")
        for name in names:
            namespace[name] = jit(namespace[name])
    finally:
        numba.config.CACHE_DIR = before
