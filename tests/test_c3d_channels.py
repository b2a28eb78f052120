"""C3D analog channels, force platforms and events (read, written, against ezc3d), files cut
short, and the Motion Analysis EVaRT file whose layout ezc3d misreads."""

import numpy as np
import pytest
from c3d_reference import EZC3D_MISREADS, references

from core.errors import FileFormatError, InputError
from core.formats.c3d import read_c3d, write_c3d
from core.formats.markers3d import read_markers
from core.take import Analog, Event, ForcePlatform, Take

EVART = "MotionAnalysis-evart.c3d"


def _evart(shared_data):
    return shared_data / "c3d-extra" / EVART


def _decode_points(data: bytes, samples_per_frame: int):
    """The EVaRT file's points decoded by hand (DEC integers: little-endian int16), with
    ``samples_per_frame`` analog samples of its 28 channels after every frame's 22 points."""
    start, n_frames, scale = 9 * 512, 243, float(np.float32(0.06812453269958496))
    frame_words = 4 * 22 + 28 * samples_per_frame
    words = np.frombuffer(data[start : start + n_frames * frame_words * 2], "<i2")
    points = words.reshape(n_frames, frame_words)[:, :88].reshape(n_frames, 22, 4)
    return points[..., :3] * scale, points[..., 3] >= 0, points


def _steps_mm(xyz, valid):
    """The largest second difference (mm) of any marker over three valid frames."""
    second = np.abs(np.diff(xyz, 2, axis=0)).max(axis=-1)
    return second[valid[2:] & valid[1:-1] & valid[:-2]].max()


def test_the_evart_file_holds_17_analog_samples_per_frame(shared_data):
    data = _evart(shared_data).read_bytes()
    take = read_markers(_evart(shared_data))
    assert take.metadata["processor"] == "DEC" and take.metadata["storage"] == "integer"
    # header word 3 (analog values a frame) and word 10 (samples a frame): 476 = 28 x 17
    assert np.frombuffer(data[:24], "<u2")[[2, 9]].tolist() == [476, 17]
    assert take.analog.n_channels == 28 and take.analog.n_samples == 243 * 17
    assert take.analog.rate == 1020.0
    assert any("ANALOG:RATE says 1000 Hz" in w and "17 analog samples" in w
               for w in take.metadata["warnings"])
    assert len(data) - 9 * 512 - 243 * (88 + 28 * 17) * 2 == 328  # ends in the last block
    # 17 a frame: smooth trajectories; the last 24 frames store (0, 0, 0, -1) for every marker
    xyz, valid, words = _decode_points(data, 17)
    np.testing.assert_array_equal(valid, take.valid())
    np.testing.assert_allclose(xyz[valid] / 1000.0, take.xyz[valid], rtol=0, atol=1e-12)
    assert _steps_mm(xyz, valid) < 30.0
    assert (words[219:] == [0, 0, 0, -1]).all() and not take.valid()[219:].any()
    assert take.valid()[:219].any(axis=1).all()
    # 16 a frame (ezc3d's floor(1000 / 60)) gives ezc3d's figures exactly, and jumps of metres
    xyz16, valid16, _ = _decode_points(data, 16)
    ezc3d_figures = {p.name: f for p, f in references(shared_data)}[EVART]["ezc3d"]
    assert ezc3d_figures["valid_samples"] != EZC3D_MISREADS[EVART]["valid_samples"]
    assert valid16.sum() == ezc3d_figures["valid_samples"] == 5271
    np.testing.assert_allclose(xyz16[valid16].sum(axis=0), ezc3d_figures["sum_valid_xyz"],
                               rtol=0, atol=1e-6)
    assert _steps_mm(xyz16, valid16) > 1000.0
    # read with 17, every analog value is a 12-bit count (ANALOG:OFFSET 2048); with 16, the
    # analog block of frame 2 holds frame 3's coordinates (30464, ...)
    raw = np.round(take.analog.samples / (take.analog.scales * take.analog.gen_scale)
                   + take.analog.offsets)
    assert raw.min() >= 0 and raw.max() <= 4095
    frame2 = np.frombuffer(data[9 * 512 + (88 + 28 * 16) * 2 :][: (88 + 28 * 16) * 2], "<i2")
    assert frame2[88:].max() > 4095


