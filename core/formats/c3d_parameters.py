"""The binary pieces of C3D files: numbers of the three processor formats, the parameter section.

Used by :mod:`core.formats.c3d`. Processor formats (parameter-section byte 4): Intel (84:
little-endian integers, IEEE floats), DEC (85: little-endian integers, VAX F floats), SGI/MIPS
(86: big-endian integers and IEEE floats).

**DEC (VAX F) floats.** A VAX F float is sign, 8-bit exponent with bias 128, 23-bit
fraction, value ``0.1f × 2^(e-128)`` — the IEEE bit layout read with a hidden bit one place
lower, i.e. four times smaller than the same bits as IEEE single — and it is stored as two
little-endian 16-bit words with the high word (sign, exponent) first. So VAX bytes
``b0 b1 b2 b3`` are the IEEE little-endian bytes ``b2 b3 b0 b1`` of ``4 × value``
(:func:`vax_to_ieee`, :func:`ieee_to_vax`). VAX 1.0 is the bytes ``80 40 00 00``.

Parameter records (after the section's 4 bytes: -, 0x50, number of blocks, processor): name
length (negative = locked), id (negative = a group, positive = a parameter of group ``id``),
name, a 16-bit offset from itself to the next record (0 = the last), then for a group a
description, for a parameter: type (-1 char, 1 byte, 2 int16, 4 float), number of dimensions,
the dimensions, the data in Fortran order, a description.
"""

from __future__ import annotations

import numpy as np

from ..errors import FileFormatError, InputError

__all__ = [
    "Codec",
    "vax_to_ieee",
    "ieee_to_vax",
    "parse_parameters",
    "parameter_bytes",
    "uint",
    "text",
    "strings",
    "numbers",
    "split_255",
]

BLOCK = 512


def vax_to_ieee(raw: bytes | np.ndarray) -> np.ndarray:
    """Decode DEC (VAX F) floats: bytes ``(4 N,)`` → ``(N,)`` float32 (see module notes)."""
    words = np.frombuffer(raw, dtype="<u2").reshape(-1, 2)[:, ::-1].copy()
    values = words.view("<f4").ravel() / np.float32(4.0)
    exponent_zero = (words[:, 1] & 0x7F80) == 0
    values[exponent_zero] = 0.0  # VAX zero (or a reserved operand): no denormals in VAX
    return values


def ieee_to_vax(values) -> bytes:
    """Encode floats ``(N,)`` as DEC (VAX F) bytes ``(4 N,)``; the inverse of vax_to_ieee."""
    f = np.asarray(values, dtype="<f4").ravel()
    with np.errstate(over="raise"):
        try:
            scaled = f * np.float32(4.0)
        except FloatingPointError:
            raise InputError("a value is too large for a DEC (VAX F) float (> 1.7e38)") from None
    scaled[np.abs(f) < np.float32(2.0**-126)] = 0.0  # below VAX's range: zero
    return scaled.view("<u2").reshape(-1, 2)[:, ::-1].tobytes()


class Codec:
    """Integers and floats of one processor format."""

    def __init__(self, processor: int):
        self.processor = processor
        self.big = processor == 86
        self.i2 = np.dtype(">i2" if self.big else "<i2")
        self.u2 = np.dtype(">u2" if self.big else "<u2")

    def floats(self, raw) -> np.ndarray:
        if self.processor == 85:
            return vax_to_ieee(raw)
        return np.frombuffer(raw, dtype=">f4" if self.big else "<f4").astype(np.float32)

    def float_bytes(self, values) -> bytes:
        if self.processor == 85:
            return ieee_to_vax(values)
        return np.asarray(values, dtype=">f4" if self.big else "<f4").tobytes()


# --- parameter section ------------------------------------------------------------------------

_TYPES = {-1: 1, 1: 1, 2: 2, 4: 4}


