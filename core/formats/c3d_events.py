"""Events of C3D files: the EVENT group and the header's event table, read and written.

Used by :mod:`core.formats.c3d`. The EVENT group (c3d.org "The EVENT group"): ``USED``,
``TIMES (2, USED)`` (whole minutes, then seconds, from the first frame, number 1, at time 0),
``LABELS``, ``CONTEXTS`` (``Left``, ``Right``, ``General``...), ``DESCRIPTIONS``, ``SUBJECTS``,
``ICON_IDS``, ``GENERIC_FLAGS``. Older files keep up to 18 events in the header instead:
word 150 = 12345 when the table is there, word 151 the count, words 153-188 the times
(floats, seconds), words 199-234 four-character labels (Eb015pi.c3d: ``RIC`` 2.72 s, ``RHS``
5.40 s, ``RTO`` 7.32 s). The group wins when a file has both; the writer writes the group.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..take import Event
from .c3d_parameters import Codec, strings, uint

__all__ = ["read_events", "event_parameters"]

HEADER_KEY = 12345
HEADER_TIMES = 304  # byte of word 153
HEADER_LABELS = 396  # byte of word 199


def read_events(groups: dict, header: bytes, codec: Codec, warnings: list) -> tuple:
    """The events of the EVENT group, else of the header's table; ``()`` when neither has
    any."""
    group = groups.get("EVENT", {})
    n = uint(group.get("USED"), 0)
    if n:
        times = np.asarray(group.get("TIMES", []), dtype=np.float64)
        if times.ndim == 1 and times.size == 2 and n == 1:
            times = times[:, None]
        if times.ndim != 2 or times.shape[0] != 2:
            warnings.append(
                f"EVENT:USED is {n} but EVENT:TIMES has shape {times.shape}, not (2, {n}); the "
                "events are not read"
            )
            return ()
        if times.shape[1] < n:
            warnings.append(f"EVENT:USED is {n} but EVENT:TIMES holds {times.shape[1]}; read those")
            n = times.shape[1]
        seconds = 60.0 * times[0, :n] + times[1, :n]
        fields = {key: strings(group, key.upper() + "S", n) for key in ("label", "context")}
        fields["subject"] = strings(group, "SUBJECTS", n)
        fields["description"] = strings(group, "DESCRIPTIONS", n)
        return tuple(
            Event(time=seconds[i], **{key: values[i] for key, values in fields.items()})
            for i in range(n)
        )
    words = np.frombuffer(header[:512], dtype=codec.u2)
    count = int(words[150])
    if int(words[149]) != HEADER_KEY or not 0 < count <= 18:
        return ()
    times = codec.floats(header[HEADER_TIMES : HEADER_TIMES + 4 * count]).astype(np.float64)
    labels = [
        header[HEADER_LABELS + 4 * i : HEADER_LABELS + 4 * i + 4].decode("latin-1").strip(" \x00")
        for i in range(count)
    ]
    return tuple(
        Event(label=label, time=time)
        for label, time in zip(labels, times, strict=True)
        if np.isfinite(time)
    )


def event_parameters(events) -> dict | None:
    """The EVENT group of ``events`` (None without events)."""
    events = list(events)
    if not events:
        return None
    if len(events) > 255:
        raise InputError(
            f"a C3D EVENT group holds at most 255 events; the take has {len(events)}: keep the "
            "events that matter or write them to a separate file"
        )
    seconds = np.array([event.time for event in events], dtype=np.float64)
    minutes = np.floor(seconds / 60.0)
    times = np.stack([minutes, seconds - 60.0 * minutes]).astype(np.float32)
    n = len(events)
    return {
        "USED": (np.int16(n), "number of events"),
        "CONTEXTS": ([e.context for e in events], "event contexts (Left, Right, General, ...)"),
        "LABELS": ([e.label for e in events], "event labels"),
        "DESCRIPTIONS": ([e.description for e in events], "event descriptions"),
        "SUBJECTS": ([e.subject for e in events], "subjects of the events"),
        "TIMES": (times, "minutes, seconds from frame 1"),
        "ICON_IDS": (np.zeros(n, dtype=np.int16), "icons"),
        "GENERIC_FLAGS": (np.zeros(n, dtype=np.int16), "flags"),
    }