def test_the_evart_residual_word_low_byte_is_the_residual(shared_data):
    take = read_c3d(_evart(shared_data))
    scale = take.metadata["point_scale"]
    # frame 1, marker RSHO: word 0x3914 -> residual 0x14 = 20 steps, cameras 0x39 (1, 4, 5, 6)
    assert take.residual[0, 0] == pytest.approx(20 * scale) == pytest.approx(1.3625, abs=1e-4)
    assert take.camera_mask[0, 0] == 0x39 and take.cameras[0, 0] == 4
    ezc3d = pytest.importorskip("ezc3d")
    theirs = ezc3d.c3d(str(_evart(shared_data)))["data"]["meta_points"]["residuals"][0, 0, 0]
    assert theirs == pytest.approx(0x39 * scale, rel=1e-6)  # 3.88: ezc3d takes the high byte


def _ezc3d_strings(values):
    return [str(v).strip() for v in values]


def test_analog_platforms_and_events_agree_with_ezc3d(shared_data):
    ezc3d = pytest.importorskip("ezc3d")
    for path, _ in references(shared_data):
        take = read_c3d(path)
        theirs = ezc3d.c3d(str(path))
        params = theirs["parameters"]
        name = path.name
        analog = take.analog
        labels = _ezc3d_strings(params["ANALOG"]["LABELS"]["value"])[: analog.n_channels]
        assert take.metadata["original_analog_labels"] == labels, name
        assert analog.units[: len(labels)] == _ezc3d_strings(
            params["ANALOG"]["UNITS"]["value"] + [""] * analog.n_channels)[: analog.n_channels]
        values = theirs["data"]["analogs"][0].T  # (N, A) after offset and scale
        if name in EZC3D_MISREADS:
            # ezc3d steps 16 samples a frame: only frame 1 (the first 16 samples) lines up,
            # and channels without an ANALOG:SCALE entry (24..27) are garbage in ezc3d
            np.testing.assert_allclose(values[:16, :24], analog.samples[:16, :24], rtol=1e-12)
            assert theirs["header"]["analogs"]["frame_rate"] == 960.0
        else:
            assert theirs["header"]["analogs"]["frame_rate"] == analog.rate, name
            np.testing.assert_allclose(values, analog.samples, rtol=1e-12, atol=1e-12,
                                       err_msg=name)
        fp = params["FORCE_PLATFORM"]
        assert len(take.force_platforms) == fp["USED"]["value"][0], name
        corners = np.asarray(fp["CORNERS"]["value"])  # (3, 4, n) in mm
        for i, platform in enumerate(take.force_platforms):
            np.testing.assert_allclose(platform.corners * 1000.0, corners[:, :, i].T, rtol=1e-6)
            wanted = np.asarray(fp["CHANNEL"]["value"])[:, i]
            assert list(platform.channels) == [int(c) - 1 for c in wanted], name
            assert platform.type == fp["TYPE"]["value"][i], name
        if "EVENT" in params and params["EVENT"]["USED"]["value"][0]:
            times = np.asarray(params["EVENT"]["TIMES"]["value"])
            expected = sorted(60.0 * times[0] + times[1])
            np.testing.assert_allclose([e.time for e in take.events], expected, atol=1e-9)
            contexts = _ezc3d_strings(params["EVENT"]["CONTEXTS"]["value"])
            assert sorted(e.context for e in take.events) == sorted(contexts)
        else:
            header = theirs["header"]["events"]
            n = len(take.events)
            np.testing.assert_allclose([e.time for e in take.events], header["events_time"][:n],
                                       rtol=1e-7)
            assert [e.label for e in take.events] == _ezc3d_strings(header["events_label"][:n])
    assert [len(read_c3d(p).events) for p, _ in references(shared_data)] == [8, 3, 3, 9, 9, 0, 0]