def parse_parameters(data: bytes, start: int, codec: Codec, where: str) -> tuple[dict, dict]:
    """Every parameter as ``{GROUP: {NAME: value}}``, and ``{GROUP: {NAME: info}}``.

    Values: ``str`` for a char parameter with one dimension, ``list[str]`` for two, object
    arrays for more; numbers as arrays of the parameter's dimensions (Fortran order, as
    stored; ``()`` for a scalar) of uint8, int16 or float32. Groups of the same name merge.
    ``info``: ``locked``, ``type``, ``dims``, ``description``.
    """
    n_blocks = data[start + 2]
    limit = min(len(data), start + n_blocks * BLOCK) if n_blocks else len(data)
    group_names: dict[int, str] = {}
    records: list[tuple[int, str, object, dict]] = []
    pos = start + 4

    def bad(what: str) -> FileFormatError:
        return FileFormatError(
            f"{where}: bad parameter section at byte {pos}: {what}; the file is corrupt"
        )

    while pos + 2 <= limit:
        name_len, gid = np.frombuffer(data, np.int8, 2, pos)
        name_len, gid = int(name_len), int(gid)
        if name_len == 0 or gid == 0:
            break
        locked = name_len < 0
        q = pos + 2 + abs(name_len)
        if q + 2 > limit:
            raise bad("a record runs past the end of the parameter blocks")
        name = data[pos + 2 : q].decode("latin-1").strip().upper()
        offset = int(np.frombuffer(data, codec.u2, 1, q)[0])
        info = {"locked": locked}
        if gid < 0:
            group_names.setdefault(-gid, name)
            info["description"] = _desc(data, q + 2, limit)
        else:
            if q + 4 > limit:
                raise bad(f"parameter {name} is cut off")
            kind, ndim = int(np.uint8(data[q + 2]).view(np.int8)), data[q + 3]
            if kind not in _TYPES:
                raise bad(f"parameter {name} has data type {kind} (valid: -1, 1, 2, 4)")
            dims = list(data[q + 4 : q + 4 + ndim])
            first = q + 4 + ndim
            size = _TYPES[kind] * int(np.prod(dims, dtype=np.int64))
            if first + size > limit:
                raise bad(f"parameter {name} ({kind}, dims {dims}) runs past the section")
            value = _value(data[first : first + size], kind, dims, codec)
            info.update(type=kind, dims=dims, description=_desc(data, first + size, limit))
            records.append((gid, name, value, info))
        if offset == 0:
            break
        if q + offset <= pos:
            raise bad(f"the offset {offset} to the next record points backwards")
        pos = q + offset
    groups: dict = {name: {} for name in group_names.values()}
    info_all: dict = {name: {} for name in group_names.values()}
    for gid, name, value, info in records:
        group = group_names.get(gid, f"GROUP{gid}")
        groups.setdefault(group, {})[name] = value
        info_all.setdefault(group, {})[name] = info
    return groups, info_all


def _desc(data: bytes, pos: int, limit: int) -> str:
    if pos >= limit:
        return ""
    n = data[pos]
    return data[pos + 1 : min(pos + 1 + n, limit)].decode("latin-1").strip()


def _value(raw: bytes, kind: int, dims: list[int], codec: Codec):
    if kind == -1:
        if len(dims) <= 1:
            return raw.decode("latin-1").rstrip(" \x00")
        length, shape = dims[0], dims[1:]
        strings = (
            [
                raw[i : i + length].decode("latin-1").rstrip(" \x00")
                for i in range(0, len(raw), length)
            ]
            if length
            else [""] * int(np.prod(shape))
        )
        if len(shape) == 1:
            return strings
        return np.array(strings, dtype=object).reshape(shape, order="F")
    if kind == 1:
        values = np.frombuffer(raw, np.uint8)
    elif kind == 2:
        values = np.frombuffer(raw, codec.i2).astype(np.int16)
    else:
        values = codec.floats(raw)
    return values.reshape(dims, order="F") if dims else values.reshape(())


