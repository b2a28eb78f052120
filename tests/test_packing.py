"""Frame packing: 6 bytes per marker, round trips, and every kind of bad packet."""

import struct
import zlib

import numpy as np
import pytest

from core.detect.processor import detect_markers
from core.errors import ProtocolError
from core.live.packing import (
    COORD_MAX,
    COORD_MIN,
    FRAME_HOST_CLOCK,
    FRAME_QUALITY,
    HEADER_SIZE,
    MARKER_AREA_SATURATED,
    MARKER_BORDER,
    MARKER_NO_CIRCULARITY,
    MARKER_RADIUS_SATURATED,
    MAX_MARKERS,
    data_rate,
    frame_size,
    pack_frame,
    pack_markers,
    unpack_frame,
)
from core.synth.disks import render_disks


def _packet(n=5, seed=0, **kw):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 1280, size=(n, 2))
    return xy, pack_frame(xy, camera=3, frame=12345, timestamp_us=1_700_000_000_123_456, **kw)


def test_round_trip_to_a_two_thousandth_of_a_pixel():
    rng = np.random.default_rng(1)
    xy = np.vstack([rng.uniform(COORD_MIN, COORD_MAX, size=(2000, 2)), [[COORD_MIN, COORD_MAX]]])
    data = pack_frame(xy, camera=65535, frame=2**32 - 1, timestamp_us=2**64 - 1)
    assert len(data) == frame_size(len(xy)) == HEADER_SIZE + 6 * len(xy)
    head, out, quality = unpack_frame(data)
    assert (head.camera, head.frame, head.timestamp_us, head.count) == (65535, 2**32 - 1, 2**64 - 1, len(xy))
    assert quality is None and not head.has_quality
    assert out.dtype == np.float64 and out.shape == xy.shape
    assert np.max(np.abs(out - xy)) <= 1 / 4096 + 1e-12
    assert np.max(np.abs(out - xy)) <= 1 / 2000


def test_empty_frame_round_trips():
    data = pack_frame(np.zeros((0, 2)), camera=0, frame=0, timestamp_us=0, flags=FRAME_HOST_CLOCK)
    head, xy, q = unpack_frame(data)
    assert len(data) == HEADER_SIZE and head.count == 0 and xy.shape == (0, 2)
    assert head.flags == FRAME_HOST_CLOCK


def test_quality_bytes_round_trip_and_saturate():
    xy = np.array([[10.0, 20.0], [30.0, 40.0], [50.0, 60.0]])
    quality = {
        "area": np.array([12, 255, 1000]),
        "radius": np.array([1.96, 15.9, 40.0]),
        "circularity": np.array([0.9, np.nan, 1.7]),
        "border": np.array([False, True, False]),
    }
    head, _, q = unpack_frame(pack_frame(xy, camera=1, frame=2, timestamp_us=3, quality=quality))
    assert head.has_quality and head.flags & FRAME_QUALITY
    assert q["area"].tolist() == [12, 255, 255]
    assert np.allclose(q["radius"], [31 / 16, 15.875, 255 / 16])
    assert q["circularity"][0] == pytest.approx(0.9, abs=1 / 510)
    assert np.isnan(q["circularity"][1]) and q["circularity"][2] == 1.0
    assert q["border"].tolist() == [False, True, False]
    assert q["flags"][2] & MARKER_AREA_SATURATED and q["flags"][2] & MARKER_RADIUS_SATURATED
    assert not q["flags"][0] & (MARKER_AREA_SATURATED | MARKER_RADIUS_SATURATED)
    assert q["flags"][1] & MARKER_NO_CIRCULARITY and q["flags"][1] & MARKER_BORDER


def test_markers_from_detection_pack_with_their_quality():
    img = render_disks((64, 96), [[20.3, 30.7], [70.1, 12.9]], 3.0, bits=8)
    markers = detect_markers(img, threshold=102, method="centroid")
    head, xy, q = unpack_frame(pack_markers(markers, camera=2, frame=7, timestamp_us=99))
    assert head.count == 2 and np.max(np.abs(xy - markers.xy)) <= 1 / 4096
    assert q["area"].tolist() == markers.quality["area"].tolist()
    assert np.all(np.isnan(q["circularity"]))  # centroid gives none