def test_header_events_of_the_c3d_org_sample(shared_data):
    take = read_c3d(shared_data / "c3d" / "Eb015pi.c3d")
    assert [(e.label, round(e.time, 4)) for e in take.events] == [
        ("RIC", 2.72), ("RHS", 5.4), ("RTO", 7.32)]
    np.testing.assert_allclose(take.event_frames(), 1 + np.array([2.72, 5.4, 7.32]) * 50,
                               rtol=1e-6)


def _same_channels(back, take, atol_of=None):
    assert back.analog.labels == take.analog.labels
    assert back.analog.rate == take.analog.rate and back.analog.units == take.analog.units
    atol = 0.0 if atol_of is None else atol_of(take.analog)
    np.testing.assert_allclose(back.analog.samples, take.analog.samples, rtol=0, atol=atol)
    assert len(back.force_platforms) == len(take.force_platforms)
    for a, b in zip(back.force_platforms, take.force_platforms, strict=True):
        assert a.type == b.type and a.channels == b.channels
        np.testing.assert_allclose(a.corners, b.corners, rtol=1e-7, atol=1e-12)
        np.testing.assert_allclose(a.origin, b.origin, rtol=1e-7, atol=1e-12)
        assert (a.calibration is None) == (b.calibration is None)
    assert [(e.label, e.context, e.subject) for e in back.events] == [
        (e.label, e.context, e.subject) for e in take.events]
    np.testing.assert_allclose([e.time for e in back.events], [e.time for e in take.events],
                               rtol=0, atol=1e-5)


@pytest.mark.parametrize("storage", ["float", "integer"])
def test_every_shared_file_reads_back_equal(shared_data, tmp_path, storage):
    for path, _ in references(shared_data):
        take = read_c3d(path)
        out = tmp_path / f"{storage}-{path.name}"
        write_c3d(out, take, storage=storage)
        back = read_c3d(out)
        # the file's own scales and offsets are kept, so its stored values come back exactly;
        # a float file stored as integers keeps a channel's scale only where its values are
        # whole steps, and gets peak / 32000 elsewhere
        _same_channels(back, take, None if storage == "float" or take.metadata["storage"] ==
                       "integer" else lambda a: np.abs(a.samples).max() / 32000)
        assert back.metadata.get("warnings") is None, path.name
        again = tmp_path / "again.c3d"
        write_c3d(again, back, storage=storage)
        np.testing.assert_array_equal(read_c3d(again).analog.samples, back.analog.samples)


def _gait_take(rng, n_frames=90, rate=100.0, per_frame=10):
    xyz = rng.uniform(-1.0, 1.0, (n_frames, 4, 3))
    t = np.arange(n_frames * per_frame) / (rate * per_frame)
    samples = np.stack([800 * np.sin(2 * np.pi * t), 30 * np.cos(t), 1e-3 * t,
                        rng.normal(0, 0.2, t.size), 250 + 0 * t, 0 * t,
                        12000 * np.sin(t), rng.normal(0, 5, t.size)], axis=1)
    analog = Analog(samples=samples, labels=["Fz1", "Fx1", "EMG", "Noise", "Flat", "Zero",
                                             "Mz1", "Fy1"],
                    rate=rate * per_frame, units=["N", "N", "V", "V", "N", "N", "Nmm", "N"],
                    descriptions=["vertical force", "", "", "", "", "", "", ""])
    corners = np.array([[0.6, 0.4, 0], [0, 0.4, 0], [0, 0, 0], [0.6, 0, 0]])
    platforms = (
        ForcePlatform(type=2, corners=corners, origin=[0.001, -0.002, -0.04],
                      channels=[0, 1, 7, 2, 3, 6]),
        ForcePlatform(type=4, corners=corners + [0.7, 0, 0], origin=[0, 0, -0.035],
                      channels=[4, 5], calibration=np.eye(6) * 1.5),
    )
    events = (Event(label="Foot Strike", context="Left", time=0.12, subject="Pat"),
              Event(label="Foot Off", context="Right", time=65.55),  # over a minute
              Event(label="", context="General", time=0.0))
    return Take(xyz=xyz, labels=["a", "b", "c", "d"], rate=rate, analog=analog,
                force_platforms=platforms, events=events, first_frame=3)