def parameter_bytes(groups: dict, codec: Codec) -> bytes:
    """The parameter records of ``{GROUP: {NAME: (value, description)}}`` (no 4-byte head).

    Values: ``str``, ``list[str]``, or numpy scalars/arrays of uint8, int16 or float32.
    """
    records = []
    for gid, (group, params) in enumerate(groups.items(), start=1):
        records.append((-gid, group, None, "", None))
        for name, (value, description) in params.items():
            kind, dims, raw = _encode(value, codec)
            records.append((gid, name, (kind, dims, raw), description, None))
    out = bytearray()
    for i, (gid, name, payload, description, _) in enumerate(records):
        name_b = name.encode("ascii")
        desc_b = description.encode("latin-1")[:255]
        if payload is None:
            tail = bytes([len(desc_b)]) + desc_b
        else:
            kind, dims, raw = payload
            tail = bytes([kind & 0xFF, len(dims), *dims]) + raw + bytes([len(desc_b)]) + desc_b
        offset = 0 if i == len(records) - 1 else 2 + len(tail)
        out += bytes([len(name_b), gid & 0xFF]) + name_b
        out += np.array([offset], dtype=codec.u2).tobytes() + tail
    return bytes(out)


def _encode(value, codec: Codec) -> tuple[int, list[int], bytes]:
    if isinstance(value, str):
        raw = value.encode("latin-1")
        return -1, [len(raw)], raw
    if isinstance(value, list):
        strings = [str(v).encode("latin-1")[:255] for v in value]
        length = max([len(s) for s in strings] + [1])
        return -1, [length, len(strings)], b"".join(s.ljust(length) for s in strings)
    a = np.asarray(value)
    dims = list(a.shape)
    flat = a.ravel(order="F")
    if a.dtype == np.uint8:
        return 1, dims, flat.tobytes()
    if a.dtype == np.int16:
        return 2, dims, flat.astype(codec.i2).tobytes()
    if a.dtype == np.float32:
        return 4, dims, codec.float_bytes(flat)
    raise InputError(
        f"a C3D parameter must be str, list of str, uint8, int16 or float32; got {a.dtype}"
    )


# --- reading values of parsed groups, writing long lists ---------------------------------------


def uint(value, default: int) -> int:
    """The first value of a parameter as an int; int16 read as unsigned (C3D counts)."""
    if value is None or np.size(value) == 0:
        return default
    v = np.asarray(value).ravel()[0]
    return int(v) & 0xFFFF if np.issubdtype(np.asarray(v).dtype, np.integer) else int(v)


def text(value, default: str) -> str:
    """A char parameter as one string (the first of a list)."""
    if value is None:
        return default
    if isinstance(value, str):
        return value
    values = list(np.ravel(np.asarray(value, dtype=object)))
    return str(values[0]) if values else default


def strings(group: dict, name: str, n: int) -> list[str]:
    """``name``, ``name2``, ``name3``, ... concatenated; the first ``n`` (all if 0), padded."""
    out: list[str] = []
    for i in range(1, 100):
        value = group.get(name if i == 1 else f"{name}{i}")
        if value is None:
            break
        out.extend([value] if isinstance(value, str) else [str(v) for v in np.ravel(value)])
    out = [s.strip() for s in out]
    if n:
        out = (out + [""] * n)[:n]
    return out


def numbers(group: dict, name: str, n: int, fill: float) -> tuple[np.ndarray, int]:
    """``name``, ``name2``, ... concatenated as ``(n,)`` float64, padded with ``fill``; and how
    many values the file gave."""
    out: list[float] = []
    for i in range(1, 100):
        value = group.get(name if i == 1 else f"{name}{i}")
        if value is None or isinstance(value, str) or isinstance(value, list):
            break
        out.extend(np.asarray(value, dtype=np.float64).ravel(order="F").tolist())
    given = len(out)
    return np.array((out + [fill] * n)[:n], dtype=np.float64), given


def split_255(name: str, values, description: str) -> dict:
    """``{name: (values[:255], description), name2: (values[255:510], ...), ...}``: C3D's
    dimensions hold at most 255 entries (``LABELS``, ``LABELS2``, ...)."""
    out = {}
    for i in range(0, max(len(values), 1), 255):
        suffix = "" if i == 0 else str(i // 255 + 1)
        out[name + suffix] = (values[i : i + 255], description)
    return out
