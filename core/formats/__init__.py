"""File formats: calibration TOML, 2-D observations CSV, 3-D markers (C3D, TRC, CSV).

Each format is a module (``calibration_toml``, ``observations_csv``, ``c3d``, ``trc``,
``points_csv``; :mod:`.markers3d` chooses among the 3-D ones by extension). They read and
write through :mod:`.files`: one contract for missing, unreadable and invalid files, and
atomic writes.
"""

from .files import atomic_write, read_bytes, read_text, read_toml

__all__ = ["atomic_write", "read_bytes", "read_text", "read_toml"]