@pytest.mark.parametrize("processor", ["Intel", "DEC", "SGI"])
@pytest.mark.parametrize("storage", ["float", "integer"])
def test_channels_round_trip_in_every_format(tmp_path, rng_seed, processor, storage):
    take = _gait_take(np.random.default_rng(rng_seed))
    path = tmp_path / "gait.c3d"
    write_c3d(path, take, processor=processor, storage=storage)
    back = read_c3d(path)
    if storage == "float":  # float32 of every value
        _same_channels(back, take, lambda a: 6e-8 * np.abs(a.samples).max())
    else:  # half a step of peak / 32000, per channel
        _same_channels(back, take, lambda a: np.abs(a.samples).max() / 64000 * 1.0001)
        steps = np.abs(back.analog.samples - take.analog.samples).max(axis=0)
        assert np.all(steps <= np.abs(take.analog.samples).max(axis=0) / 64000 * 1.0001)
    np.testing.assert_allclose(back.force_platforms[1].calibration, np.eye(6) * 1.5)
    assert back.events[0].name == "General" and back.events[1].name == "Left Foot Strike"
    np.testing.assert_allclose(back.event_frames(), 1 + np.array([0.0, 0.12, 65.55]) * 100,
                               rtol=1e-7)
    again = tmp_path / "again.c3d"
    write_c3d(again, back, processor=processor, storage=storage)
    np.testing.assert_array_equal(read_c3d(again).analog.samples, back.analog.samples)


def test_ezc3d_reads_our_channels_equal(tmp_path, rng_seed):
    ezc3d = pytest.importorskip("ezc3d")
    take = _gait_take(np.random.default_rng(rng_seed + 1))
    for processor in ("Intel", "DEC"):
        for storage in ("float", "integer"):
            path = tmp_path / f"{processor}-{storage}.c3d"
            write_c3d(path, take, processor=processor, storage=storage)
            ours, theirs = read_c3d(path), ezc3d.c3d(str(path))
            np.testing.assert_allclose(theirs["data"]["analogs"][0].T, ours.analog.samples,
                                       rtol=1e-6, atol=1e-9)
            assert theirs["header"]["analogs"]["frame_rate"] == 1000.0
            params = theirs["parameters"]
            assert _ezc3d_strings(params["ANALOG"]["LABELS"]["value"]) == take.analog.labels
            times = np.asarray(params["EVENT"]["TIMES"]["value"])
            np.testing.assert_allclose(60 * times[0] + times[1], [e.time for e in ours.events],
                                       atol=1e-9)
            assert _ezc3d_strings(params["EVENT"]["LABELS"]["value"]) == [
                e.label for e in ours.events]
            corners = np.asarray(params["FORCE_PLATFORM"]["CORNERS"]["value"])
            np.testing.assert_allclose(corners[:, :, 1].T / 1000,
                                       take.force_platforms[1].corners, atol=1e-6)