def test_data_rate_beside_the_papers_12_kB_per_s():
    # paper: 30 markers x 4 bytes x 100 Hz = 12 kB/s (no header)
    assert frame_size(30) == 24 + 180
    assert data_rate(30, 100) == 20_400
    assert data_rate(30, 100, quality=True) == 32_400
    assert len(_packet(30)[1]) == 204


@pytest.mark.parametrize(
    "xy, message",
    [
        ([[np.nan, 1.0]], "NaN"),
        ([[1.0, np.inf]], "NaN"),
        ([[-0.6, 1.0]], "must lie in"),
        ([[1.0, 8192.0]], "must lie in"),
        (np.zeros((3, 3)), "shape"),
        (np.zeros(4), "shape"),
    ],
)
def test_bad_centres_raise(xy, message):
    with pytest.raises(ProtocolError, match=message):
        pack_frame(xy, camera=0, frame=0, timestamp_us=0)


@pytest.mark.parametrize(
    "kw, message",
    [
        (dict(camera=-1), "camera"),
        (dict(camera=70000), "camera"),
        (dict(frame=2**32), "frame number"),
        (dict(timestamp_us=-5), "timestamp"),
        (dict(timestamp_us=1.5), "integer"),
        (dict(flags=64), "unknown frame flags"),
        (dict(quality={"area": [1, 2]}), "radius"),
        (dict(quality={"area": [1], "radius": [1.0, 2.0]}), "shape"),
        (dict(quality={"area": [np.nan, 1], "radius": [1.0, 2.0]}), "finite"),
    ],
)
def test_bad_header_fields_raise(kw, message):
    args = dict(camera=0, frame=0, timestamp_us=0) | kw
    with pytest.raises(ProtocolError, match=message):
        pack_frame(np.ones((2, 2)), **args)


def test_too_many_markers_raise():
    with pytest.raises(ProtocolError, match="do not fit"):
        pack_frame(np.ones((MAX_MARKERS + 1, 2)), camera=0, frame=0, timestamp_us=0,
                   quality={"area": np.ones(MAX_MARKERS + 1), "radius": np.ones(MAX_MARKERS + 1)})


def _rewrite_header(data, **fields):
    names = ["magic", "version", "flags", "camera", "count", "frame", "stamp", "crc"]
    values = dict(zip(names, struct.unpack_from("<2sBBHHIQI", data), strict=True)) | fields
    values["crc"] = 0
    head = struct.pack("<2sBBHHIQI", *values.values())
    crc = zlib.crc32(data[HEADER_SIZE:], zlib.crc32(head))
    values["crc"] = crc
    return struct.pack("<2sBBHHIQI", *values.values()) + data[HEADER_SIZE:]


def test_bad_packets_raise_protocol_error():
    _, good = _packet(5, quality={"area": np.ones(5), "radius": np.ones(5)})
    unpack_frame(good)
    bad = {
        "empty": b"",
        "truncated header": good[:10],
        "truncated body": good[:-1],
        "extra byte": good + b"\0",
        "wrong magic": b"XX" + good[2:],
        "wrong version": _rewrite_header(good, version=2),
        "unknown flags": _rewrite_header(good, flags=0x81),
        "huge count": _rewrite_header(good, count=60000),
        "count too small": _rewrite_header(good, count=4),
        "quality flag missing": _rewrite_header(good, flags=0),
        "flipped bit": good[:30] + bytes([good[30] ^ 1]) + good[31:],
        "bad marker flags": _rewrite_header(good[:-1] + b"\xf0"),
        "oversized": b"PM" + bytes(70000),
        "not bytes": 12345,
    }
    for name, packet in bad.items():
        with pytest.raises(ProtocolError):
            unpack_frame(packet)
            pytest.fail(f"{name} was accepted")


def test_random_bytes_never_crash():
    rng = np.random.default_rng(5)
    _, good = _packet(3)
    for i in range(2000):
        n = int(rng.integers(0, 80))
        junk = rng.integers(0, 256, size=n, dtype=np.uint8).tobytes()
        if i % 2:
            junk = good[: min(n, len(good))] + junk  # valid-looking prefix
        try:
            unpack_frame(junk)
        except ProtocolError:
            continue
        pytest.fail(f"random packet {junk!r} accepted")