def test_a_file_cut_short_keeps_its_complete_frames(shared_data, tmp_path):
    # like the Optotrak export whose header says 1 149 frames with 29 in the file
    rng = np.random.default_rng(7)
    take = _gait_take(rng, n_frames=1149, rate=100.0, per_frame=2)
    full = tmp_path / "optotrak.c3d"
    write_c3d(full, take, storage="integer")
    data = full.read_bytes()
    start = (int.from_bytes(data[16:18], "little") - 1) * 512
    frame_bytes = (4 * 4 + 8 * 2) * 2
    cut = tmp_path / "cut.c3d"
    cut.write_bytes(data[: start + 29 * frame_bytes + frame_bytes // 2])  # half of frame 30
    back = read_c3d(cut)
    assert back.n_frames == 29 and back.metadata["frames_promised"] == 1149
    assert back.analog.n_samples == 29 * 2
    (warning,) = back.metadata["warnings"]
    assert "promises 1149 frames" in warning and "read 29 frames" in warning
    whole = read_c3d(full)
    np.testing.assert_array_equal(back.xyz, whole.xyz[:29])
    np.testing.assert_array_equal(back.analog.samples, whole.analog.samples[: 29 * 2])
    assert len(back.events) == 3 and len(back.force_platforms) == 2
    # a real file cut in its 22nd frame: 21 frames, as ezc3d reads them
    source = shared_data / "c3d" / "gait-raw.c3d"
    original = read_c3d(source)
    real = tmp_path / "gait-cut.c3d"
    real.write_bytes(source.read_bytes()[: 21 * 512 + 21 * 1176 + 600])
    short = read_c3d(real)
    assert short.n_frames == 21 and short.metadata["frames_promised"] == 142
    assert "promises 142 frames" in short.metadata["warnings"][0]
    np.testing.assert_array_equal(short.xyz, original.xyz[:21])
    np.testing.assert_array_equal(short.analog.samples, original.analog.samples[: 21 * 16])
    ezc3d = pytest.importorskip("ezc3d")
    theirs = ezc3d.c3d(str(real))["data"]
    assert theirs["points"].shape == (4, 27, 21) and theirs["analogs"].shape == (1, 30, 21 * 16)
    np.testing.assert_allclose(theirs["points"][:3].transpose(2, 1, 0) / 1000, short.xyz,
                               atol=1e-12)
    with pytest.raises(FileFormatError, match="not one complete frame"):
        cut.write_bytes(data[: start + frame_bytes - 2])
        read_c3d(cut)


def test_channels_that_do_not_fit_are_refused(tmp_path, rng_seed):
    take = _gait_take(np.random.default_rng(rng_seed))
    with pytest.raises(InputError, match=r"shape \(N, A\)"):
        Analog(samples=np.zeros(5), labels=["a"], rate=10)
    with pytest.raises(InputError, match="unique"):
        Analog(samples=np.zeros((5, 2)), labels=["a", "a"], rate=10)
    with pytest.raises(InputError, match="whole numbers"):
        Analog(samples=np.zeros((5, 1)), labels=["a"], rate=10, offsets=[0.5])
    with pytest.raises(InputError, match="corners of shape"):
        ForcePlatform(type=2, corners=np.zeros((3, 3)), origin=np.zeros(3))
    with pytest.raises(InputError, match="force platform 1 uses analog channels"):
        Take(xyz=take.xyz, labels=take.labels, rate=take.rate,
             force_platforms=take.force_platforms)
    with pytest.raises(InputError, match="finite"):
        Event(label="x", time=np.nan)
    odd = Analog(samples=np.zeros((90 * 3, 1)), labels=["a"], rate=330.0)
    with pytest.raises(InputError, match="not a whole multiple of the frame rate"):
        write_c3d(tmp_path / "odd.c3d", Take(xyz=take.xyz, labels=take.labels, rate=100.0,
                                             analog=odd))
    short = Analog(samples=np.zeros((100, 1)), labels=["a"], rate=1000.0)
    with pytest.raises(InputError, match="do not fill 90 frames of 10 samples"):
        write_c3d(tmp_path / "short.c3d", Take(xyz=take.xyz, labels=take.labels, rate=100.0,
                                               analog=short))
    loud = Analog(samples=np.full((900, 1), 1e6), labels=["a"], rate=1000.0, scales=[1.0])
    with pytest.raises(InputError, match="does not fit 16 bits"):
        write_c3d(tmp_path / "loud.c3d", Take(xyz=take.xyz, labels=take.labels, rate=100.0,
                                              analog=loud), storage="integer")
    assert not any(tmp_path.iterdir())
    unsigned = Analog(samples=np.arange(900.0)[:, None] * 50, labels=["a"], rate=1000.0,
                      scales=[1.0])
    write_c3d(tmp_path / "unsigned.c3d", Take(xyz=take.xyz, labels=take.labels, rate=100.0,
                                              analog=unsigned), storage="integer")
    back = read_c3d(tmp_path / "unsigned.c3d")
    assert back.metadata["c3d_parameters"]["ANALOG"]["FORMAT"] == "UNSIGNED"
    np.testing.assert_array_equal(back.analog.samples, unsigned.samples)
